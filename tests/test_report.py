"""``btlt report``: atomic folder, refusals, exit codes, interruption, and every section rendered."""

import json
import sys
import types

import matplotlib
import numpy as np
import pytest
from typer.testing import CliRunner

from btlt_ppl import cli, report
from btlt_ppl.validation._result import make_result

matplotlib.use("Agg")
runner = CliRunner()


def _fake_suite(passed=True, interrupt=False):
    module = types.ModuleType("fake_suite")
    module.TITLE = "A fake suite"
    module.SIZES = {p: {} for p in report.PROFILES}

    def run(profile, seed=0, progress=True):
        if interrupt:
            raise KeyboardInterrupt
        return make_result(
            "fake", {"x": (("i",), np.arange(3.0) + seed)}, {"x_is_fine": passed}, {"seed": seed, "profile": profile}
        )

    def plot(result):
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots()
        ax.plot(result.x.values)
        return {"line": fig}

    module.run, module.plot = run, plot
    module.describe = lambda result: "<p>fake description</p>"
    return module


@pytest.fixture
def fake(monkeypatch):
    def install(**kwargs):
        monkeypatch.setitem(sys.modules, "fake_suite", _fake_suite(**kwargs))
        monkeypatch.setattr(report, "SUITES", {"fake": "fake_suite"})

    return install


def test_report_writes_page_summary_results_and_figures(tmp_path, fake):
    fake()
    out = tmp_path / "rep"
    result = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny", "--seed", "3"])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["fake.nc", "figures", "index.html", "summary.json"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["passed"] and summary["seed"] == 3 and summary["profile"] == "tiny"
    assert summary["suites"]["fake"]["checks"] == {"x_is_fine": True}
    page = (out / "index.html").read_text()
    assert "A fake suite" in page and "x_is_fine" in page and "data:image/png;base64," in page
    assert "fake description" in page
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]


def test_failed_check_sets_exit_code_but_still_writes_the_report(tmp_path, fake):
    fake(passed=False)
    out = tmp_path / "rep"
    result = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny"])
    assert result.exit_code == 1
    assert "FAIL" in (out / "index.html").read_text()
    assert json.loads((out / "summary.json").read_text())["passed"] is False


def test_existing_folder_is_refused_without_force_and_replaced_whole_with_it(tmp_path, fake):
    fake()
    out = tmp_path / "rep"
    out.mkdir()
    (out / "keep.txt").write_text("old")
    refused = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny"])
    assert refused.exit_code == 2 and "--force" in refused.output
    assert (out / "keep.txt").read_text() == "old"
    forced = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny", "--force"])
    assert forced.exit_code == 0, forced.output
    assert not (out / "keep.txt").exists() and (out / "index.html").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]


def test_unknown_profile_and_unwritable_destination_are_refused(tmp_path, fake):
    fake()
    bad = runner.invoke(cli.app, ["report", "--out", str(tmp_path / "r"), "--profile", "huge"])
    assert bad.exit_code == 2 and "profile" in bad.output
    blocker = tmp_path / "file"
    blocker.write_text("x")
    unwritable = runner.invoke(cli.app, ["report", "--out", str(blocker / "r"), "--profile", "tiny"])
    assert unwritable.exit_code == 2 and "cannot create" in unwritable.output
    assert blocker.read_text() == "x"


def test_interrupt_leaves_no_partial_report(tmp_path, fake):
    fake(interrupt=True)
    out = tmp_path / "rep"
    result = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny"])
    assert result.exit_code == 130
    assert list(tmp_path.iterdir()) == []


def test_same_seed_gives_identical_results(tmp_path, fake):
    fake()
    for name in ("a", "b"):
        report.build_report(tmp_path / name, profile="tiny", seed=1, progress=False)
    assert (tmp_path / "a" / "fake.nc").read_bytes() == (tmp_path / "b" / "fake.nc").read_bytes()
