"""Plant known bugs in a copy of the package and check that the tests catch each one.

Not part of the default suite (it runs the tests several times): run it with

    .venv/bin/python tests/planted_bugs.py            # every bug
    .venv/bin/python tests/planted_bugs.py --only btlt_scale_without_count

For each bug the repository is copied to a temporary folder, one exact text
replacement is applied to the copy (it must match exactly once), and the
tests in :data:`TESTS` run against the copy. A bug is caught when at least one
test fails; the script lists the failing tests per bug and exits 1 if any bug
survives, 2 if a replacement no longer matches the source.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parent.parent

#: The tests run against every mutant: the math, the localizer, the episodes, the counterexamples,
#: the ESS that the MCMC z-test reads, the tracking filter and the tracking suite's baselines.
TESTS = tuple(
    str(path.relative_to(ROOT))
    for name in (
        "test_normal_gamma.py",
        "test_localize.py",
        "test_localizer.py",
        "test_localizer_cost.py",
        "test_novelty_methods.py",
        "test_rollout.py",
        "test_evidence_direction.py",
        "test_ess.py",
        "test_tracking.py",
        "test_tracking_suite.py",
    )
    for path in sorted((ROOT / "tests").rglob(name))
)


class Bug(NamedTuple):
    name: str
    path: str
    old: str
    new: str


BUGS = (
    Bug(
        "btlt_scale_without_count",
        "btlt_ppl/inference/likelihoods.py",
        "        + 0.5 * jnp.log(n)\n"
        "        - (tables.alpha + 0.5) * jnp.log1p(n * (scored - tables.theta) ** 2 * tables.inv_two_beta)",
        "        - (tables.alpha + 0.5) * jnp.log1p((scored - tables.theta) ** 2 * tables.inv_two_beta)",
    ),
    Bug(
        "novelty_critical_value_not_squared",
        "btlt_ppl/inference/novelty.py",
        "    return contrast.diff**2 > critical_value**2 * contrast.variance",
        "    return contrast.diff**2 > critical_value * contrast.variance",
    ),
    Bug(
        "shrinkage_term_of_beta_with_wrong_sign",
        "btlt_ppl/inference/normal_gamma.py",
        "    beta_post = beta + m2 / 2 + tau * n * (rbar - theta) ** 2 / (2 * tau_post)",
        "    beta_post = beta + m2 / 2 - tau * n * (rbar - theta) ** 2 / (2 * tau_post)",
    ),
    Bug(
        "btlt_scores_the_prior_shrunk_mean",
        "btlt_ppl/inference/localizer.py",
        '        scored = stats_b.mean if self.statistic == "sample_mean" else target.theta',
        "        scored = target.theta",
    ),
    Bug(
        "padded_tasks_cut_off_by_one",
        "btlt_ppl/inference/localizer.py",
        '        return terms._replace(**{k: getattr(terms, k)[..., :n] for k in ("btlt", "trivial", "sq_dist", "exceed")})',
        '        return terms._replace(**{k: getattr(terms, k)[..., 1 : n + 1] for k in ("btlt", "trivial", "sq_dist", "exceed")})',
    ),
    Bug(
        "generative_series_below_its_switch",
        "btlt_ppl/inference/localizer.py",
        "            large_shapes=_all_at_least(library.alpha, SERIES_FROM),",
        "            large_shapes=True,",
    ),
    Bug(
        "best_task_takes_the_last_of_tied_extremes",
        "btlt_ppl/inference/localizer.py",
        "    return jnp.min(jnp.where(hit, jnp.arange(x.shape[-1]), x.shape[-1]), axis=-1)",
        "    return jnp.max(jnp.where(hit, jnp.arange(x.shape[-1]), -1), axis=-1)",
    ),
    Bug(
        "posterior_reads_the_rounded_sums",
        "btlt_ppl/inference/localizer.py",
        "        return _offsets(total, compensation, extreme) if self.compensated else total",
        "        return total",
    ),
    Bug(
        "distance_offsets_from_the_rounded_minimum",
        "btlt_ppl/inference/localizer.py",
        "        return distances - jnp.min(distances)\n",
        "        return distances if self.compensated else distances - jnp.min(distances)\n",
    ),
    Bug(
        "novel_predictive_without_prior_spread",
        "btlt_ppl/inference/likelihoods.py",
        "    nu_scale2 = 2 * beta0 / n * (1 + n / tau0)",
        "    nu_scale2 = 2 * beta0 / n",
    ),
    Bug(
        "novel_predictive_with_the_rounded_reciprocal_of_the_count",
        "btlt_ppl/inference/likelihoods.py",
        "    nu_scale2 = 2 * beta0 / n * (1 + n / tau0)",
        "    nu_scale2 = 2 * beta0 * (1 / tau0 + 1 / n)",
    ),
    Bug(
        "novel_predictive_rounding_pi_and_log_n_apart_from_btlt",
        "btlt_ppl/inference/likelihoods.py",
        "        _log_norm_student(alpha0, beta0)\n        + _half_log_count(n)\n        - 0.5 * jnp.log1p(n / tau0)\n",
        "        log_gamma_half_ratio(alpha0)\n        - 0.5 * jnp.log(jnp.pi * nu_scale2)\n",
    ),
    Bug(
        "novel_predictive_without_the_prior_spread_in_its_normaliser",
        "btlt_ppl/inference/likelihoods.py",
        "        - 0.5 * jnp.log1p(n / tau0)\n",
        "",
    ),
    Bug(
        "ess_without_geyer_monotone_sequence",
        "btlt_ppl/testing/ess.py",
        "    stored = np.where(lowered[..., None], (previous / 2.0)[..., None], stored)",
        "    stored = stored",
    ),
    Bug(
        "ess_keeps_a_negative_last_pair",
        "btlt_ppl/testing/ess.py",
        "((index == J[:, None]) & (pair_sum >= 0))",
        "(index == J[:, None])",
    ),
    Bug(
        "ess_without_the_tau_floor",
        "btlt_ppl/testing/ess.py",
        "    tau = np.maximum(tau, 1 / np.log10(size))",
        "    tau = tau",
    ),
    Bug(
        "tracking_count_table_off_by_one",
        "btlt_ppl/inference/tracking.py",
        "    index = jnp.minimum(count, _RATIO_COUNTS - 1).astype(jnp.int32)",
        "    index = jnp.minimum(count + 1, _RATIO_COUNTS - 1).astype(jnp.int32)",
    ),
    Bug(
        "tracking_count_table_in_whole_counts",
        "btlt_ppl/inference/tracking.py",
        "    table = log_gamma_half_ratio(alpha0 + jnp.arange(_RATIO_COUNTS, dtype=alpha.dtype) / 2)",
        "    table = log_gamma_half_ratio(alpha0 + jnp.arange(_RATIO_COUNTS, dtype=alpha.dtype))",
    ),
    Bug(
        "tracker_default_keeps_fewer_runs_than_the_suite_validates",
        "btlt_ppl/inference/tracking.py",
        "NUM_RUNS = 512\n",
        "NUM_RUNS = 256\n",
    ),
    Bug(
        "restarted_localizer_keeps_the_old_epoch_s_statistics",
        "validation/tracking.py",
        "x.at[k].set(jnp.where(stale, e, v))",
        "x.at[k].set(v)",
    ),
)

_IGNORE = shutil.ignore_patterns(".git", ".venv", ".jax_cache", "__pycache__", ".pytest_cache", ".hypothesis", "report")


def _mutant(bug: Bug, folder: Path) -> Path:
    """A copy of the repository with ``bug`` applied; the installed mapping's sub-packages linked in."""
    copy = folder / "repo"
    shutil.copytree(ROOT, copy, ignore=_IGNORE, symlinks=True)
    target = copy / bug.path
    source = target.read_text()
    if source.count(bug.old) != 1:
        raise LookupError(f"{bug.name}: the text to replace occurs {source.count(bug.old)} times in {bug.path}")
    target.write_text(source.replace(bug.old, bug.new))
    # btlt_ppl/models etc. are relative links to the copy's own top-level
    # folders, so PYTHONPATH=copy imports the mutant everywhere.
    return copy


def _failing_tests(copy: Path, tests) -> list[str]:
    env = dict(os.environ, PYTHONPATH=str(copy), JAX_COMPILATION_CACHE_DIR=str(ROOT / ".jax_cache"))
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rf", *tests],
        cwd=copy,
        env=env,
        capture_output=True,
        text=True,
    )
    failing = re.findall(r"^(?:FAILED|ERROR) (\S+)", run.stdout, flags=re.MULTILINE)
    # pytest exits 1 when tests fail; any other failure (a conftest that does not
    # import, an internal error) says nothing about the bug, so it must not pass for "caught"
    # or "not caught".
    if run.returncode not in (0, 1) or (run.returncode == 1 and not failing):
        raise RuntimeError(f"pytest could not run the tests on the mutant (exit {run.returncode}):\n{run.stdout[-2000:]}")
    return failing


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=[b.name for b in BUGS], action="append", help="plant only these bugs")
    parser.add_argument("--tests", nargs="+", default=list(TESTS), help="test paths to run on each mutant")
    args = parser.parse_args(argv)
    survivors = []
    for bug in BUGS:
        if args.only and bug.name not in args.only:
            continue
        with tempfile.TemporaryDirectory(prefix=f"btlt-{bug.name}-") as folder:
            try:
                copy = _mutant(bug, Path(folder))
            except LookupError as err:
                print(err, file=sys.stderr)
                return 2
            failed = _failing_tests(copy, args.tests)
        print(f"{bug.name}: {'caught by ' + str(len(failed)) + ' tests' if failed else 'NOT CAUGHT'}")
        for name in failed:
            print(f"    {name}")
        if not failed:
            survivors.append(bug.name)
    if survivors:
        print(f"bugs that no test caught: {', '.join(survivors)}")
        return 1
    print("every planted bug fails at least one test")
    return 0


if __name__ == "__main__":
    sys.exit(main())
