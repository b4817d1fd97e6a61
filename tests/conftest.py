"""Test configuration: float64, a persistent XLA compilation cache, fast compiles, two workers, shared fixtures.

``pytest`` runs the files on one xdist worker per core (``-n auto --dist
loadfile`` in pyproject.toml): a file's module fixtures are built once, on one
worker, and XLA compiles on one thread, so two workers nearly halve a
compile-bound suite. A run of one file stays in this process (no workers to
start). The persistent cache is shared by the workers: JAX writes each entry
once under its key and treats an entry it cannot read as a miss.
"""

import os
import sys
import types
from pathlib import Path

os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".jax_cache")
)

# The paper report's malloc settings (btlt_ppl.cli.keep_freed_memory) made a
# test process slower (tests/learning/test_rollout.py: 63-69 s against 51-53 s);
# the CLI tests run the CLI in the worker, so a test that asks for the paper
# profile keeps glibc's defaults too.
os.environ.setdefault("BTLT_MALLOC", "system")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from btlt_ppl.cli import CACHE_MIN_COMPILE_SECONDS  # noqa: E402

# The CLI's threshold: every program is cached, so a warm re-run compiles nothing.
jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_SECONDS)


import numpy as np  # noqa: E402
import pytest  # noqa: E402

#: Files scheduled first, longest first (their module fixtures run a suite, a
#: figure module, a Dask cluster or notebooks), so that the two workers finish
#: together; the rest keep their collection order.
LONGEST_FIRST = (
    "tests/validation/test_distributed.py",
    "tests/models/test_task_identity.py",
    "tests/validation/test_sbc.py",
    "tests/test_notebooks.py",
    "tests/paper_figures/test_paper_figures.py",
    "tests/validation/test_validation_novelty.py",
    "tests/validation/test_conjugacy.py",
    "tests/edge/test_cli.py",
    "tests/inference/test_evidence_direction.py",
    "tests/envs/test_reward_keys.py",
    "tests/paper_figures/test_fig_transfer_dendrogram.py",
    "tests/testing/test_testing.py",
    "tests/validation/test_thresholds.py",
    "tests/inference/test_novelty_methods.py",
    "tests/learning/test_rollout.py",
    "tests/learning/test_active.py",
    "tests/inference/test_tracking.py",
    "tests/learning/test_rollout_record.py",
)

#: Files that share a session fixture run on one worker, which builds it once.
SAME_WORKER = {
    "tests/validation/test_conjugacy.py": "conjugacy_tiny",
    "tests/edge/test_cli.py": "conjugacy_tiny",
}


#: XLA's backend optimisation level of the default (not slow) run: level 0
#: compiles the suite's thousands of programs a quarter faster (cold: 6 min
#: 32 s against 8 min 55 s on this 2-core machine) and computes the same
#: IEEE operations, so every property and tolerance holds as at the default
#: level; only where LLVM would contract a multiply-add can a last bit differ.
#: ``pytest -m slow`` and the CLI keep XLA's default level, so CI runs both.
FAST_COMPILE_FLAG = "--xla_backend_optimization_level=0"


def pytest_configure(config):
    """Compile at :data:`FAST_COMPILE_FLAG` when slow tests are deselected (before JAX starts its backend)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if config.getoption("markexpr") == "not slow" and "xla_backend_optimization_level" not in flags:
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():  # too late: the flag would not apply
            return
        os.environ["XLA_FLAGS"] = f"{flags} {FAST_COMPILE_FLAG}".strip()


def pytest_report_header(config):
    """Say which XLA backend level this run compiles at (``tests/test_compile_levels.py`` reads it)."""
    fast = FAST_COMPILE_FLAG in os.environ.get("XLA_FLAGS", "")
    return f"XLA backend optimisation level: {'0 (FAST_COMPILE_FLAG)' if fast else 'default'}"


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_auto_num_workers(config):
    """``-n auto``: no workers for a run of one file, else xdist's one per core."""
    named = {arg.split("::")[0] for arg in config.args}
    if len(named) == 1 and Path(next(iter(named))).is_file():
        return 0
    return None


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """``--dist loadfile``, with the files of :data:`SAME_WORKER` grouped by the fixture they share."""
    if config.getvalue("dist") != "loadfile":
        return None
    from xdist.scheduler import LoadFileScheduling

    class SharedFixtureScheduling(LoadFileScheduling):
        def _split_scope(self, nodeid):
            path = nodeid.split("::")[0]
            return SAME_WORKER.get(path, path)

    return SharedFixtureScheduling(config, log)


def pytest_collection_modifyitems(config, items):
    """Move the files of :data:`LONGEST_FIRST` to the front, in that order."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::")[0], len(rank)))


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


@pytest.fixture(scope="session")
def conjugacy_tiny():
    """The conjugacy suite at its tiny sizes, seed 0 (every case's NUTS fit), computed once per process."""
    from btlt_ppl.validation import conjugacy

    return conjugacy.run("tiny", seed=0, progress=False)
