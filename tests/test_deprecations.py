"""The 0.1 import paths and names still work for one release, each with a DeprecationWarning."""

import importlib
import sys

import pytest

import btlt_ppl
from btlt_ppl._compat import MOVED, RENAMED
from btlt_ppl.inference import normal_gamma
from btlt_ppl.inference.localizer import POSTERIOR_METHODS
from btlt_ppl.learning import rollout, transfer


@pytest.mark.parametrize("old", sorted(MOVED))
def test_old_module_paths_warn_and_reexport_the_new_objects(old, monkeypatch):
    monkeypatch.delitem(sys.modules, old, raising=False)
    with pytest.warns(DeprecationWarning, match=f"{old} is deprecated"):
        module = importlib.import_module(old)
    for target in MOVED[old]:
        new = importlib.import_module(target)
        for name in getattr(new, "__all__", []):
            if name not in RENAMED.get(old, {}):
                assert getattr(module, name) is getattr(new, name), (old, name)


def test_renamed_names_keep_their_old_meaning(monkeypatch):
    for old in RENAMED:
        monkeypatch.delitem(sys.modules, old, raising=False)
    with pytest.warns(DeprecationWarning):
        old_ng = importlib.import_module("btlt_ppl.normal_gamma")
        old_localize = importlib.import_module("btlt_ppl.localize")
        old_transfer = importlib.import_module("btlt_ppl.transfer")
    assert old_ng.expected_variance is normal_gamma.variance_mean
    assert old_localize.METHODS == POSTERIOR_METHODS == ("btlt", "trivial_bayes", "generative")
    assert old_transfer.localize is rollout.replay_state


def test_flat_names_and_module_attributes_warn():
    with pytest.warns(DeprecationWarning, match="use btlt_ppl.inference.variance_mean"):
        assert btlt_ppl.expected_variance is normal_gamma.variance_mean
    with pytest.warns(DeprecationWarning, match="use btlt_ppl.inference.novelty_test"):
        btlt_ppl.novelty_test
    with pytest.warns(DeprecationWarning, match="use variance_mean"):
        assert normal_gamma.expected_variance is normal_gamma.variance_mean
    with pytest.warns(DeprecationWarning, match="replay_state"):
        assert transfer.localize is rollout.replay_state
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        btlt_ppl.nope
