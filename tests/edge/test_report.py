"""``btlt report``: atomic folder, refusals, exit codes, interruption, and every section rendered."""

import json

import matplotlib
import pytest
from typer.testing import CliRunner

from btlt_ppl import cli, report
from btlt_ppl.validation.registry import entry

matplotlib.use("Agg")
runner = CliRunner()


def test_report_writes_page_summary_results_and_figures(tmp_path, fake_report_suite):
    fake_report_suite()
    out = tmp_path / "rep"
    result = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny", "--seed", "3"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == [
        ".btlt_report", "fake.nc", "figures", "index.html", "results.nc", "summary.json"
    ]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["passed"] and summary["seed"] == 3 and summary["profile"] == "tiny"
    assert summary["suites"]["fake"]["checks"] == {"x_is_fine": True}
    page = (out / "index.html").read_text()
    assert "A fake suite" in page and "x_is_fine" in page and "data:image/png;base64," in page
    assert "fake description" in page
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]


def test_failed_check_sets_exit_code_but_still_writes_the_report(tmp_path, fake_report_suite):
    fake_report_suite(passed=False)
    out = tmp_path / "rep"
    result = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny"])
    assert result.exit_code == 1
    assert "FAIL" in (out / "index.html").read_text()
    assert json.loads((out / "summary.json").read_text())["passed"] is False


def test_existing_report_is_refused_without_force_and_replaced_whole_with_it(tmp_path, fake_report_suite):
    fake_report_suite()
    out = tmp_path / "rep"
    first = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny"])
    assert first.exit_code == 0, first.output
    (out / "keep.txt").write_text("old")
    refused = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny"])
    assert refused.exit_code == 2 and "--force" in refused.output
    assert (out / "keep.txt").read_text() == "old"
    forced = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny", "--force"])
    assert forced.exit_code == 0, forced.output
    assert not (out / "keep.txt").exists() and (out / "index.html").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]


def test_force_refuses_a_folder_that_no_report_wrote(tmp_path, fake_report_suite):
    fake_report_suite()
    out = tmp_path / "data"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    forced = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny", "--force"])
    assert forced.exit_code == 2 and "no report" in forced.output
    assert (out / "precious.txt").read_text() == "keep me"


def test_unknown_profile_and_unwritable_destination_are_refused(tmp_path, fake_report_suite):
    fake_report_suite()
    bad = runner.invoke(cli.app, ["report", "--out", str(tmp_path / "r"), "--profile", "huge"])
    assert bad.exit_code == 2 and "profile" in bad.output
    blocker = tmp_path / "file"
    blocker.write_text("x")
    unwritable = runner.invoke(cli.app, ["report", "--out", str(blocker / "r"), "--profile", "tiny"])
    assert unwritable.exit_code == 2 and "cannot write" in unwritable.output
    assert blocker.read_text() == "x"


def test_interrupt_leaves_no_partial_report(tmp_path, fake_report_suite):
    fake_report_suite(interrupt=True)
    out = tmp_path / "rep"
    result = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny"])
    assert result.exit_code == 130
    assert list(tmp_path.iterdir()) == []


def test_same_seed_gives_identical_results(tmp_path, fake_report_suite):
    fake_report_suite()
    for name in ("a", "b"):
        report.build_report(tmp_path / name, profile="tiny", seed=1, progress=False)
    assert (tmp_path / "a" / "fake.nc").read_bytes() == (tmp_path / "b" / "fake.nc").read_bytes()


def test_reward_key_reaches_suites_that_take_it_and_bad_keys_are_refused(tmp_path, fake_report_suite):
    from btlt_ppl.validation.results import load_result, result_settings

    fake_report_suite(keyed=True)
    out = tmp_path / "rep"
    result = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny", "--reward-key", "transition"])
    assert result.exit_code == 0, result.output
    assert json.loads((out / "summary.json").read_text())["reward_key"] == "transition"
    assert result_settings(load_result(out / "fake.nc"))["reward_key"] == "transition"
    bad = runner.invoke(cli.app, ["report", "--out", str(tmp_path / "b"), "--profile", "tiny", "--reward-key", "state"])
    assert bad.exit_code == 2 and "reward_key" in bad.output
    assert not (tmp_path / "b").exists()


@pytest.mark.slow
def test_tiny_report_of_every_real_suite_has_every_section(tmp_path):
    # About 2-4 minutes: every real suite at its tiny sizes (.ci/run runs the slow tests).
    import importlib

    out = tmp_path / "rep"
    outcomes = report.build_report(out, profile="tiny", seed=0, progress=False)
    assert [o.name for o in outcomes] == [row.name for row in report.SUITES]
    page = (out / "index.html").read_text()
    summary = json.loads((out / "summary.json").read_text())
    for o in outcomes:
        title = importlib.import_module(entry(o.name).module).TITLE
        assert f"id='{o.name}'" in page and title.split(":")[0] in page
        assert (out / f"{o.name}.nc").exists() and o.figures
        assert all((out / f).exists() for f in o.figures)
        assert summary["suites"][o.name]["checks"] == o.checks and o.checks
        for check in o.checks:
            assert check.rsplit("/", 1)[-1] in page
    assert "Settings and versions" in page


def test_suites_start_longest_first_and_report_in_registry_order(tmp_path, monkeypatch):
    # One lane makes the start order the run order; the estimates (seconds)
    # put the registry's last suite first and its first last.
    import sys

    from conftest import _fake_suite

    from btlt_ppl.report import build
    from btlt_ppl.validation.registry import SuiteEntry

    started = []
    rows = []
    for name, seconds in (("short", 1.0), ("unmeasured", None), ("long", 30.0)):
        suite = _fake_suite()
        run = suite.run

        def recorded(*args, name=name, run=run, **kwargs):
            started.append(name)
            return run(*args, **kwargs)

        suite.run = recorded
        monkeypatch.setitem(sys.modules, f"{name}_suite", suite)
        rows.append(SuiteEntry(name, f"{name}_suite", quick_seconds=seconds))
    monkeypatch.setattr(build, "SUITES", tuple(rows))
    monkeypatch.setattr(build, "UNMEASURED_SECONDS", 5.0)
    outcomes = report.build_report(tmp_path / "rep", profile="quick", progress=False, lanes=1)
    assert started == ["long", "unmeasured", "short"]
    assert [o.name for o in outcomes] == ["short", "unmeasured", "long"]


def test_suites_on_two_lanes_report_in_registry_order_with_the_numbers_of_one_lane(tmp_path, monkeypatch):
    # Two suites compute at once by default; the first one is the slower, so it
    # finishes second, yet the outcomes, files and numbers are those of one lane.
    import sys
    import time

    from conftest import _fake_suite

    from btlt_ppl.report import build
    from btlt_ppl.validation.registry import SuiteEntry

    slow, fast = _fake_suite(), _fake_suite(passed=False)
    run = slow.run

    def slow_run(*args, **kwargs):
        time.sleep(0.5)
        return run(*args, **kwargs)

    slow.run = slow_run
    monkeypatch.setitem(sys.modules, "slow_suite", slow)
    monkeypatch.setitem(sys.modules, "fast_suite", fast)
    monkeypatch.setattr(build, "SUITES", (SuiteEntry("slow", "slow_suite"), SuiteEntry("fast", "fast_suite")))
    one = report.build_report(tmp_path / "one", profile="tiny", seed=2, progress=False, lanes=1)
    two = report.build_report(tmp_path / "two", profile="tiny", seed=2, progress=False, lanes=2)
    assert [o.name for o in two] == ["slow", "fast"] == [o.name for o in one]
    assert [o.checks for o in two] == [o.checks for o in one] == [{"x_is_fine": True}, {"x_is_fine": False}]
    assert [o.figures for o in two] == [o.figures for o in one]
    for name in ("slow", "fast"):
        assert (tmp_path / "one" / f"{name}.nc").read_bytes() == (tmp_path / "two" / f"{name}.nc").read_bytes()
    with pytest.raises(report.ReportError, match="lanes must be an integer >= 1"):
        report.build_report(tmp_path / "three", profile="tiny", progress=False, lanes=0)
    bad = runner.invoke(cli.app, ["report", "--out", str(tmp_path / "four"), "--profile", "tiny", "--lanes", "0"])
    assert bad.exit_code == 2 and "lanes" in bad.output
