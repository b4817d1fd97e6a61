r"""Non-normal slip-induced rewards: BTLT against Trivial Bayes and MSE (SPEC sections 4-6).

The paper's central claim: with slip, the reward of a pair next to a wall or a
goal is a mixture (e.g. 0 with probability :math:`1 - \mathrm{slip}/2`, -3 with
:math:`\mathrm{slip}/2`), so Trivial Bayes, which scores every reward as
normal, swings erratically, while BTLT, which scores per-pair *means* (normal by
the central limit theorem), converges. The suite measures both halves on the
four-corner suite (14 tasks, thoroughly learned libraries from
:func:`~btlt_ppl.validation.libraries.four_corner_library`), for each slip in
:data:`SLIPS`, and, side by side along ``reward_key``, under both keyings of
the statistics (:mod:`btlt_ppl.envs.keys`): by the pair :math:`(s, a)`,
the paper's, and by the observed transition :math:`(s, a, s')`, given which
every reward is normal or constant:

1. **Exact non-normality** of the rewards given each key, from
   :func:`~btlt_ppl.envs.keys.key_reward_moments` over every task and visitable key:
   the fraction of non-normal keys (largest :math:`|\text{skewness}|` or
   :math:`|\text{excess kurtosis}|`, ``max_abs_shape``, above rounding) and
   quantiles of :math:`|\text{skewness}|` and excess kurtosis among them; and
   D'Agostino-Pearson normality tests (:func:`scipy.stats.normaltest`) on
   rewards drawn from three representative pairs of task 0
   (:data:`PAIR_KINDS`), given the pair or, transition-keyed, given the pair's
   key of largest variance.
2. **Localization** by each method of :data:`TECHNIQUES` under random exploration,
   ``num_seeds`` runs of ``num_steps`` world steps; run ``j`` targets task
   ``j mod 14`` and uses the same key at every slip (common random numbers, so
   differences between slips are not seed noise); it is explored once and
   replayed through the transition-keyed localizer of a library learned from
   the same draws (:func:`~btlt_ppl.learning.rollout.replay`), so both keyings see
   identical rewards. The target prior is
   ``across_library_prior(tau=prior_tau)``. Per keying, method and slip:

   - ``correct_rate``: the fraction of runs whose argmax (MSE: argmin) is the
     target after each step budget; ``confident_rate``: the fraction with
     :math:`P(\text{target}) \ge 0.95` (Bayesian methods only);
   - ``steps_to_settle``: the first step from which the argmax is right to the
     end of the run (``steps_to_confident``: from which
     :math:`P(\text{target}) \ge 0.95` to the end), ``num_steps + 1`` for a
     run that has not settled (:func:`~btlt_ppl.validation.kit.settle_step`);
     "for good" can only mean "to the end of the run";
   - ``num_swings``: how often the argmax changes.

Every run is one jitted :func:`~btlt_ppl.learning.rollout.localization_scan` and
one replay, vmapped over runs; all three methods share them. The figures of merit are reduced inside the
jit, so memory grows with ``seed_chunk``, not with ``num_seeds``. The runs are a
:class:`~btlt_ppl.validation.sweeps.Sweep` over slips in chunks of ``seed_chunk``
runs, run in-process or on a Dask cluster by ``runner``; run :math:`j` has its
own key, so the result does not depend on the chunking.

Checks are the parts of the claim that hold for a correct implementation
(rewards are normal exactly at slip 0; the normality test rejects the
mixtures; every method localizes at slip 0, where Trivial Bayes is the exact
likelihood; the negative control: pair-keyed Trivial Bayes swings and errs
more under slip; transition-keyed rewards are normal at every slip, pass the
normality test, restore Trivial Bayes, and agree with pair keys run by run at
slip 0). Whether BTLT beats the baselines is recorded, not gated, in
``claim_holds[claim, reward_key, slip]``: those are findings about the paper's
claims, which the report and the README state, not properties a correct
implementation must have. The table, figures and paragraph are in
:mod:`btlt_ppl.validation.slip_figures`.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from btlt_ppl.envs.keys import REWARD_KEYS, key_index
from btlt_ppl.learning.library import TaskLibrary
from btlt_ppl.learning.rollout import make_localizer, replay
from btlt_ppl.validation.kit import (
    censored_median,
    check_budgets,
    curve_steps,
    explore,
    settle_step,
    target_params,
)
from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.normality import NORMALITY_LEVEL, PAIR_KINDS, QUANTILES, non_normality
from btlt_ppl.validation.results import make_result
from btlt_ppl.validation.sizes import check_count as _check_count
from btlt_ppl.validation.sizes import resolve_sizes
from btlt_ppl.validation.slip_figures import describe, plot, table
from btlt_ppl.validation.sweeps import Sweep, SweepRunner, replication_keys

__all__ = [
    "CLAIMS",
    "CONFIDENT",
    "TECHNIQUES",
    "PAIR_KINDS",
    "SIZES",
    "SLIPS",
    "TITLE",
    "describe",
    "plot",
    "run",
    "table",
]

TITLE = "Non-normal slip-induced rewards: BTLT vs Trivial Bayes vs MSE"

SLIPS = (0.0, 0.01, 0.05, 0.1, 0.2)
#: Localization methods, in the order of the ``technique`` dimension (not
#: ``method``, which ``xarray``'s ``sel`` takes as its own keyword). A new
#: method is an added entry here and in :func:`_method_outputs`.
#: ``btlt_posterior_mean`` is BTLT read literally, scoring the target's
#: posterior mean under the target prior; ``generative`` is the exact
#: posterior of the generative task-identity model.
TECHNIQUES = ("btlt", "btlt_posterior_mean", "generative", "trivial_bayes", "mse")
#: The methods with a posterior over tasks; MSE has only an argmin.
PROBABILISTIC = ("btlt", "btlt_posterior_mean", "generative", "trivial_bayes")
#: :math:`P(\text{target})` at which a Bayesian method counts as confident.
CONFIDENT = 0.95
#: The library every suite shares (:func:`four_corner_library`).
LIBRARY = {"num_tasks": 14, "samples_per_pair": 10_000, "seed": 0}

SIZES = {
    "tiny": {
        "slips": [0.0, 0.01],
        "num_seeds": 28,
        "num_steps": 5000,
        "budgets": [1000, 5000],
        "seed_chunk": 28,
        "num_normality_samples": 2000,
        "num_curve_points": 40,
        "prior_tau": "moment",
    },
    # 5 runs per task: each run is replayed under both keyings, which doubles
    # the localizer work of the 10 per task that the pair-keyed suite ran.
    "quick": {
        "slips": list(SLIPS),
        "num_seeds": 70,
        "num_steps": 10_000,
        "budgets": [1000, 2000, 5000, 10_000],
        "seed_chunk": 70,
        "num_normality_samples": 5000,
        "num_curve_points": 100,
        "prior_tau": "moment",
    },
    "paper": {
        "slips": list(SLIPS),
        "num_seeds": 280,
        "num_steps": 20_000,
        "budgets": [1000, 2000, 5000, 10_000, 20_000],
        "seed_chunk": 70,
        "num_normality_samples": 20_000,
        "num_curve_points": 200,
        "prior_tau": "moment",
    },
}

#: Claims of the paper recorded per slip in ``claim_holds`` (not gated).
CLAIMS = ("btlt_converges", "btlt_beats_trivial_bayes", "btlt_settles_before_mse")
#: "Converges": right in at least this fraction of runs at the final budget.
#: Gated for transition-keyed Trivial Bayes under slip (the exact likelihood
#: there). Measured: 70/70 runs at every slip at 10,000 steps (quick), 27/28
#: at 5,000 (tiny), against 54-81 % for pair-keyed Trivial Bayes.
CONVERGED_RATE = 0.9
#: Every method's correct rate at slip 0 and the final budget must reach this.
#: Measured over 70 runs at 10,000 steps: BTLT 0.96, MSE 0.91, Trivial Bayes
#: 0.99; over 28 runs at 5,000 (tiny): 0.82, 0.82, 0.96. 0.6 is 3 binomial sd
#: below the lowest for 28 runs.
LOCALIZES_RATE = 0.6
#: Trivial Bayes swings at least this many times as often under slip as at
#: slip 0. Measured: 3.3 swings per run at slip 0, 15-18 at slip 0.01-0.2.
SWING_RATIO = 2.0

_KEY_TAG = 5  # folded into the seed for the exploration keys
_NORMALITY_TAG = 6


def _check_sizes(sizes: dict) -> dict:
    slips = [float(s) for s in sizes["slips"]]
    if sorted(set(slips)) != slips or slips[0] != 0.0 or len(slips) < 2 or slips[-1] >= 1:
        raise ValueError(
            f"slips must be increasing in [0, 1), start at 0 and hold a positive slip; got {sizes['slips']!r}"
        )
    out = dict(sizes, slips=slips)
    for name in ("num_seeds", "num_steps", "seed_chunk", "num_curve_points"):
        out[name] = _check_count(name, sizes[name])
    out["num_normality_samples"] = _check_count(
        "num_normality_samples", sizes["num_normality_samples"], 20
    )
    out["budgets"] = check_budgets(sizes["budgets"], out["num_steps"])
    out["prior_tau"] = _check_prior_tau(sizes["prior_tau"])
    return out


def _check_prior_tau(prior_tau):
    r"""``"moment"`` or a positive pseudo-count :math:`\tau_0` of the target prior."""
    if prior_tau == "moment":
        return prior_tau
    if isinstance(prior_tau, bool) or not isinstance(prior_tau, (int, float)) or not prior_tau > 0:
        raise ValueError(f"prior_tau must be 'moment' or a number > 0; got {prior_tau!r}")
    return float(prior_tau)


def _method_outputs(rec, literal, targets):
    r"""Per run and step: each method's best task and :math:`P(\text{target})` (NaN for MSE).

    ``rec`` are the records of the default localizer, ``literal`` those of the
    same runs through the paper-literal one (``statistic="posterior_mean"``).
    """

    def p_true(probs):
        return jnp.take_along_axis(probs, targets[:, None, None], axis=-1)[..., 0]

    probs = (rec.probs_btlt, literal.probs_btlt, rec.probs_generative, rec.probs_trivial)
    best = jnp.stack([p.argmax(-1) for p in probs] + [rec.mse_best])
    p = jnp.stack([p_true(x) for x in probs] + [jnp.full(rec.mse_best.shape, jnp.nan)])
    return best, p


def _run_metrics(rec, literal, targets, budget_index, curve_index) -> dict:
    """The per-run figures of merit of every method from the records of the runs."""
    best, p_true = _method_outputs(rec, literal, targets)  # [technique, run, step]
    correct = best == targets[:, None]
    confident = p_true >= CONFIDENT
    return {
        "correct_at": correct[..., budget_index],
        "confident_at": confident[..., budget_index],
        "correct_curve": correct[..., curve_index],
        "confident_curve": confident[..., curve_index],
        "steps_to_settle": settle_step(correct),
        "steps_to_confident": settle_step(confident),
        "num_swings": jnp.sum(best[..., 1:] != best[..., :-1], axis=-1),
    }


@partial(jax.jit, static_argnames=("world", "num_steps"))
def _localization_metrics(
    keys, params, targets, localizers, world, num_steps, budget_index, curve_index
):
    """Metrics of each keying (:data:`~btlt_ppl.envs.keys.REWARD_KEYS`), stacked on a leading axis.

    Random exploration ignores the localizer, so the runs are explored once with
    the pair-keyed ``localizers[0]`` and replayed through the others (and
    through the paper-literal localizer of each keying), keyed from the
    recorded pairs and outcomes: every keying and statistic sees identical rewards.
    """
    rec = explore(keys, params, localizers[0], world, num_steps)
    replayed = jax.vmap(replay, in_axes=(None, 0, 0))
    per_key = []
    for reward_key, localizer in zip(REWARD_KEYS, localizers):
        flat = key_index(world, reward_key, rec.pair, rec.outcome)
        keyed = rec if reward_key == REWARD_KEYS[0] else replayed(localizer, flat, rec.reward)
        literal = replayed(localizer.replace(statistic="posterior_mean"), flat, rec.reward)
        per_key.append(_run_metrics(keyed, literal, targets, budget_index, curve_index))
    return jax.tree.map(lambda *x: jnp.stack(x), *per_key)


def _library(slip: float, reward_key: str = "pair") -> TaskLibrary:
    return four_corner_library(slip=slip, reward_key=reward_key, **LIBRARY)


#: Dimensions of the per-run outputs of :func:`_localization_metrics` in a chunk.
_METRIC_DIMS = {
    "correct_at": ("reward_key", "technique", "replication", "budget"),
    "confident_at": ("reward_key", "technique", "replication", "budget"),
    "correct_curve": ("reward_key", "technique", "replication", "curve_step"),
    "confident_curve": ("reward_key", "technique", "replication", "curve_step"),
    "steps_to_settle": ("reward_key", "technique", "replication"),
    "steps_to_confident": ("reward_key", "technique", "replication"),
    "num_swings": ("reward_key", "technique", "replication"),
}


def _slip_chunk(slip, replications, seed, sizes) -> xr.Dataset:
    """Runs ``replications`` (target ``j mod 14``) at ``slip``: the chunk function of the slip sweep.

    Run :math:`j` explores with key ``fold_in(fold_in(key(seed), 5), j)`` at
    every slip (common random numbers), and is scored under every keying.
    """
    libraries = [_library(slip, reward_key) for reward_key in REWARD_KEYS]
    keys = replication_keys(jax.random.fold_in(jax.random.key(seed), _KEY_TAG), jnp.asarray(replications))
    targets = np.asarray(replications) % libraries[0].num_tasks
    metrics = jax.device_get(
        _localization_metrics(
            keys,
            target_params(libraries[0], targets),
            jnp.asarray(targets),
            [make_localizer(library, prior_tau=sizes["prior_tau"]) for library in libraries],
            libraries[0].world,
            sizes["num_steps"],
            jnp.asarray(sizes["budgets"]) - 1,
            jnp.asarray(curve_steps(sizes["num_steps"], sizes["num_curve_points"])) - 1,
        )
    )
    return xr.Dataset({k: (_METRIC_DIMS[k], v) for k, v in metrics.items()})


def _claims(correct_rate, median_settle) -> np.ndarray:
    """``claim_holds[claim, reward_key, slip]`` at the final budget (:data:`CLAIMS`)."""
    btlt, trivial, mse = (TECHNIQUES.index(m) for m in ("btlt", "trivial_bayes", "mse"))
    final = correct_rate[..., -1]  # [reward_key, technique, slip]
    return np.stack(
        [
            final[:, btlt] >= CONVERGED_RATE,
            final[:, btlt] > final[:, trivial],
            median_settle[:, btlt] < median_settle[:, mse],
        ]
    )


def _checks(ds: xr.Dataset) -> dict[str, bool]:
    slips = ds.slip.values
    positive = slips > 0
    pair, transition = ds.sel(reward_key="pair"), ds.sel(reward_key="transition")
    final = pair.correct_rate.isel(budget=-1)
    trivial = final.sel(technique="trivial_bayes").values
    swings = pair.mean_swings.sel(technique="trivial_bayes").values
    pvalues = pair.normaltest_pvalue
    keyed_trivial = transition.correct_rate.isel(budget=-1).sel(technique="trivial_bayes").values
    keyed_p = transition.normaltest_pvalue.sel(pair_kind=["goal_slip", "goal_entry"]).values
    return {
        "rewards_normal_exactly_at_slip_0": bool(pair.fraction_non_normal.values[0] == 0),
        "rewards_non_normal_at_every_slip_above_0": bool(
            np.all(pair.fraction_non_normal.values[positive] > 0)
        ),
        "normaltest_rejects_every_slip_mixture": bool(
            np.all(pvalues.values[positive] < NORMALITY_LEVEL)
        ),
        "normaltest_keeps_goal_entry_at_slip_0": bool(
            pvalues.sel(pair_kind="goal_entry").values[0] > NORMALITY_LEVEL
        ),
        "every_method_localizes_at_slip_0": bool(np.all(final.values[:, 0] >= LOCALIZES_RATE)),
        # With normal rewards BTLT's t-law of the sample mean is exact up to the
        # library's small uncertainty: measured 1.00 (56 runs of 6,000 steps).
        "btlt_converges_at_slip_0": bool(final.sel(technique="btlt").values[0] >= CONVERGED_RATE),
        "trivial_bayes_converges_at_slip_0": bool(trivial[0] >= CONVERGED_RATE),
        "trivial_bayes_errs_more_under_slip": bool(np.all(trivial[positive] < trivial[0])),
        "trivial_bayes_swings_more_under_slip": bool(
            np.all(swings[positive] >= SWING_RATIO * swings[0])
        ),
        "transition_keyed_rewards_normal_at_every_slip": bool(
            np.all(transition.fraction_non_normal.values == 0)
        ),
        "normaltest_keeps_every_transition_key": bool(
            np.all(np.isfinite(keyed_p)) and np.all(keyed_p > NORMALITY_LEVEL)
        ),
        # At slip 0 every pair has one next state, so both keyings score the
        # same statistics: run by run, the same settling step and swings.
        "transition_keys_restore_trivial_bayes_under_slip": bool(
            np.all(keyed_trivial[positive] >= CONVERGED_RATE)
            and np.all(keyed_trivial[positive] > trivial[positive])
        ),
        "keyings_agree_at_slip_0": all(
            np.array_equal(
                pair[name].values[:, 0], transition[name].values[:, 0], equal_nan=True
            )
            for name in ("steps_to_settle", "num_swings")
        ),
    }


def run(
    profile: str = "quick",
    seed: int = 0,
    progress: bool = True,
    runner: SweepRunner | None = None,
    **overrides,
) -> xr.Dataset:
    r"""Run the slip suite.

    Parameters
    ----------
    profile : {"tiny", "quick", "paper"}
        Sizes from :data:`SIZES`.
    seed : int
        Seeds the exploration keys (run ``j`` uses
        ``fold_in(fold_in(key(seed), 5), j)`` at every slip) and the
        normality samples. The libraries are the shared ones of seed 0.
    progress : bool
        Show a progress bar over slips and seed chunks (with the default ``runner``).
    runner : SweepRunner, optional
        Runs the chunks of (slip, ``seed_chunk`` runs) (in-process by default;
        a Dask client, a chunk store and resume through
        :class:`~btlt_ppl.validation.sweeps.SweepRunner`).
    **overrides
        Replace entries of ``SIZES[profile]`` (``slips``, ``num_seeds``,
        ``num_steps``, ``budgets``, ``seed_chunk``, ``num_normality_samples``,
        ``num_curve_points``, ``prior_tau``: ``"moment"`` or the target
        prior's pseudo-count :math:`\tau_0`).

    Returns
    -------
    xarray.Dataset
        A labelled result over ``reward_key`` (:data:`~btlt_ppl.envs.keys.REWARD_KEYS`),
        ``technique`` (:data:`TECHNIQUES`), ``slip``, ``budget``, ``curve_step``,
        ``run``, ``pair_kind``, ``quantile`` and ``pair`` (see the module
        docstring), with checks and ``claim_holds[claim, reward_key, slip]``.

    Raises
    ------
    ValueError
        For an unknown profile or override, or sizes out of range.
    """
    sizes = _check_sizes(resolve_sizes(SIZES, profile, overrides))
    _check_count("seed", seed, 0)
    slips = sizes["slips"]
    runner = SweepRunner(progress=progress) if runner is None else runner
    per_slip_normal = []
    for i, slip in enumerate(slips):
        rng = np.random.default_rng([seed, _NORMALITY_TAG, i])
        libraries = {k: _library(slip, k) for k in REWARD_KEYS}
        per_slip_normal.append(non_normality(libraries, rng, sizes["num_normality_samples"]))

    def normal(name, reward_keys=REWARD_KEYS):
        """``name`` over [reward_key, slip, ...] (or [slip, ...] for one key)."""
        stacked = np.stack(
            [np.stack([d[k][name] for d in per_slip_normal]) for k in np.atleast_1d(reward_keys)]
        )
        return stacked if isinstance(reward_keys, tuple) else stacked[0]

    sweep = Sweep(
        name="slip",
        chunk_fn=partial(_slip_chunk, sizes=sizes),
        num_replications=sizes["num_seeds"],
        chunk_size=sizes["seed_chunk"],
        seed=seed,
        settings=tuple(slips),
        setting_dim="slip",
        config=sizes,
    )
    per_run = runner(sweep)
    # [reward_key, technique, slip, run, ...]
    loc = {
        k: per_run[k].transpose("reward_key", "technique", "slip", "replication", ...).values
        for k in _METRIC_DIMS
    }
    is_bayes = np.array([m in PROBABILISTIC for m in TECHNIQUES])[:, None, None]
    run_axis = 3

    correct_rate = loc["correct_at"].mean(axis=run_axis)
    confident_rate = np.where(is_bayes, loc["confident_at"].mean(axis=run_axis), np.nan)
    num_steps = sizes["num_steps"]
    median_settle = censored_median(loc["steps_to_settle"], num_steps, axis=run_axis)
    median_confident = np.where(
        is_bayes[..., 0], censored_median(loc["steps_to_confident"], num_steps, axis=run_axis), np.nan
    )
    ks, kp = ("reward_key", "slip"), ("reward_key", "slip", "pair_kind")
    ms, msr = ("reward_key", "technique", "slip"), ("reward_key", "technique", "slip", "run")
    data_vars = {
        "fraction_non_normal": (ks, normal("fraction_non_normal")),
        "max_abs_shape": (ks, normal("max_abs_shape")),
        "abs_skewness_quantile": (ks + ("quantile",), normal("abs_skewness_quantile")),
        "excess_kurtosis_quantile": (ks + ("quantile",), normal("excess_kurtosis_quantile")),
        "pair_skewness": (("slip", "pair"), normal("pair_skewness", "pair")),
        "pair_excess_kurtosis": (("slip", "pair"), normal("pair_excess_kurtosis", "pair")),
        "kind_pair": (("pair_kind",), normal("kind_pair", "pair")[0]),
        "kind_skewness": (kp, normal("kind_skewness")),
        "kind_excess_kurtosis": (kp, normal("kind_excess_kurtosis")),
        "normaltest_pvalue": (kp, normal("normaltest_pvalue")),
        "correct_rate": (ms + ("budget",), correct_rate),
        "confident_rate": (ms + ("budget",), confident_rate),
        "correct_curve": (ms + ("curve_step",), loc["correct_curve"].mean(axis=run_axis)),
        "confident_curve": (
            ms + ("curve_step",),
            np.where(is_bayes, loc["confident_curve"].mean(axis=run_axis), np.nan),
        ),
        "settled_fraction": (ms, (loc["steps_to_settle"] <= num_steps).mean(axis=run_axis)),
        "median_steps_to_settle": (ms, median_settle),
        "median_steps_to_confident": (ms, median_confident),
        "mean_swings": (ms, loc["num_swings"].mean(axis=run_axis)),
        "steps_to_settle": (msr, loc["steps_to_settle"]),
        "steps_to_confident": (msr, np.where(is_bayes, loc["steps_to_confident"], np.nan)),
        "num_swings": (msr, loc["num_swings"]),
        "target": (("run",), np.arange(sizes["num_seeds"]) % LIBRARY["num_tasks"]),
        "claim_holds": (("claim", "reward_key", "slip"), _claims(correct_rate, median_settle)),
    }
    coords = {
        "reward_key": list(REWARD_KEYS),
        "technique": list(TECHNIQUES),
        "slip": slips,
        "budget": sizes["budgets"],
        "curve_step": curve_steps(sizes["num_steps"], sizes["num_curve_points"]),
        "run": np.arange(sizes["num_seeds"]),
        "pair_kind": list(PAIR_KINDS),
        "quantile": list(QUANTILES),
        "pair": normal("visitable_pair", "pair")[0],
        "claim": list(CLAIMS),
    }
    settings = dict(
        profile=profile,
        seed=seed,
        library=LIBRARY,
        confident=CONFIDENT,
        normality_level=NORMALITY_LEVEL,
        policy="random",
        target_prior=f"across_library_prior(tau={sizes['prior_tau']!r})",
        reward_keys=list(REWARD_KEYS),
        **sizes,
    )
    ds = xr.Dataset(data_vars, coords=coords)
    return make_result("slip", data_vars, _checks(ds), settings, coords)
