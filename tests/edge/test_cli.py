"""The ``btlt`` command line: the conjugacy table and its exit codes (the report: test_report.py)."""

import subprocess
import sys

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

from btlt_ppl import cli
from btlt_ppl.validation.results import all_passed, load_result, make_result

runner = CliRunner()


def test_conjugacy_prints_the_table_saves_it_and_exits_zero(tmp_path, monkeypatch, conjugacy_tiny):
    # The suite's own checks are tested on this result in tests/validation/test_conjugacy.py;
    # here the command must ask for it with its profile and seed, print it, save it and exit 0.
    from btlt_ppl.validation import conjugacy

    asked = []

    def run(profile="quick", seed=0, progress=True, **overrides):
        asked.append((profile, seed, overrides))
        return conjugacy_tiny

    monkeypatch.setattr(conjugacy, "run", run)
    result = runner.invoke(cli.app, ["conjugacy", "--seed", "0", "--out", str(tmp_path), "--profile", "tiny"])
    assert result.exit_code == 0, result.output
    assert "conjugacy/normal_gamma/heavy_tailed (PASS)" in result.output
    assert all_passed(load_result(tmp_path / "conjugacy.nc"))
    assert asked == [("tiny", 0, {})]


@pytest.fixture
def failing_suite(monkeypatch):
    failing = xr.DataTree.from_dict(
        {"normal_gamma/normal": make_result("demo", {"z": (("q",), np.array([9.0]))}, {"z_below_4": False}, {})}
    )
    monkeypatch.setattr(cli, "_conjugacy_result", lambda seed, profile="quick": failing)


def test_conjugacy_exits_non_zero_when_a_check_fails(failing_suite):
    result = runner.invoke(cli.app, ["conjugacy"])
    assert result.exit_code == 1
    assert "z_below_4" in result.output


def test_conjugacy_refuses_an_unknown_profile():
    result = runner.invoke(cli.app, ["conjugacy", "--profile", "huge"])
    assert result.exit_code == 2 and "profile" in result.output


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc settings")
def test_kept_freed_memory_is_accepted_by_glibc_and_can_be_turned_off(monkeypatch):
    # What this checks: glibc is found, mallopt accepts the settings, and
    # BTLT_MALLOC=system leaves them. It cannot catch a wrong parameter code:
    # glibc's mallopt returns 1 for a parameter it does not know (planted: -99).
    # Their effect is measured, not tested: the threshold suite at the paper
    # profile took 11.1M minor page faults with glibc's defaults and 0.2M with
    # these (README, "The paper profile, timed"), while one small program's
    # faults vary from run to run with the arena glibc gives its threads.
    code = "from btlt_ppl.cli import keep_freed_memory; print(keep_freed_memory())"
    runs = {}
    for mode in ("system", "keep"):
        monkeypatch.setenv("BTLT_MALLOC", mode)
        runs[mode] = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert runs == {"system": "False", "keep": "True"}
