r"""Novelty detection methods compared: the paper's z-test, Bonferroni, and the Bayesian :math:`T_{n+1}` (SPEC section 7).

Three methods, each with one level :math:`c` swept over :data:`LEVELS`:

- ``paper_z``: the paper's rule, some tested pair with
  :math:`|z| > \Phi^{-1}((1 + c)/2)` (``min_samples`` 7);
- ``bonferroni``: some tested pair with Student-t :math:`p_t \le (1 - c)/P`,
  the running test of the anytime localizer at the fixed :math:`m = P`
  (Holm's global decision is the same at the same :math:`m`);
- ``bayes``: :math:`P(T_{n+1} \mid \mathrm{data}) > c`
  (:meth:`~btlt_ppl.inference.Localizer.prob_novel`).

**Grid world** (four-corner suite, random exploration, under both keyings
of :mod:`btlt_ppl.envs.keys` side by side along ``reward_key``): run
``j`` targets library task ``j mod n``; the same actions and reward noise
(common random numbers) are fed once as the library task (**in library**:
any flag is a false novelty) and once as that task with every goal mean
raised by ``shift_sd`` goal standard deviations (**novel**: a flag is a
detection). Per method and level: the fraction of runs flagged at each
curve step (false-novelty rate and detection rate over time), the fraction
flagged at least once by the end, and the first flag (detection delay); the
pairs (false novelty ever, detection ever) over the levels are the trade-off
curve.

**On their own models** (gated): the type-I error of the corrected tests at
:math:`c = 0.95` on null targets drawn from a library task's normal reward
laws at ``null_count`` rewards per pair, tested against the true task with a
vanishing target prior (the target's own variance estimate, a near-classical
Student-t :math:`p`), at or below 5 % by a one-sided binomial bound; and the reliability of :math:`P(T_{n+1})` on
targets drawn from its own generative model (a library task or, with
probability :math:`1/(n+1)`, a new task from :func:`~btlt_ppl.inference.novel_task_prior`)
at the per-pair counts of the first ``calibration_steps`` of a grid-world run.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr
from jax.scipy.stats import norm
from matplotlib.figure import Figure
from scipy import stats

from btlt_ppl.envs.keys import REWARD_KEYS, key_index
from btlt_ppl.inference import novel_task_prior, novelty_posterior, novelty_test
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats, variance_mean
from btlt_ppl.inference.priors import subjective_prior
from btlt_ppl.learning.rollout import make_localizer, replay_novelty
from btlt_ppl.validation.kit import curve_steps, explore, target_params
from btlt_ppl.validation.libraries import LIBRARY_SIZES, four_corner_library
from btlt_ppl.validation.results import make_result, result_settings
from btlt_ppl.validation.sizes import check_count as _check_count
from btlt_ppl.validation.sizes import resolve_sizes

__all__ = ["CASES", "LEVELS", "DETECTORS", "SIZES", "TITLE", "describe", "plot", "run"]

TITLE = "Novelty detection: the paper's z-test vs Bonferroni vs the Bayesian novel task"

#: The novelty detectors compared (the ``technique`` coordinate of the result).
DETECTORS = ("paper_z", "bonferroni", "bayes")
LEVELS = (0.8, 0.9, 0.95, 0.99, 0.999)
CASES = ("in_library", "novel")
NOMINAL = 0.95
#: Bounds with this false-alarm rate each (one-sided binomial, and per
#: reliability bin a two-sided normal 4-SE band).
BOUND_QUANTILE = 0.999
RELIABILITY_SE = 4.0
RELIABILITY_BINS = (0.1, 0.3, 0.5, 0.7, 0.9)

SIZES = {
    "tiny": {
        "slip": 0.01, "num_tasks": 4, "width": 5, "height": 5, "samples_per_pair": 500,
        "runs_per_task": 4, "num_steps": 1500, "num_curve_points": 25, "shift_sd": 4.0,
        "null_reps": 2000, "null_count": 60, "calibration_reps": 3000, "calibration_steps": 60,
    },
    "quick": {
        "slip": 0.01, "num_tasks": 14, "width": 10, "height": 10, "samples_per_pair": 10_000,
        "runs_per_task": 2, "num_steps": 5000, "num_curve_points": 60, "shift_sd": 4.0,
        "null_reps": 4000, "null_count": 60, "calibration_reps": 6000, "calibration_steps": 300,
    },
    "paper": {
        "slip": 0.01, "num_tasks": 14, "width": 10, "height": 10, "samples_per_pair": 10_000,
        "runs_per_task": 16, "num_steps": 20_000, "num_curve_points": 120, "shift_sd": 4.0,
        "null_reps": 20_000, "null_count": 60, "calibration_reps": 30_000, "calibration_steps": 300,
    },
}

_KEY_TAG = 13


@partial(jax.jit, static_argnames=("world", "num_steps"))
def _trajectories(keys, params, localizer, world, num_steps):
    rec = explore(keys, params, localizer, world, num_steps)
    return rec.pair, rec.outcome, rec.reward


@jax.jit
def _flags(localizer, keys, rewards):
    """Flags ``[method, level, run, step]`` of the runs with reward keys ``keys`` and ``rewards`` ``[run, step]``.

    The two tests' levels are settings of one :func:`~btlt_ppl.learning.rollout.replay_novelty`
    per run: the correction is a static choice, so each test is a group, and
    within a group only the level's field varies.
    """
    level = 1 - jnp.asarray(LEVELS)
    settings = (
        {"critical_value": norm.ppf(1 - level / 2)},
        {"correction": "bonferroni", "pair_level": level / localizer.num_pairs},
    )

    def one_run(run_keys, run_rewards):
        out = replay_novelty(localizer, run_keys, run_rewards, settings)
        bayes = out.prob_novel[None, :] > jnp.asarray(LEVELS)[:, None]
        return jnp.concatenate([*out.flags, bayes])  # [method * level, step]

    flags = jax.vmap(one_run)(keys, rewards)
    return flags.reshape(flags.shape[0], len(DETECTORS), len(LEVELS), -1).transpose(1, 2, 0, 3)


def _numpy_rng(key) -> np.random.Generator:
    """A NumPy generator seeded by a JAX key's data (reproducible from the suite's seed)."""
    return np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel().tolist())


@partial(jax.jit, static_argnames="correction")
def _rejection_rate(task: NormalGamma, mean, m2, count, correction):
    counts = jnp.full(task.theta.shape, count, mean.dtype)
    # A vanishing target prior: the target's variance estimate is its own
    # (m2/(n - 2)) and the corrected tests' t has n degrees of freedom, close
    # to the classical t of n - 1.
    prior = NormalGamma(*(x.astype(mean.dtype) for x in subjective_prior(0.0, 1e-6, 1e-3, 1e-6, shape=task.theta.shape)))

    def reject(mean, m2):
        stats = RewardStats(counts, mean, m2)
        return novelty_test(task, stats, NOMINAL, 7, correction, target_prior=prior).is_novel

    return jnp.mean(jax.vmap(reject)(mean, m2))


def _type_one_error(library: NormalGamma, key, num_reps: int, count: int) -> dict:
    r"""Rejection rates of the tests of a null target against its own library task 0.

    Null targets have ``count`` normal rewards per pair from task 0's reward
    law, summarised exactly: the sample mean is normal and the sum of squared
    deviations is :math:`\sigma^2 \chi^2_{n-1}`, independent of it. The draws
    are NumPy's (seeded by ``key``), whose chi-square sampler is about 20
    times faster here than ``jax.random.chisquare``; the tests compare the
    sample means with task 0's means. They run in float32 whatever the
    library's precision: the rates are means of decisions, a float32
    :math:`p_t` near the Bonferroni level :math:`0.05/P` is exact to about
    1e-6 relative (so only a pair within that of the level could decide
    differently), and ``jax.scipy.special.betainc`` takes about 3 times longer
    in float64 (9 s against 3 s for the 4000 x 3200 p-values of the quick profile).
    """
    task = NormalGamma(*(jnp.asarray(x[0], jnp.float32) for x in library))
    shape = task.theta.shape
    dtype = jnp.float32
    sd = np.sqrt(np.asarray(variance_mean(task)))
    rng = _numpy_rng(key)
    mean = np.asarray(task.theta) + sd / np.sqrt(count) * rng.standard_normal((num_reps, *shape))
    m2 = sd**2 * rng.chisquare(count - 1, (num_reps, *shape))
    mean, m2 = jnp.asarray(mean, dtype), jnp.asarray(m2, dtype)
    return {
        c: float(_rejection_rate(task, mean, m2, float(count), c)) for c in ("none", "bonferroni", "holm")
    }


def _calibration(library: NormalGamma, key, num_reps: int, count):
    """``(P(novel), is novel)`` for targets drawn from the novelty posterior's own model.

    Only the pairs with a count enter the posterior (``min_samples`` 1), so
    the targets are drawn, and scored, on those pairs alone.
    """
    num_tasks = library.theta.shape[0]
    seen = np.flatnonzero(np.asarray(count).ravel() > 0)
    library = NormalGamma(*(jnp.broadcast_to(x, library.theta.shape).reshape(num_tasks, -1)[:, seen] for x in library))
    count = jnp.asarray(count).ravel()[seen]
    novel_prior = novel_task_prior(library)
    key_task, key_t = jax.random.split(key)
    truth = jax.random.randint(key_task, (num_reps,), 0, num_tasks + 1)
    stacked = NormalGamma(*(jnp.concatenate([x, y[None]]) for x, y in zip(library, novel_prior)))
    chosen = NormalGamma(*(x[truth] for x in stacked))
    is_novel = (truth == num_tasks)[:, None]
    scale2 = chosen.beta / chosen.alpha * (jnp.where(is_novel, 1 / chosen.tau, 0.0) + 1 / count)
    mean = chosen.theta + jnp.sqrt(scale2) * jax.random.t(key_t, 2 * chosen.alpha, chosen.theta.shape)
    p_novel = _prob_novel(library, novel_prior, count, mean)
    return np.asarray(p_novel), np.asarray(truth == num_tasks)


@jax.jit
def _prob_novel(library, novel_prior, count, means):
    def one(m):
        return novelty_posterior(library, novel_prior, RewardStats(count, m, jnp.zeros_like(m)))[-1]

    return jax.vmap(one)(means)


def _reliability(p, hit):
    edges = np.digitize(p, RELIABILITY_BINS)
    rows = []
    for b in range(len(RELIABILITY_BINS) + 1):
        sel = edges == b
        k = int(sel.sum())
        rows.append((k, p[sel].mean() if k else np.nan, hit[sel].mean() if k else np.nan))
    return np.array(rows, float)


def _reliable(table) -> bool:
    """Every bin of 30 or more targets within the 4-SE binomial band of its mean prediction."""
    k, pred, obs = np.asarray(table).T
    se = np.sqrt(np.maximum(pred * (1 - pred), 1e-3) / np.maximum(k, 1))
    return bool(np.all((k < 30) | (np.abs(obs - pred) < RELIABILITY_SE * se + 1e-3)))


def _check_sizes(sizes: dict) -> dict:
    out = dict(sizes)
    out["slip"] = float(sizes["slip"])
    if not 0 <= out["slip"] < 1:
        raise ValueError(f"slip must lie in [0, 1); got {sizes['slip']!r}")
    for name in ("num_tasks", "width", "height", "runs_per_task", "num_steps", "num_curve_points",
                 "null_reps", "calibration_reps", "calibration_steps"):
        out[name] = _check_count(name, sizes[name])
    out["samples_per_pair"] = _check_count("samples_per_pair", sizes["samples_per_pair"], 2)
    out["null_count"] = _check_count("null_count", sizes["null_count"], 8)
    out["shift_sd"] = float(sizes["shift_sd"])
    if not out["shift_sd"] > 0:
        raise ValueError(f"shift_sd must be > 0; got {sizes['shift_sd']!r}")
    return out


def run(profile: str = "quick", seed: int = 0, progress: bool = True, **overrides) -> xr.Dataset:
    """Run the novelty-methods suite (module docstring).

    Parameters
    ----------
    profile : {"tiny", "quick", "paper"}
    seed : int
        Run ``j`` explores with ``split(fold_in(key(seed), 13), runs)[j]``;
        the simulations use further folds of the same key.
    progress : bool
        Unused: the suite is three jitted calls.
    **overrides
        Replace entries of ``SIZES[profile]``.

    Raises
    ------
    ValueError
        For an unknown profile or override, or sizes out of range.
    """
    sizes = _check_sizes(resolve_sizes(SIZES, profile, overrides))
    _check_count("seed", seed, 0)
    libraries = {
        k: four_corner_library(**{n: sizes[n] for n in LIBRARY_SIZES}, seed=0, reward_key=k) for k in REWARD_KEYS
    }
    library = libraries["pair"]
    num_runs = library.num_tasks * sizes["runs_per_task"]
    targets = np.arange(num_runs) % library.num_tasks
    key = jax.random.fold_in(jax.random.key(seed), _KEY_TAG)
    keys = jax.random.split(key, num_runs)
    params = target_params(library, targets)
    shifted = params._replace(goal_mean=params.goal_mean + sizes["shift_sd"] * params.goal_std)
    localizer = make_localizer(library)
    # Random exploration ignores the localizer: each case is explored once and
    # replayed under both keyings, which then see identical rewards.
    flags, pairs = {}, None
    for case, p in zip(CASES, (params, shifted)):
        pairs, outcomes, rewards = _trajectories(keys, p, localizer, library.world, sizes["num_steps"])
        flags[case] = np.stack(
            [
                np.asarray(_flags(make_localizer(lib), key_index(lib.world, k, pairs, outcomes), rewards))
                for k, lib in libraries.items()
            ]
        )  # [reward_key, method, level, run, step]
    steps = curve_steps(sizes["num_steps"], sizes["num_curve_points"])
    flagged = np.stack([flags[c] for c in CASES], axis=1)  # [reward_key, case, method, level, run, step]
    ever = np.logical_or.accumulate(flagged, axis=-1)
    first = np.where(ever[..., -1], np.argmax(flagged, axis=-1) + 1.0, np.nan)

    post = NormalGamma(*(jnp.asarray(x) for x in library.posterior))
    rates = _type_one_error(post, jax.random.fold_in(key, 1), sizes["null_reps"], sizes["null_count"])
    # Counts of the first steps of run 0: few visits per pair, so that P(novel) spans (0, 1).
    last_pairs = np.asarray(pairs[0, : sizes["calibration_steps"]])
    count = np.bincount(last_pairs, minlength=localizer.num_pairs).reshape(post.theta.shape[1:]).astype(float)
    p_novel, hit = _calibration(post, jax.random.fold_in(key, 2), sizes["calibration_reps"], jnp.asarray(count))
    table = _reliability(p_novel, hit)

    grid = ("reward_key", "case", "technique", "level")
    run_axis = len(grid)
    data_vars = {
        "flag_rate_curve": (grid + ("curve_step",), flagged[..., steps - 1].mean(run_axis)),
        "ever_flagged_curve": (grid + ("curve_step",), ever[..., steps - 1].mean(run_axis)),
        "ever_flagged": (grid, ever[..., -1].mean(run_axis)),
        "first_flag": (grid + ("run",), first),
        "median_first_flag": (grid, np.median(np.nan_to_num(first, nan=np.inf), axis=run_axis)),
        "type_one_error": (("correction",), np.array(list(rates.values()))),
        "reliability_count": (("prob_bin",), table[:, 0]),
        "reliability_predicted": (("prob_bin",), table[:, 1]),
        "reliability_observed": (("prob_bin",), table[:, 2]),
        "target": (("run",), targets),
        "calibration_prob_novel": (("calibration_rep",), p_novel),
        "calibration_is_novel": (("calibration_rep",), hit),
    }
    coords = {
        "reward_key": list(REWARD_KEYS), "case": list(CASES), "technique": list(DETECTORS), "level": list(LEVELS), "curve_step": steps,
        "run": np.arange(num_runs), "correction": list(rates),
        "prob_bin": [f"<{b}" for b in RELIABILITY_BINS] + [f">={RELIABILITY_BINS[-1]}"],
    }
    bound = stats.binom.ppf(BOUND_QUANTILE, sizes["null_reps"], 1 - NOMINAL) / sizes["null_reps"]
    false_ever = ever[0, 0, :, :, :, -1].mean(-1)  # pair keys, in library: [method, level]
    checks = {
        "bonferroni_type_one_error_at_most_nominal": rates["bonferroni"] <= bound,
        "holm_type_one_error_at_most_nominal": rates["holm"] <= bound,
        "uncorrected_type_one_error_exceeds_nominal": rates["none"] > bound,
        "bayes_novelty_posterior_reliable": _reliable(table),
        "flags_non_increasing_in_level": bool(np.all(flagged[:, :, :, 1:] <= flagged[:, :, :, :-1])),
        "paper_z_loosest_flags_more_library_runs_than_bonferroni": bool(false_ever[0, 0] >= false_ever[1, 2]),
    }
    settings = dict(profile=profile, seed=seed, policy="random", novelty_min_samples=7,
                    target_prior="across_library_prior(tau='moment')", reward_keys=list(REWARD_KEYS),
                    bound_quantile=BOUND_QUANTILE, num_runs=num_runs, **sizes)
    return make_result("novelty", data_vars, {k: bool(v) for k, v in checks.items()}, settings, coords)


def plot(result: xr.Dataset) -> dict[str, Figure]:
    """Rates over time at c = 0.95, the trade-off curves and the reliability diagram, from a (saved) result."""
    keys = [str(k) for k in result.reward_key.values]
    over_time = Figure(figsize=(12, 4.2 * len(keys)), layout="constrained")
    steps = result.curve_step.values
    for row, reward_key in zip(over_time.subplots(len(keys), 2, sharey=True, squeeze=False), keys):
        for ax, case, label in zip(row, CASES, ("false novelty", "detection")):
            one = result.sel(reward_key=reward_key, case=case, level=NOMINAL)
            for m in DETECTORS:
                ax.plot(steps, one.flag_rate_curve.sel(technique=m), label=f"{m} (now)")
                ax.plot(steps, one.ever_flagged_curve.sel(technique=m), ls=":", label=f"{m} (ever)")
            ax.set(xscale="log", ylim=(-0.02, 1.02), xlabel="world steps", ylabel=f"{label} rate",
                   title=f"{reward_key}-keyed, {case.replace('_', ' ')} targets, level {NOMINAL}")
            ax.legend(fontsize="small")
    trade = Figure(figsize=(6 * len(keys), 5), layout="constrained")
    for ax, reward_key in zip(np.atleast_1d(trade.subplots(1, len(keys))), keys):
        one = result.sel(reward_key=reward_key)
        for m in DETECTORS:
            ax.plot(one.ever_flagged.sel(case="in_library", technique=m),
                    one.ever_flagged.sel(case="novel", technique=m), "o-", label=m)
        ax.plot([0, 1], [0, 1], color="grey", lw=0.8)
        ax.set(xlabel="false novelty (library runs ever flagged)", ylabel="detection (novel runs ever flagged)",
               title=f"{reward_key}-keyed: trade-off over the levels", xlim=(-0.02, 1.02), ylim=(-0.02, 1.02))
        ax.legend()
    reliability = Figure(figsize=(5, 5), layout="constrained")
    ax = reliability.subplots()
    ok = result.reliability_count.values > 0
    ax.plot(result.reliability_predicted.values[ok], result.reliability_observed.values[ok], "o-")
    ax.plot([0, 1], [0, 1], color="grey", lw=0.8)
    ax.set(xlabel="predicted P(novel)", ylabel="observed novel frequency", title="Bayesian novelty: reliability")
    return {"over_time": over_time, "trade_off": trade, "reliability": reliability}


def describe(result: xr.Dataset) -> str:
    """A short paragraph of what the numbers show."""
    s = result_settings(result)
    parts = []
    for reward_key in result.reward_key.values:
        at = result.sel(level=NOMINAL, reward_key=reward_key)
        rows = ", ".join(
            f"{m}: false novelty {float(at.ever_flagged.sel(case='in_library', technique=m)):.0%}, detection "
            f"{float(at.ever_flagged.sel(case='novel', technique=m)):.0%} (median first flag "
            f"{float(at.median_first_flag.sel(case='novel', technique=m)):.0f} steps)"
            for m in DETECTORS
        )
        one = result.sel(reward_key=reward_key)
        gap = (one.ever_flagged.sel(case="novel") - one.ever_flagged.sel(case="in_library")).max("level")
        parts.append(
            f"{reward_key}-keyed at level {NOMINAL}: {rows}; best detection minus false novelty over the "
            f"levels: {str(gap.idxmax('technique').values)} ({float(gap.max()):.0%})."
        )
    at = result.sel(level=NOMINAL, reward_key="pair")
    t1 = result.type_one_error
    return (
        f"<p>{s['num_runs']} random-exploration runs of {s['num_steps']:,} steps at slip {s['slip']:g}; novel "
        f"targets have every goal mean raised by {s['shift_sd']:g} goal sd. " + " ".join(parts) + " "
        f"On null targets of the model at one time the type-I error is {float(t1.sel(correction='none')):.3f} "
        f"uncorrected, {float(t1.sel(correction='bonferroni')):.3f} Bonferroni, {float(t1.sel(correction='holm')):.3f} "
        f"Holm (nominal {1 - NOMINAL:.2f}). Repeated at every step of the pair-keyed grid-world runs, the "
        f"paper's test falsely flags {float(at.ever_flagged.sel(case='in_library', technique='paper_z')):.0%} "
        f"of library runs at least once, the running Bonferroni "
        f"{float(at.ever_flagged.sel(case='in_library', technique='bonferroni')):.0%}. With pair keys under "
        "slip, a mixture pair seen a few times with a rare slip reward is many standard deviations from every "
        "library task's t-law of its mean, and the novel task, whose per-pair variance is less well known, "
        "explains it better; keyed by transition there are no mixtures.</p>"
    )
