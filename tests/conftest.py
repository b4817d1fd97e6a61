"""Test configuration: float64, a persistent XLA compilation cache, shared fixtures."""

import os
import sys
import types
from pathlib import Path

os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".jax_cache")
)

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


import numpy as np  # noqa: E402
import pytest  # noqa: E402


def _fake_suite(passed=True, interrupt=False, keyed=False):
    """A module that follows the report's suite contract, in milliseconds."""
    from btlt_ppl.report import build as report
    from btlt_ppl.validation.results import make_result

    module = types.ModuleType("fake_suite")
    module.TITLE = "A fake suite"
    module.SIZES = {p: {} for p in report.PROFILES}

    def run(profile, seed=0, progress=True, **options):
        if interrupt:
            raise KeyboardInterrupt
        settings = {"seed": seed, "profile": profile, **options}
        return make_result("fake", {"x": (("i",), np.arange(3.0) + seed)}, {"x_is_fine": passed}, settings)

    if keyed:
        unkeyed = run

        def run(profile, seed=0, progress=True, reward_key="pair"):
            return unkeyed(profile, seed, progress, reward_key=reward_key)

    def plot(result):
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots()
        ax.plot(result.x.values)
        return {"line": fig}

    module.run, module.plot = run, plot
    module.describe = lambda result: "<p>fake description</p>"
    return module


@pytest.fixture
def fake_report_suite(monkeypatch):
    """Replace the report's suites by one fake suite: ``fake_report_suite(passed=..., interrupt=...)``."""
    from btlt_ppl.report import build as report

    def install(**kwargs):
        monkeypatch.setitem(sys.modules, "fake_suite", _fake_suite(**kwargs))
        from btlt_ppl.validation.registry import SuiteEntry

        keyed = kwargs.get("keyed", False)
        monkeypatch.setattr(report, "SUITES", (SuiteEntry("fake", "fake_suite", reward_key=keyed),))

    return install
