"""The default run compiles at XLA's level 0 (``tests/conftest.py``); what depends on codegen runs again at the default level.

Most of the suite checks mathematics, which level 0 computes with the same
IEEE operations. A few tests compare programs that XLA compiled for different
shapes bit for bit (seeds split over threads, a seed alone against a batch,
thinned and final records against the full one, a sweep in chunks of any
size), or check the compiled program itself (no key-sized copy, float32 drift
within a few ulps, the learner's Q-values against a plainly jitted value
iteration). Those hold for the programs that users run only if they hold at
XLA's default level. Here they run at that level, in a fresh process.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: The default-suite tests whose verdict can depend on XLA's code generation.
CODEGEN_SENSITIVE = (
    "tests/learning/test_rollout.py::test_seeds_split_over_worker_threads_give_the_same_dataset",
    "tests/learning/test_rollout.py::test_replay_novelty_equals_a_replay_per_setting_bit_for_bit",
    "tests/learning/test_active.py::test_vmapped_planned_runs_equal_each_seed_run_alone",
    "tests/learning/test_rollout_record.py",
    "tests/validation/test_distributed.py::test_result_is_identical_whatever_the_chunking",
    "tests/inference/test_localizer_cost.py",
    "tests/learning/test_library.py::test_q_values_are_value_iterations_at_this_processs_xla_level",
)


@pytest.mark.slow
def test_codegen_sensitive_tests_pass_at_xlas_default_level():
    # ``-m ""`` selects every test and keeps conftest from lowering the level;
    # the run's header (conftest's pytest_report_header) must say so.
    flags = re.sub(r"--xla_backend_optimization_level=\S+", "", os.environ.get("XLA_FLAGS", "")).strip()
    command = [sys.executable, "-m", "pytest", "-m", "", "-n", "0", "-p", "no:cacheprovider", *CODEGEN_SENSITIVE]
    result = subprocess.run(command, cwd=ROOT, env={**os.environ, "XLA_FLAGS": flags}, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]
    assert "XLA backend optimisation level: default" in result.stdout, result.stdout[:2000]
    assert re.search(r"\b\d+ passed\b", result.stdout) and "skipped" not in result.stdout.splitlines()[-1], result.stdout[-2000:]
