r"""Non-normal slip-induced rewards: BTLT against Trivial Bayes and MSE (SPEC sections 4-6).

The paper's central claim: with slip, the reward of a pair next to a wall or a
goal is a mixture (e.g. 0 with probability :math:`1 - \mathrm{slip}/2`, -3 with
:math:`\mathrm{slip}/2`), so Trivial Bayes, which scores every reward as
normal, swings erratically, while BTLT, which scores per-pair *means* (normal by
the central limit theorem), converges. The suite measures both halves on the
four-corner suite (14 tasks, thoroughly learned libraries from
:func:`~btlt_ppl.validation._libraries.four_corner_library`), for each slip in
:data:`SLIPS`:

1. **Exact non-normality** of the reward mixtures, from
   :func:`~btlt_ppl.envs.exact.reward_moments` over every task and pair: the
   fraction of non-normal pairs and quantiles of :math:`|\text{skewness}|` and
   excess kurtosis among them; and D'Agostino-Pearson normality tests
   (:func:`scipy.stats.normaltest`) on rewards drawn from three representative
   pairs of task 0 (:data:`PAIR_KINDS`).
2. **Localization** by each method of :data:`METHODS` under random exploration,
   ``num_seeds`` runs of ``num_steps`` world steps; run ``j`` targets task
   ``j mod 14`` and uses the same key at every slip (common random numbers, so
   differences between slips are not seed noise). Per method and slip:

   - ``correct_rate``: the fraction of runs whose argmax (MSE: argmin) is the
     target after each step budget; ``confident_rate``: the fraction with
     :math:`P(\text{target}) \ge 0.95` (Bayesian methods only);
   - ``steps_to_settle``: the first step from which the argmax is right to the
     end of the run (``steps_to_confident``: from which
     :math:`P(\text{target}) \ge 0.95` to the end), NaN for a run that has not
     settled; "for good" can only mean "to the end of the run";
   - ``num_swings``: how often the argmax changes.

Every run is one jitted :func:`~btlt_ppl.rollout.localization_scan`, vmapped over
runs; all three methods share it. The figures of merit are reduced inside the
jit, so memory grows with ``seed_chunk``, not with ``num_seeds``. The runs are a
:class:`~btlt_ppl.distributed.Sweep` over slips in chunks of ``seed_chunk``
runs, run in-process or on a Dask cluster by ``runner``; run :math:`j` has its
own key, so the result does not depend on the chunking.

Checks are the parts of the claim that hold for a correct implementation
(rewards are normal exactly at slip 0; the normality test rejects the
mixtures; every method localizes at slip 0, where Trivial Bayes is the exact
likelihood; the negative control: Trivial Bayes swings and errs more under
slip). Whether BTLT beats the baselines is recorded, not gated, in
``claim_holds``: with pair-keyed statistics it does not everywhere (a pair seen
once near a goal is far from its CLT limit), which is a finding, not a defect.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import xarray as xr
from btlt_ppl.validation._libraries import four_corner_library
from btlt_ppl.validation._result import make_result, result_settings
from matplotlib.figure import Figure
from scipy import stats

from btlt_ppl.envs.exact import reward_moments, reward_outcomes
from btlt_ppl.envs.grid import FORWARD, NUM_ACTIONS, NUM_OUTCOMES, WALL_REWARD, EnvParams
from btlt_ppl.distributed import Sweep, SweepRunner, replication_keys
from btlt_ppl.library import TaskLibrary
from btlt_ppl.rollout import localization_scan, make_localizer

__all__ = [
    "CLAIMS",
    "CONFIDENT",
    "METHODS",
    "PAIR_KINDS",
    "SIZES",
    "SLIPS",
    "TITLE",
    "describe",
    "explore",
    "plot",
    "resolve_sizes",
    "run",
    "table",
    "target_params",
]

TITLE = "Non-normal slip-induced rewards: BTLT vs Trivial Bayes vs MSE"

SLIPS = (0.0, 0.01, 0.05, 0.1, 0.2)
#: Localization methods, in the order of the ``technique`` dimension (not
#: ``method``, which ``xarray``'s ``sel`` takes as its own keyword). A new
#: method is an added entry here and in :func:`_method_outputs`.
METHODS = ("btlt", "trivial_bayes", "mse")
#: The methods with a posterior over tasks; MSE has only an argmin.
PROBABILISTIC = ("btlt", "trivial_bayes")
#: :math:`P(\text{target})` at which a Bayesian method counts as confident.
CONFIDENT = 0.95
#: Representative pairs of the normality test: forward along a wall with a
#: slip into it; forward next to a goal with a slip into it; forward into a
#: goal with a slip past it.
PAIR_KINDS = ("wall", "goal_slip", "goal_entry")
#: Level of the normality tests: the false-alarm rate per test on normal
#: rewards (1e-4, since the gate on slip 0's normal pair should almost never
#: fail by chance; seed 0 of the tiny profile draws p = 0.00098 there). Slip
#: mixtures give p-values below 1e-15 already at slip 0.01 and 2,000 samples.
NORMALITY_LEVEL = 1e-4
#: The library every suite shares (:func:`four_corner_library`).
LIBRARY = {"num_tasks": 14, "samples_per_pair": 10_000, "seed": 0}

SIZES = {
    "tiny": {
        "slips": [0.0, 0.01],
        "num_seeds": 28,
        "num_steps": 10_000,
        "budgets": [1000, 10_000],
        "seed_chunk": 28,
        "num_normality_samples": 2000,
        "num_curve_points": 40,
    },
    "quick": {
        "slips": list(SLIPS),
        "num_seeds": 140,
        "num_steps": 10_000,
        "budgets": [1000, 2000, 5000, 10_000],
        "seed_chunk": 140,
        "num_normality_samples": 5000,
        "num_curve_points": 100,
    },
    "paper": {
        "slips": list(SLIPS),
        "num_seeds": 280,
        "num_steps": 20_000,
        "budgets": [1000, 2000, 5000, 10_000, 20_000],
        "seed_chunk": 70,
        "num_normality_samples": 20_000,
        "num_curve_points": 200,
    },
}

#: Claims of the paper recorded per slip in ``claim_holds`` (not gated).
CLAIMS = ("btlt_converges", "btlt_beats_trivial_bayes", "btlt_settles_before_mse")
#: "Converges": right in at least this fraction of runs at the final budget.
CONVERGED_RATE = 0.9
#: Every method's correct rate at slip 0 and the final budget must reach this.
#: Measured over 140 runs at 10,000 steps: BTLT 0.89, MSE 0.92, Trivial Bayes
#: 1.0; 0.6 is over 4 binomial sd below them for 28 runs (the tiny profile).
LOCALIZES_RATE = 0.6
#: Trivial Bayes swings at least this many times as often under slip as at
#: slip 0. Measured: 3.3 swings per run at slip 0, 15-18 at slip 0.01-0.2.
SWING_RATIO = 2.0

_KEY_TAG = 5  # folded into the seed for the exploration keys
_NORMALITY_TAG = 6


def resolve_sizes(sizes: dict, profile: str, overrides: dict) -> dict:
    """``sizes[profile]`` with ``overrides`` applied; unknown names raise ``ValueError``."""
    if profile not in sizes:
        raise ValueError(f"profile must be one of {tuple(sizes)}; got {profile!r}")
    resolved = dict(sizes[profile])
    unknown = set(overrides) - set(resolved)
    if unknown:
        raise ValueError(f"unknown size overrides {sorted(unknown)}; allowed: {sorted(resolved)}")
    resolved.update(overrides)
    return resolved


def _check_count(name: str, value, low: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}; got {value!r}")
    return int(value)


def _check_budgets(budgets, num_steps: int) -> list[int]:
    budgets = [_check_count("budgets entry", b) for b in budgets]
    if not budgets or sorted(set(budgets)) != budgets or budgets[-1] > num_steps:
        raise ValueError(
            f"budgets must be increasing step counts in [1, num_steps={num_steps}]; got {budgets!r}"
        )
    return budgets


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
    out["budgets"] = _check_budgets(sizes["budgets"], out["num_steps"])
    return out


def curve_steps(num_steps: int, num_points: int) -> np.ndarray:
    """About ``num_points`` distinct step numbers, log-spaced from 1 to ``num_steps``."""
    return np.unique(np.geomspace(1, num_steps, num_points).round().astype(int))


def target_params(library: TaskLibrary, targets) -> EnvParams:
    """The reward parameters of tasks ``targets``, stacked for :func:`explore`."""
    return jax.tree.map(lambda x: jnp.asarray(x)[np.asarray(targets)], library.tasks)


def explore(keys, params, localizer, world, num_steps: int):
    """Random exploration of target ``params[j]`` with key ``keys[j]``, vmapped over ``j``.

    A :class:`~btlt_ppl.rollout.StepRecord` with leading ``[run, step]`` axes;
    pure, for use inside a caller's ``jit``. Random actions ignore Q-values.
    """
    no_q = jnp.zeros((1, world.num_states, NUM_ACTIONS))
    scan = partial(
        localization_scan, world=world, localizer=localizer, q_values=no_q, num_steps=num_steps
    )
    return jax.vmap(lambda key, p: scan(key, params=p))(keys, params)


def _settle_step(ok):
    """First step (1-based) from which ``ok`` holds to the end, NaN if it fails at the end."""
    t = jnp.arange(ok.shape[-1])
    last_bad = jnp.max(jnp.where(ok, -1, t), axis=-1)
    return jnp.where(ok[..., -1], last_bad + 2.0, jnp.nan)


def _method_outputs(rec, targets):
    """Per run and step: each method's best task and :math:`P(\\text{target})` (NaN for MSE)."""

    def p_true(probs):
        return jnp.take_along_axis(probs, targets[:, None, None], axis=-1)[..., 0]

    best = jnp.stack([rec.probs_btlt.argmax(-1), rec.probs_trivial.argmax(-1), rec.mse_best])
    p = jnp.stack(
        [p_true(rec.probs_btlt), p_true(rec.probs_trivial), jnp.full(rec.mse_best.shape, jnp.nan)]
    )
    return best, p


@partial(jax.jit, static_argnames=("world", "num_steps"))
def _localization_metrics(
    keys, params, targets, localizer, world, num_steps, budget_index, curve_index
):
    rec = explore(keys, params, localizer, world, num_steps)
    best, p_true = _method_outputs(rec, targets)  # [technique, run, step]
    correct = best == targets[:, None]
    confident = p_true >= CONFIDENT
    return {
        "correct_at": correct[..., budget_index],
        "confident_at": confident[..., budget_index],
        "correct_curve": correct[..., curve_index],
        "confident_curve": confident[..., curve_index],
        "steps_to_settle": _settle_step(correct),
        "steps_to_confident": _settle_step(confident),
        "num_swings": jnp.sum(best[..., 1:] != best[..., :-1], axis=-1),
    }


def _library(slip: float) -> TaskLibrary:
    return four_corner_library(slip=slip, **LIBRARY)


def _visitable_states(world) -> np.ndarray:
    """States off the goal cells; a goal cell is absorbing, so its pairs are never scored."""
    x, y, _ = world.decode(np.arange(world.num_states))
    return ~np.any([(x == gx) & (y == gy) for gx, gy in world.goals], axis=0)


def _representative_pairs(world, outcomes) -> np.ndarray:
    """Flat pair indices of :data:`PAIR_KINDS` in one task (geometry only, so the same at every slip)."""
    mean, std = outcomes.reward_mean[:, FORWARD], outcomes.reward_std[:, FORWARD]
    visitable = _visitable_states(world)
    plain_intended = visitable & (mean[:, 0] == 0) & (std[:, 0] == 0)
    rules = {
        "wall": plain_intended & (mean[:, 1:] == WALL_REWARD).any(-1) & (std == 0).all(-1),
        "goal_slip": plain_intended & (std[:, 1:] > 0).any(-1),
        "goal_entry": visitable & (std[:, 0] > 0) & (std[:, 1:] == 0).any(-1),
    }
    return np.array([np.flatnonzero(rules[kind])[0] * NUM_ACTIONS + FORWARD for kind in PAIR_KINDS])


def _sample_pair(rng: np.random.Generator, outcomes, pair: int, num_samples: int) -> np.ndarray:
    """Rewards of one flat pair drawn from its exact mixture."""
    prob, mean, std = (
        np.asarray(x).reshape(-1, NUM_OUTCOMES)[pair]
        for x in (outcomes.prob, outcomes.reward_mean, outcomes.reward_std)
    )
    k = rng.choice(prob.size, num_samples, p=prob / prob.sum())
    return mean[k] + std[k] * rng.standard_normal(num_samples)


def _normaltest_pvalue(rewards: np.ndarray) -> float:
    # A constant sample (a degenerate normal: a wall pair at slip 0) has no
    # skewness or kurtosis to test; NaN records "not testable", not "normal".
    if np.ptp(rewards) == 0:
        return float("nan")
    return float(stats.normaltest(rewards).pvalue)


@partial(jax.jit, static_argnums=0)
def _exact_model(world, tasks, task0):
    """Exact moments of every task's pairs and task 0's outcomes, in one compiled call."""
    return jax.vmap(reward_moments, in_axes=(None, 0))(world, tasks), reward_outcomes(world, task0)


def _non_normality(library: TaskLibrary, rng: np.random.Generator, num_samples: int) -> dict:
    """Exact moments over every visitable pair, and normality tests on the representative pairs of task 0."""
    moments, outcomes = jax.device_get(_exact_model(library.world, library.tasks, library.task(0)))
    pairs = _representative_pairs(library.world, outcomes)
    all_skew, all_kurt = (
        x.reshape(library.num_tasks, -1) for x in (moments.skewness, moments.excess_kurtosis)
    )
    visitable = np.flatnonzero(np.repeat(_visitable_states(library.world), NUM_ACTIONS))
    skew, kurt = all_skew[:, visitable], all_kurt[:, visitable]
    non_normal = (skew != 0) | (kurt != 0)
    quantiles = np.array([0.5, 0.9, 1.0])

    def among_non_normal(x):
        return (
            np.quantile(x[non_normal], quantiles)
            if non_normal.any()
            else np.full(quantiles.size, np.nan)
        )

    samples = [_sample_pair(rng, outcomes, int(p), num_samples) for p in pairs]
    return {
        "visitable_pair": visitable,
        "kind_pair": pairs,
        "fraction_non_normal": non_normal.mean(),
        "abs_skewness_quantile": among_non_normal(np.abs(skew)),
        "excess_kurtosis_quantile": among_non_normal(kurt),
        "pair_skewness": skew[0],
        "pair_excess_kurtosis": kurt[0],
        "kind_skewness": all_skew[0, pairs],
        "kind_excess_kurtosis": all_kurt[0, pairs],
        "normaltest_pvalue": np.array([_normaltest_pvalue(s) for s in samples]),
    }


#: Dimensions of the per-run outputs of :func:`_localization_metrics` in a chunk.
_METRIC_DIMS = {
    "correct_at": ("technique", "replication", "budget"),
    "confident_at": ("technique", "replication", "budget"),
    "correct_curve": ("technique", "replication", "curve_step"),
    "confident_curve": ("technique", "replication", "curve_step"),
    "steps_to_settle": ("technique", "replication"),
    "steps_to_confident": ("technique", "replication"),
    "num_swings": ("technique", "replication"),
}


def _slip_chunk(slip, replications, seed, sizes) -> xr.Dataset:
    """Runs ``replications`` (target ``j mod 14``) at ``slip``: the chunk function of the slip sweep.

    Run :math:`j` explores with key ``fold_in(fold_in(key(seed), 5), j)`` at
    every slip (common random numbers).
    """
    library = _library(slip)
    keys = replication_keys(jax.random.fold_in(jax.random.key(seed), _KEY_TAG), jnp.asarray(replications))
    targets = np.asarray(replications) % library.num_tasks
    metrics = jax.device_get(
        _localization_metrics(
            keys,
            target_params(library, targets),
            jnp.asarray(targets),
            make_localizer(library),
            library.world,
            sizes["num_steps"],
            jnp.asarray(sizes["budgets"]) - 1,
            jnp.asarray(curve_steps(sizes["num_steps"], sizes["num_curve_points"])) - 1,
        )
    )
    return xr.Dataset({k: (_METRIC_DIMS[k], v) for k, v in metrics.items()})


def _claims(correct_rate, median_settle) -> np.ndarray:
    """``claim_holds[claim, slip]`` at the final budget (:data:`CLAIMS`)."""
    btlt, trivial, mse = (METHODS.index(m) for m in ("btlt", "trivial_bayes", "mse"))
    final = correct_rate[..., -1]  # [technique, slip]
    return np.stack(
        [
            final[btlt] >= CONVERGED_RATE,
            final[btlt] > final[trivial],
            median_settle[btlt] < median_settle[mse],
        ]
    )


def _checks(ds: xr.Dataset) -> dict[str, bool]:
    slips = ds.slip.values
    positive = slips > 0
    final = ds.correct_rate.isel(budget=-1)
    trivial = final.sel(technique="trivial_bayes").values
    swings = ds.mean_swings.sel(technique="trivial_bayes").values
    pvalues = ds.normaltest_pvalue
    return {
        "rewards_normal_exactly_at_slip_0": bool(ds.fraction_non_normal.values[0] == 0),
        "rewards_non_normal_at_every_slip_above_0": bool(
            np.all(ds.fraction_non_normal.values[positive] > 0)
        ),
        "normaltest_rejects_every_slip_mixture": bool(
            np.all(pvalues.values[positive] < NORMALITY_LEVEL)
        ),
        "normaltest_keeps_goal_entry_at_slip_0": bool(
            pvalues.sel(pair_kind="goal_entry").values[0] > NORMALITY_LEVEL
        ),
        "every_method_localizes_at_slip_0": bool(np.all(final.values[:, 0] >= LOCALIZES_RATE)),
        "trivial_bayes_converges_at_slip_0": bool(trivial[0] >= CONVERGED_RATE),
        "trivial_bayes_errs_more_under_slip": bool(np.all(trivial[positive] < trivial[0])),
        "trivial_bayes_swings_more_under_slip": bool(
            np.all(swings[positive] >= SWING_RATIO * swings[0])
        ),
    }


def run(
    profile: str = "quick",
    seed: int = 0,
    progress: bool = True,
    runner: SweepRunner | None = None,
    **overrides,
) -> xr.Dataset:
    """Run the slip suite.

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
        :class:`~btlt_ppl.distributed.SweepRunner`).
    **overrides
        Replace entries of ``SIZES[profile]`` (``slips``, ``num_seeds``,
        ``num_steps``, ``budgets``, ``seed_chunk``, ``num_normality_samples``,
        ``num_curve_points``).

    Returns
    -------
    xarray.Dataset
        A labelled result over ``technique`` (:data:`METHODS`), ``slip``, ``budget``,
        ``curve_step``, ``run``, ``pair_kind``, ``quantile`` and ``pair``
        (see the module docstring), with checks and ``claim_holds[claim, slip]``.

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
        per_slip_normal.append(_non_normality(_library(slip), rng, sizes["num_normality_samples"]))
    normal = {k: np.stack([d[k] for d in per_slip_normal]) for k in per_slip_normal[0]}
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
    # [technique, slip, run, ...]
    loc = {k: per_run[k].transpose("technique", "slip", "replication", ...).values for k in _METRIC_DIMS}
    is_bayes = np.array([m in PROBABILISTIC for m in METHODS])[:, None, None]

    correct_rate = loc["correct_at"].mean(axis=2)
    confident_rate = np.where(is_bayes, loc["confident_at"].mean(axis=2), np.nan)
    # A run that never settles counts as +inf: the median is inf when more than
    # half the runs have not settled within num_steps.
    median_settle = np.median(np.nan_to_num(loc["steps_to_settle"], nan=np.inf), axis=2)
    median_confident = np.where(
        is_bayes[..., 0],
        np.median(np.nan_to_num(loc["steps_to_confident"], nan=np.inf), axis=2),
        np.nan,
    )
    ms, msr = ("technique", "slip"), ("technique", "slip", "run")
    data_vars = {
        "fraction_non_normal": (("slip",), normal["fraction_non_normal"]),
        "abs_skewness_quantile": (("slip", "quantile"), normal["abs_skewness_quantile"]),
        "excess_kurtosis_quantile": (("slip", "quantile"), normal["excess_kurtosis_quantile"]),
        "pair_skewness": (("slip", "pair"), normal["pair_skewness"]),
        "pair_excess_kurtosis": (("slip", "pair"), normal["pair_excess_kurtosis"]),
        "kind_pair": (("pair_kind",), normal["kind_pair"][0]),
        "kind_skewness": (("slip", "pair_kind"), normal["kind_skewness"]),
        "kind_excess_kurtosis": (("slip", "pair_kind"), normal["kind_excess_kurtosis"]),
        "normaltest_pvalue": (("slip", "pair_kind"), normal["normaltest_pvalue"]),
        "correct_rate": (ms + ("budget",), correct_rate),
        "confident_rate": (ms + ("budget",), confident_rate),
        "correct_curve": (ms + ("curve_step",), loc["correct_curve"].mean(axis=2)),
        "confident_curve": (
            ms + ("curve_step",),
            np.where(is_bayes, loc["confident_curve"].mean(axis=2), np.nan),
        ),
        "settled_fraction": (ms, np.isfinite(loc["steps_to_settle"]).mean(axis=2)),
        "median_steps_to_settle": (ms, median_settle),
        "median_steps_to_confident": (ms, median_confident),
        "mean_swings": (ms, loc["num_swings"].mean(axis=2)),
        "steps_to_settle": (msr, loc["steps_to_settle"]),
        "steps_to_confident": (msr, np.where(is_bayes, loc["steps_to_confident"], np.nan)),
        "num_swings": (msr, loc["num_swings"]),
        "target": (("run",), np.arange(sizes["num_seeds"]) % LIBRARY["num_tasks"]),
        "claim_holds": (("claim", "slip"), _claims(correct_rate, median_settle)),
    }
    coords = {
        "technique": list(METHODS),
        "slip": slips,
        "budget": sizes["budgets"],
        "curve_step": curve_steps(sizes["num_steps"], sizes["num_curve_points"]),
        "run": np.arange(sizes["num_seeds"]),
        "pair_kind": list(PAIR_KINDS),
        "quantile": [0.5, 0.9, 1.0],
        "pair": normal["visitable_pair"][0],
        "claim": list(CLAIMS),
    }
    settings = dict(
        profile=profile,
        seed=seed,
        library=LIBRARY,
        confident=CONFIDENT,
        normality_level=NORMALITY_LEVEL,
        policy="random",
        target_prior="across_library_prior(tau='moment')",
        reward_key="pair",
        **sizes,
    )
    ds = xr.Dataset(data_vars, coords=coords)
    return make_result("slip", data_vars, _checks(ds), settings, coords)


def table(result: xr.Dataset) -> pd.DataFrame:
    """The suite's summary table: one row per method and slip, from a saved result."""
    rows = []
    for method in result.technique.values:
        for slip in result.slip.values:
            one = result.sel(technique=method, slip=slip)
            row = {"technique": str(method), "slip": float(slip)}
            row |= {
                f"right@{b}": float(one.correct_rate.sel(budget=b)) for b in result.budget.values
            }
            row |= {
                f"P>=0.95@{b}": float(one.confident_rate.sel(budget=b))
                for b in result.budget.values
            }
            row |= {
                "median steps to settle": float(one.median_steps_to_settle),
                "median steps to P>=0.95": float(one.median_steps_to_confident),
                "mean swings": float(one.mean_swings),
            }
            rows.append(row)
    return pd.DataFrame(rows).set_index(["technique", "slip"])


def _plot_non_normality(result) -> Figure:
    fig = Figure(figsize=(11, 4), layout="tight")
    ax_scatter, ax_frac = fig.subplots(1, 2)
    for slip in result.slip.values[result.slip.values > 0]:
        one = result.sel(slip=slip)
        mixed = (one.pair_skewness != 0) | (one.pair_excess_kurtosis != 0)
        ax_scatter.scatter(
            one.pair_skewness.values[mixed],
            one.pair_excess_kurtosis.values[mixed],
            s=8,
            alpha=0.6,
            label=f"slip {slip:g}",
        )
    ax_scatter.set(
        xscale="symlog",
        yscale="symlog",
        xlabel="skewness",
        ylabel="excess kurtosis",
        title="Exact moments of the non-normal pairs (task 0)",
    )
    ax_scatter.legend()
    ax_frac.bar([f"{s:g}" for s in result.slip.values], result.fraction_non_normal.values)
    ax_frac.set(
        xlabel="slip", ylabel="fraction of pairs", title="Non-normal reward pairs (all tasks)"
    )
    return fig


def _plot_localization(result) -> Figure:
    slips = result.slip.values
    fig = Figure(figsize=(3.2 * len(slips), 3.6), layout="tight")
    axes = fig.subplots(1, len(slips), sharey=True, squeeze=False)
    steps = result.curve_step.values
    for ax, slip in zip(axes[0], slips):
        for i, method in enumerate(result.technique.values):
            one = result.sel(slip=slip, technique=method)
            (line,) = ax.plot(
                steps, one.correct_curve.values, color=f"C{i}", label=f"{method} argmax right"
            )
            if np.isfinite(one.confident_curve.values).all():
                ax.plot(
                    steps,
                    one.confident_curve.values,
                    "--",
                    color=line.get_color(),
                    label=f"{method} P(true) >= {CONFIDENT}",
                )
        ax.set(xscale="log", xlabel="world steps", title=f"slip {slip:g}", ylim=(0, 1.02))
    axes[0, 0].set_ylabel("fraction of runs")
    axes[0, -1].legend(fontsize="small", loc="lower right")
    fig.suptitle("Localization under random exploration (four-corner suite, pair-keyed)")
    return fig


def _plot_swings(result) -> Figure:
    fig = Figure(figsize=(11, 4), layout="tight")
    ax_swing, ax_settle = fig.subplots(1, 2)
    x = np.arange(result.sizes["slip"])
    width = 0.8 / result.sizes["technique"]
    for i, method in enumerate(result.technique.values):
        one = result.sel(technique=method)
        ax_swing.bar(x + i * width, one.mean_swings.values, width, label=str(method))
        ax_settle.bar(x + i * width, one.settled_fraction.values, width, label=str(method))
    for ax, label in (
        (ax_swing, "mean argmax swings per run"),
        (ax_settle, "fraction of runs settled"),
    ):
        ax.set_xticks(
            x + width * (result.sizes["technique"] - 1) / 2, [f"{s:g}" for s in result.slip.values]
        )
        ax.set(xlabel="slip", ylabel=label)
    ax_swing.legend()
    return fig


def plot(result: xr.Dataset) -> dict[str, Figure]:
    """Figures drawn from a (saved) result: non-normality, localization curves, swings."""
    return {
        "non_normality": _plot_non_normality(result),
        "localization": _plot_localization(result),
        "swings": _plot_swings(result),
    }


def describe(result: xr.Dataset) -> str:
    """A short HTML paragraph of what the numbers show, and the summary table."""
    settings = result_settings(result)
    final = result.correct_rate.isel(budget=-1)
    budget = int(result.budget.values[-1])
    slip0 = result.slip.values[0]
    worst = result.slip.values[-1]
    text = [
        (
            f"Rewards are exactly normal only at slip 0; at slip {worst:g}, "
            f"{float(result.fraction_non_normal.sel(slip=worst)):.0%} of the pairs are mixtures "
            f"(median |skewness| {float(result.abs_skewness_quantile.sel(slip=worst, quantile=0.5)):.3g})."
        ),
        f"At slip 0, after {budget} steps, the argmax is right in "
        + ", ".join(f"{float(final.sel(technique=m, slip=slip0)):.0%} ({m})" for m in METHODS)
        + " of runs; Trivial Bayes, the exact likelihood there, is fastest.",
    ]
    for slip in result.slip.values[1:]:
        holds = result.claim_holds.sel(slip=slip)
        text.append(
            f"Slip {slip:g}: right in "
            + ", ".join(f"{float(final.sel(technique=m, slip=slip)):.0%} ({m})" for m in METHODS)
            + "; mean swings "
            + ", ".join(
                f"{float(result.mean_swings.sel(technique=m, slip=slip)):.1f}" for m in METHODS
            )
            + ". BTLT "
            + ("beats" if bool(holds.sel(claim="btlt_beats_trivial_bayes")) else "does not beat")
            + " Trivial Bayes and "
            + (
                "settles before"
                if bool(holds.sel(claim="btlt_settles_before_mse"))
                else "does not settle before"
            )
            + " MSE."
        )
    text.append(
        f"Statistics are keyed by {settings['reward_key']}: a pair seen once next to a goal is far from "
        "its CLT limit, which is where pair-keyed BTLT loses to MSE under slip."
    )
    return (
        "<p>" + " ".join(text) + "</p>\n" + table(result).to_html(float_format=lambda v: f"{v:.3g}")
    )
