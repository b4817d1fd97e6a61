"""The suite registry: every row names a module that follows the suite contract."""

import types

import pytest

from btlt_ppl.validation import registry


def test_every_registered_suite_follows_the_contract():
    names = [row.name for row in registry.SUITES]
    assert len(set(names)) == len(names)
    for row in registry.SUITES:
        module = registry.load(row)
        assert isinstance(module.TITLE, str) and module.TITLE
        assert set(registry.PROFILES) <= set(module.SIZES)
        assert callable(module.run) and callable(module.plot) and callable(module.describe)


def test_options_follow_the_row():
    row = registry.SuiteEntry("x", "x", reward_key=True)
    assert row.options(reward_key="transition", runner=object) == {"reward_key": "transition"}
    assert registry.SuiteEntry("y", "y").options(reward_key="pair", runner=None) == {}


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(ValueError, match="unknown suite 'nope'.*conjugacy"):
        registry.entry("nope")


def test_a_module_without_the_contract_is_refused(monkeypatch):
    partial = types.ModuleType("partial_suite")
    partial.TITLE, partial.SIZES = "partial", {"tiny": {}, "quick": {}, "paper": {}}
    partial.run = lambda profile, seed=0, progress=True: None
    monkeypatch.setitem(__import__("sys").modules, "partial_suite", partial)
    with pytest.raises(TypeError, match="lacks plot, describe"):
        registry.load(registry.SuiteEntry("partial", "partial_suite"))
    partial.plot = partial.describe = lambda result: None
    partial.SIZES = {"quick": {}}
    with pytest.raises(TypeError, match=r"no SIZES for profile\(s\) \['tiny', 'paper'\]"):
        registry.load(registry.SuiteEntry("partial", "partial_suite"))


def test_every_row_carries_measured_quick_and_paper_times():
    for row in registry.SUITES:
        assert row.quick_seconds is not None and row.quick_seconds > 0, row.name
        assert row.paper_seconds is not None and row.paper_seconds > row.quick_seconds, row.name
        assert row.estimated_seconds("quick") == row.quick_seconds
        assert row.estimated_seconds("tiny") == row.quick_seconds * registry.PROFILE_SCALE["tiny"]
        assert row.estimated_seconds("paper") == row.paper_seconds
    unmeasured = registry.SuiteEntry("x", "x", quick_seconds=2.0)
    assert unmeasured.estimated_seconds("paper") == 2.0 * registry.PROFILE_SCALE["paper"]
    assert registry.SuiteEntry("x", "x").estimated_seconds("tiny") is None
    with pytest.raises(ValueError, match="profile must be one of"):
        registry.SUITES[0].estimated_seconds("huge")
