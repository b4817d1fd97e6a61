"""``btlt diagnose``, ``btlt list``, ``python -m btlt_ppl``, the compilation cache and the one results file."""

import json
import subprocess
import sys
import types

import arviz as az
import jax
import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

from btlt_ppl import cli
from btlt_ppl.report import build
from btlt_ppl.validation.conjugacy import normal_gamma_conjugacy
from btlt_ppl.validation.registry import SuiteEntry
from btlt_ppl.validation.results import make_result

runner = CliRunner()


@pytest.fixture(scope="module")
def conjugacy_case():
    """A real NUTS conjugacy case at tiny sizes, with its fit (a few seconds)."""
    return normal_gamma_conjugacy("normal", num_warmup=100, num_samples=200, num_chains=2, keep_fit=True)


def _suite(monkeypatch, nodes: dict):
    """Install a report suite whose run returns the DataTree of ``nodes``."""
    module = types.ModuleType("diagnose_suite")
    module.TITLE = "Diagnose me"
    module.SIZES = {p: {} for p in build.PROFILES}
    module.run = lambda profile, seed=0, progress=True: xr.DataTree.from_dict(nodes)
    module.plot = lambda result: {}
    module.describe = lambda result: "<p>diagnose me</p>"
    monkeypatch.setitem(sys.modules, "diagnose_suite", module)
    monkeypatch.setattr(build, "SUITES", (SuiteEntry("demo", "diagnose_suite"),))


def _report(tmp_path, monkeypatch, nodes):
    _suite(monkeypatch, nodes)
    out = tmp_path / "rep"
    result = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny", "--quiet"])
    return out, result


def test_results_file_opens_as_one_datatree_and_az_summary_runs_on_its_fit(tmp_path, monkeypatch, conjugacy_case):
    result, fit = conjugacy_case
    out, run = _report(tmp_path, monkeypatch, {"normal": result, "normal/fit": fit})
    # At these tiny sizes the ESS check may fail; the exit code follows the checks.
    assert run.exit_code == (0 if bool(result.attrs["passed"]) else 1), run.output
    assert "btlt report" not in run.output  # --quiet: no progress bar
    tree = xr.open_datatree(out / "results.nc", engine="h5netcdf")
    assert set(tree["demo/normal/fit"].children) == {"posterior", "sample_stats"}
    summary = az.summary(tree["demo/normal/fit"])
    assert {"mean", "precision", "variance"} <= set(summary.index)
    # The fit's posterior mean is the estimate the check compared.
    np.testing.assert_allclose(
        float(summary.loc["mean", "mean"]), float(result.estimate.sel(quantity="mean_M")), atol=0.01
    )


def test_diagnose_reproduces_summary_json_and_exits_zero(tmp_path, monkeypatch, conjugacy_case):
    result, _ = conjugacy_case
    out, _ = _report(tmp_path, monkeypatch, {"normal": result})
    diag = runner.invoke(cli.app, ["diagnose", str(out), "--json"])
    got = json.loads(diag.output)
    summary = json.loads((out / "summary.json").read_text())
    assert {c["check"]: c["passed"] for c in got["checks"]} == summary["suites"]["demo"]["checks"]
    assert diag.exit_code == (0 if summary["passed"] else 1)
    z = next(c for c in got["checks"] if c["check"] == "normal/matches_mcmc")
    assert z["value"] == pytest.approx(float(np.min(result.p_value)))
    assert z["threshold"] == pytest.approx(float(result.p_level))


def test_diagnose_of_a_passing_report_exits_zero(tmp_path, monkeypatch):
    ok = make_result("demo", {"x": ((), 1.0)}, {"x_is_fine": True}, {})
    out, _ = _report(tmp_path, monkeypatch, {"case": ok})
    text = runner.invoke(cli.app, ["diagnose", str(out)])
    assert text.exit_code == 0 and "All 1 checks hold" in text.output and "no problems detected" in text.output


def test_diagnose_names_the_failed_check_and_by_how_much(tmp_path, monkeypatch):
    failing = make_result(
        "demo",
        {"z": (("q",), np.array([1.0, -6.5]))},
        {"z_below_4": False, "coverage_ok": True, "p_above_level": False},
        {},
        margins={"p_above_level": (2e-5, 1e-3)},
    )
    out, run = _report(tmp_path, monkeypatch, {"case": failing})
    assert run.exit_code == 1
    diag = runner.invoke(cli.app, ["diagnose", str(out)])
    assert diag.exit_code == 1
    assert "2 of 3 checks fail" in diag.output
    # From the check's name: the largest |z| against 4; from the recorded margin: p against its level.
    assert "FAIL case/z_below_4: value 6.5 against bound 4: off by +2.5" in diag.output
    assert "FAIL case/p_above_level: value 2e-05 against bound 0.001" in diag.output
    assert "coverage_ok" not in diag.output


def test_diagnose_flags_a_summary_that_disagrees_with_the_results(tmp_path, monkeypatch):
    ok = make_result("demo", {"x": ((), 1.0)}, {"x_is_fine": True}, {})
    out, _ = _report(tmp_path, monkeypatch, {"case": ok})
    summary = json.loads((out / "summary.json").read_text())
    summary["suites"]["demo"]["checks"]["case/x_is_fine"] = False
    (out / "summary.json").write_text(json.dumps(summary))
    diag = runner.invoke(cli.app, ["diagnose", str(out)])
    assert diag.exit_code == 1 and "summary.json says FAIL, the results say pass" in diag.output


def test_diagnose_refuses_a_folder_that_is_no_report(tmp_path):
    assert runner.invoke(cli.app, ["diagnose", str(tmp_path / "missing")]).exit_code == 2
    (tmp_path / "empty").mkdir()
    result = runner.invoke(cli.app, ["diagnose", str(tmp_path / "empty")])
    assert result.exit_code == 2 and "no results.nc" in result.output


def test_list_shows_every_suite_with_its_profiles_and_estimates():
    result = runner.invoke(cli.app, ["list"])
    assert result.exit_code == 0, result.output
    for row in build.SUITES:
        assert f"| {row.name} |" in result.output
        line = next(li for li in result.output.splitlines() if li.startswith(f"| {row.name} |"))
        assert f"| ~{row.quick_seconds:.0f} s |" in line
    assert "tiny, quick, paper" in result.output and "| all |" in result.output


def test_python_dash_m_runs_the_cli():
    done = subprocess.run([sys.executable, "-m", "btlt_ppl", "--help"], capture_output=True, text=True, check=False)
    assert done.returncode == 0 and "diagnose" in done.stdout and "--no-cache" in done.stdout


def test_cli_turns_on_the_persistent_cache_in_the_user_cache_folder(tmp_path, monkeypatch):
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cli.compilation_cache_dir() == tmp_path / "btlt_ppl" / "jax"
    calls = []
    monkeypatch.setattr(cli.jax.config, "update", lambda name, value: calls.append((name, value)))
    assert runner.invoke(cli.app, ["list"]).exit_code == 0
    assert ("jax_compilation_cache_dir", str(tmp_path / "btlt_ppl" / "jax")) in calls
    # Every program is cached, the small ones included: a warm report recompiles nothing.
    assert ("jax_persistent_cache_min_compile_time_secs", 0.0) in calls
    calls.clear()
    assert runner.invoke(cli.app, ["--no-cache", "list"]).exit_code == 0
    assert [name for name, _ in calls] == ["jax_enable_x64"]
    assert jax.config.jax_enable_x64


def test_page_opens_with_the_verdict_links_checks_to_formulas_explains_plots_and_loads_nothing(tmp_path, monkeypatch):
    import re

    import matplotlib.pyplot as plt

    ok = make_result("demo", {"x": ((), 1.0)}, {"x_is_fine": True, "y_is_fine": False}, {})
    _suite(monkeypatch, {"case": ok})
    module = sys.modules["diagnose_suite"]
    module.__doc__ = "Demo suite.\n\n.. math::\n\n    z = (x - 1) / s\n"
    module.plot = lambda result: {"line": plt.subplots()[0]}
    module.HOW_TO_READ = {"line": "Look for the line."}
    out = tmp_path / "rep"
    runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny", "--quiet"])
    page = (out / "index.html").read_text()
    assert page.index("<h2>Verdict</h2>") < page.index("<h2>Every check</h2>")
    assert "case/y_is_fine</td>" in page  # the failing check is named in the verdict table
    assert "<a href='#formula-demo'" in page and "id='formula-demo'" in page and "z = (x - 1) / s" in page
    assert "How to read this.</b> Look for the line." in page
    assert 'name="viewport"' in page
    assert not re.search(r"""(src|href)\s*=\s*['"]?(https?:)?//""", page) and "@import" not in page
