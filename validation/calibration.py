r"""Calibration of the task posterior: how often is :math:`T_i` the truth when :math:`P(T_i) = p`?

Episodes: the four-corner library (slip 1 %), random exploration, every
library task in turn as the target, ``num_seeds`` agents each
(:func:`btlt_ppl.rollout.run_localization`, vmapped over seeds), read at
several step budgets. Every (episode, budget) gives one probability vector
over the 14 tasks, from four predictors:

=================================  ========================================================
predictor                          probabilities
=================================  ========================================================
``btlt``                           BTLT on the grid world's rewards
``trivial_bayes``                  Trivial Bayes on the same rewards
``btlt_synthetic``                 BTLT on target means drawn from the model it assumes
                                   (:func:`btlt_ppl.validation.sbc.sample_target_means`),
                                   with the episode's own counts and true task
``btlt_synthetic_overconfident``   the same means scored as if every pair had
                                   ``OVERCONFIDENCE`` times its samples (negative control)
=================================  ========================================================

MSE gives no probability, so it has no reliability diagram; its argmin accuracy
is reported beside the others.

Figures of merit, per predictor and budget:

- the expected calibration error over all (episode, task) probabilities,
  pooled over the tasks (10 equal-width bins :math:`B_b`, :math:`N` = episodes
  :math:`\times` tasks),

  .. math::

      \mathrm{ECE} = \sum_b \frac{|B_b|}{N}\,\bigl|\bar y_b - \bar p_b\bigr|
      = \frac1N \sum_b \Bigl|\sum_{(e,i) \in B_b} y_{ei} - p_{ei}\Bigr|,
      \qquad y_{ei} = [T_e = i];

- its consistency bound (Bröcker and Smith 2007): the ``1 - LEVEL`` quantile
  of the ECE when the truths are redrawn from the predictor's own
  probabilities, :math:`T^*_e \sim \mathrm{Categorical}(p_e)`: the ECE that
  binomial noise alone produces for a perfectly calibrated predictor with
  these probabilities. Episodes are independent within a budget, so the bound
  is valid per budget (not pooled over budgets, which share episodes);
- top-label confidence :math:`\overline{\max_i p_{ei}}` against the accuracy of
  :math:`\arg\max_i p_{ei}`; confidence above accuracy is over-confidence.

The reliability diagram (pooled over budgets) shows per bin the frequency
:math:`\bar y_b` with 95 % Clopper-Pearson intervals against :math:`\bar p_b`.

Checks (gates) concern what must hold whatever the world does: BTLT under its
own generative model is within its consistency bound at every budget
(false alarm ``LEVEL`` per budget), and the over-confident control and Trivial
Bayes under slip exceed theirs at some budget. Whether BTLT is calibrated on
the grid world is a *finding*, not a gate: it is the data variable
``within_bound`` and is stated by :func:`describe`, so a mis-calibration the
method genuinely has is reported rather than failing the report.

References
----------
J. Bröcker and L. A. Smith, "Increasing the reliability of reliability
diagrams", Weather and Forecasting 22(3), 2007.
C. Guo, G. Pleiss, Y. Sun and K. Q. Weinberger, "On calibration of modern
neural networks", ICML 2017 (ECE).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
import xarray as xr
from scipy import stats
from tqdm import tqdm

from btlt_ppl.keys import check_reward_key, key_index
from btlt_ppl.localize import btlt_log_likelihood, task_posterior
from btlt_ppl.normal_gamma import NormalGamma
from btlt_ppl.rollout import run_localization
from btlt_ppl.validation._libraries import four_corner_library
from btlt_ppl.validation._result import make_result, result_settings
from btlt_ppl.validation._sizes import resolve_sizes
from btlt_ppl.validation.sbc import OVERCONFIDENCE, sample_target_means

__all__ = [
    "LEVEL",
    "NUM_BINS",
    "PREDICTORS",
    "SIZES",
    "TITLE",
    "describe",
    "expected_calibration_error",
    "plot",
    "run",
]

TITLE = "Calibration of the task posterior: reliability of P(T_i), per method"

PREDICTORS = ("btlt", "trivial_bayes", "btlt_synthetic", "btlt_synthetic_overconfident")
NUM_BINS = 10
#: Level of the consistency bound: its false-alarm rate per budget.
LEVEL = 1e-3
_CREDIBILITY = 0.95

SIZES = {
    "tiny": {"slip": 0.01, "num_seeds": 4, "budgets": (100, 1000), "num_resamples": 2000, "batch_size": 64},
    "quick": {
        "slip": 0.01,
        "num_seeds": 24,
        "budgets": (100, 300, 1000, 3000),
        "num_resamples": 2000,
        "batch_size": 64,
    },
    "paper": {
        "slip": 0.01,
        "num_seeds": 100,
        "budgets": (100, 300, 1000, 3000, 10_000),
        "num_resamples": 5000,
        "batch_size": 64,
    },
}


def _bin_index(probs, num_bins=NUM_BINS):
    return np.minimum((probs * num_bins).astype(int), num_bins - 1)


def expected_calibration_error(probs, truth, num_bins: int = NUM_BINS) -> float:
    r"""Classwise-pooled ECE of ``probs`` ``[episodes, tasks]`` against the true task indices ``truth``.

    .. math::

        \mathrm{ECE} = \frac1N \sum_b \Bigl|\sum_{(e,i) \in B_b} [T_e = i] - p_{ei}\Bigr| .

    Raises
    ------
    ValueError
        When ``probs`` is not ``[episodes, tasks]`` or ``truth`` not ``[episodes]`` task indices.
    """
    probs, truth = np.asarray(probs), np.asarray(truth)
    if probs.ndim != 2 or truth.shape != probs.shape[:1]:
        raise ValueError(
            f"probs must be [episodes, tasks] and truth [episodes]; got {probs.shape}, {truth.shape}"
        )
    if not np.issubdtype(truth.dtype, np.integer) or truth.min() < 0 or truth.max() >= probs.shape[1]:
        raise ValueError(f"truth must hold task indices in [0, {probs.shape[1]})")
    return float(_ece(probs, truth[None], num_bins)[0])


def _ece(probs, truths, num_bins):
    """ECE of ``probs [E, K]`` for each row of ``truths [R, E]``, vectorised over ``R``."""
    bins = _bin_index(probs, num_bins)
    mass = np.bincount(bins.ravel(), weights=probs.ravel(), minlength=num_bins)
    hit_bins = bins[np.arange(probs.shape[0]), truths]
    rows = np.arange(truths.shape[0])[:, None] * num_bins
    hits = np.bincount((rows + hit_bins).ravel(), minlength=truths.shape[0] * num_bins).reshape(-1, num_bins)
    return np.abs(hits - mass).sum(axis=1) / probs.size


def _consistency_bound(rng, probs, num_resamples, num_bins=NUM_BINS):
    """``1 - LEVEL`` quantile of the ECE with truths redrawn from ``probs`` itself."""
    cdf = np.cumsum(probs, axis=1)
    u = rng.uniform(size=(num_resamples, probs.shape[0], 1)) * cdf[None, :, -1:]
    truths = np.minimum((cdf[None] < u).sum(axis=-1), probs.shape[1] - 1)
    return float(np.quantile(_ece(probs, truths, num_bins), 1 - LEVEL))


def _reliability(probs, truth, num_bins=NUM_BINS):
    """Per bin: mean probability, frequency of truth, count and Clopper-Pearson interval."""
    bins = _bin_index(probs, num_bins).ravel()
    y = (np.arange(probs.shape[1])[None] == truth[:, None]).ravel()
    count = np.bincount(bins, minlength=num_bins)
    hits = np.bincount(bins, weights=y, minlength=num_bins)
    mass = np.bincount(bins, weights=probs.ravel(), minlength=num_bins)
    safe = np.maximum(count, 1)
    tail = (1 - _CREDIBILITY) / 2
    with np.errstate(invalid="ignore"):
        low = np.where(hits > 0, stats.beta.ppf(tail, hits, count - hits + 1), 0.0)
        high = np.where(hits < count, stats.beta.ppf(1 - tail, hits + 1, count - hits), 1.0)
    empty = count == 0
    return (
        np.where(empty, np.nan, mass / safe),
        np.where(empty, np.nan, hits / safe),
        count,
        np.where(empty, np.nan, low),
        np.where(empty, np.nan, high),
    )


@partial(jax.jit, static_argnames=("batch_size",))
def _synthetic_probs(key, library, truth, counts, count_scale, batch_size):
    """BTLT probabilities ``[budgets, episodes, tasks]`` on means drawn from its own model."""
    num_budgets, num_episodes, _ = counts.shape
    keys = jax.random.split(key, num_budgets * num_episodes)
    tasks = jnp.tile(truth, num_budgets)

    def one(args):
        key, task, count = args
        means = sample_target_means(key, library, task, count)
        target = NormalGamma(means, *(jnp.ones_like(means),) * 3)
        return task_posterior(btlt_log_likelihood(library, target, count * count_scale))

    flat = jax.lax.map(
        one, (keys, tasks, counts.reshape(num_budgets * num_episodes, -1)), batch_size=batch_size
    )
    return flat.reshape(num_budgets, num_episodes, -1)


def _check_sizes(profile: str, overrides: dict) -> dict:
    sizes = resolve_sizes(SIZES, profile, overrides)
    budgets = tuple(sizes["budgets"])
    if (
        not budgets
        or any(isinstance(b, bool) or int(b) != b or b < 1 for b in budgets)
        or list(budgets) != sorted(set(budgets))
    ):
        raise ValueError(f"budgets must be increasing integers >= 1; got {sizes['budgets']!r}")
    for name in ("num_seeds", "num_resamples", "batch_size"):
        value = sizes[name]
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1; got {value!r}")
    if not 0 <= sizes["slip"] < 1:
        raise ValueError(f"slip must lie in [0, 1); got {sizes['slip']!r}")
    return {**sizes, "budgets": [int(b) for b in budgets]}


def _episodes(library, sizes, key, progress):
    """Grid-world probabilities ``[predictor, budget, episode, task]``, truths, MSE answers and counts."""
    budgets = np.array(sizes["budgets"])
    num_pairs = library.posterior.theta[0].size
    probs, truth, mse_best, counts = [], [], [], []
    for target in tqdm(range(library.num_tasks), desc="calibration episodes", disable=not progress):
        ds = run_localization(
            library, None, target, int(budgets[-1]), sizes["num_seeds"], key=jax.random.fold_in(key, target)
        )
        at = ds.isel(step=budgets - 1).transpose("step", "seed", "task")
        probs.append(np.stack([at["btlt"].values, at["trivial_bayes"].values]))
        mse_best.append(at["mse_best"].values)
        truth.append(np.full(sizes["num_seeds"], target))
        # counts[budget, seed, pair]: visits among the first `budget` steps.
        first = np.arange(budgets[-1])[None] < budgets[:, None]
        pair = np.asarray(key_index(library.world, library.reward_key, ds["pair"].values, ds["outcome"].values))
        flat = (
            np.arange(len(budgets))[:, None, None] * pair.shape[0] + np.arange(pair.shape[0])[None, :, None]
        )
        flat = flat * num_pairs + pair[None]
        counts.append(
            np.bincount(
                flat[np.broadcast_to(first[:, None], flat.shape)],
                minlength=len(budgets) * pair.shape[0] * num_pairs,
            ).reshape(len(budgets), pair.shape[0], num_pairs)
        )
    return (
        np.concatenate(probs, axis=2),
        np.concatenate(truth),
        np.concatenate(mse_best, axis=1),
        np.concatenate(counts, axis=1),
    )


def run(
    profile: str = "quick", seed: int = 0, progress: bool = True, reward_key: str = "pair", **overrides
) -> xr.Dataset:
    """Run the calibration suite (module docstring).

    Parameters
    ----------
    profile : {"tiny", "quick", "paper"}
        Sizes from :data:`SIZES`.
    reward_key : {"pair", "transition"}
        Keying of the library's statistics (:mod:`btlt_ppl.keys`). The gate
        ``trivial_bayes_miscalibrated_under_slip`` is the paper's negative
        control and applies to pair keys only: keyed by transition the rewards
        are normal and Trivial Bayes is the exact likelihood.
    seed : int
        Target ``i``'s agents use ``fold_in(key_episodes, i)`` with
        ``key_episodes, key_synthetic = split(key(seed))``; the consistency
        resampling uses ``numpy.random.default_rng(seed)``.
    progress : bool
        Progress bar over the targets.
    **overrides
        Replace entries of the profile's sizes.

    Returns
    -------
    xarray.Dataset
        A labelled result: ``ece``, ``ece_bound``, ``within_bound``,
        ``mean_confidence`` and ``accuracy`` over ``(predictor, budget)``;
        ``mse_accuracy`` over ``budget``; the reliability diagram
        ``bin_confidence``, ``bin_frequency``, ``bin_count``, ``bin_low``,
        ``bin_high`` over ``(predictor, bin)``; checks
        ``btlt_synthetic_within_consistency_bound``,
        ``overconfident_control_flagged`` and
        ``trivial_bayes_miscalibrated_under_slip``.

    Raises
    ------
    ValueError
        For an unknown profile or override, or invalid sizes.
    """
    sizes = _check_sizes(profile, overrides)
    library = four_corner_library(slip=sizes["slip"], reward_key=check_reward_key(reward_key))
    key_episodes, key_synthetic = jax.random.split(jax.random.key(seed))
    grid, truth, mse_best, counts = _episodes(library, sizes, key_episodes, progress)
    flat = NormalGamma(*(jnp.asarray(x).reshape(library.num_tasks, -1) for x in library.posterior))
    synthetic = [
        np.asarray(
            _synthetic_probs(
                key_synthetic,
                flat,
                jnp.asarray(truth),
                jnp.asarray(counts, flat.theta.dtype),
                scale,
                sizes["batch_size"],
            )
        )
        for scale in (1.0, OVERCONFIDENCE)
    ]
    probs = np.concatenate([grid, np.stack(synthetic)])  # [predictor, budget, episode, task]

    rng = np.random.default_rng(seed)
    ece = np.array([[expected_calibration_error(p, truth) for p in by_budget] for by_budget in probs])
    bound = np.array(
        [[_consistency_bound(rng, p, sizes["num_resamples"]) for p in by_budget] for by_budget in probs]
    )
    mean_confidence = probs.max(axis=-1).mean(axis=-1)
    accuracy = (probs.argmax(axis=-1) == truth).mean(axis=-1)
    pooled = [_reliability(p.reshape(-1, p.shape[-1]), np.tile(truth, len(sizes["budgets"]))) for p in probs]
    bin_confidence, bin_frequency, bin_count, bin_low, bin_high = (np.stack(x) for x in zip(*pooled))

    within = ece <= bound
    index = {name: j for j, name in enumerate(PREDICTORS)}
    checks = {
        "btlt_synthetic_within_consistency_bound": bool(within[index["btlt_synthetic"]].all()),
        "overconfident_control_flagged": bool(not within[index["btlt_synthetic_overconfident"]].all()),
    }
    if reward_key == "pair":
        checks["trivial_bayes_miscalibrated_under_slip"] = bool(not within[index["trivial_bayes"]].all())
    pb, pbin = ("predictor", "budget"), ("predictor", "bin")
    data_vars = {
        "ece": (pb, ece),
        "ece_bound": (pb, bound),
        "within_bound": (pb, within),
        "mean_confidence": (pb, mean_confidence),
        "accuracy": (pb, accuracy),
        "mse_accuracy": (("budget",), (mse_best == truth).mean(axis=-1)),
        "bin_confidence": (pbin, bin_confidence),
        "bin_frequency": (pbin, bin_frequency),
        "bin_count": (pbin, bin_count),
        "bin_low": (pbin, bin_low),
        "bin_high": (pbin, bin_high),
        "num_episodes": ((), truth.size),
    }
    coords = {
        "predictor": list(PREDICTORS),
        "budget": sizes["budgets"],
        "bin": (np.arange(NUM_BINS) + 0.5) / NUM_BINS,
    }
    settings = dict(
        profile=profile,
        seed=seed,
        level=LEVEL,
        num_bins=NUM_BINS,
        overconfidence=OVERCONFIDENCE,
        policy="random",
        prior_tau="moment",
        library="four_corner_library(num_tasks=14, samples_per_pair=10000, seed=0)",
        reward_key=reward_key,
        **sizes,
    )
    return make_result("calibration", data_vars, checks, settings, coords)


def plot(result: xr.Dataset) -> dict:
    """Reliability diagrams with Clopper-Pearson bars, and ECE and top-label confidence by budget."""
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(PREDICTORS), figsize=(4 * len(PREDICTORS), 4), sharey=True)
    for ax, name in zip(axes, PREDICTORS):
        r = result.sel(predictor=name)
        conf, freq = r.bin_confidence.values, r.bin_frequency.values
        ax.plot([0, 1], [0, 1], color="grey", linestyle="--", linewidth=1)
        ax.errorbar(conf, freq, yerr=[freq - r.bin_low.values, r.bin_high.values - freq], fmt="o-", capsize=3)
        ax.set(
            title=f"{name}\npooled ECE (mean over budgets) {float(r.ece.mean()):.3g}",
            xlabel="P(T_i)",
            xlim=(0, 1),
            ylim=(0, 1),
        )
    axes[0].set_ylabel("frequency of T_i = truth (95 % Clopper-Pearson)")
    fig.tight_layout()

    fig2, (ax_ece, ax_top) = plt.subplots(1, 2, figsize=(10, 4))
    budgets = result.budget.values
    for j, name in enumerate(PREDICTORS):
        r = result.sel(predictor=name)
        (line,) = ax_ece.plot(budgets, r.ece.values, "o-", label=name)
        ax_ece.plot(budgets, r.ece_bound.values, ":", color=line.get_color())
        ax_top.plot(budgets, r.mean_confidence.values - r.accuracy.values, "o-", label=name)
    ax_ece.set(xscale="log", yscale="log", xlabel="world steps", ylabel="ECE (dotted: consistency bound)")
    ax_top.axhline(0, color="grey", linewidth=1)
    ax_top.set(xscale="log", xlabel="world steps", ylabel="mean max P(T_i) - accuracy (> 0: over-confident)")
    ax_ece.legend(fontsize="small")
    fig2.tight_layout()
    return {"calibration_reliability": fig, "calibration_by_budget": fig2}


def describe(result: xr.Dataset) -> str:
    """Where each method is over- or under-confident, in plain words."""
    settings = result_settings(result)
    lines = []
    for name in ("btlt", "trivial_bayes", "btlt_synthetic"):
        r = result.sel(predictor=name)
        gaps = r.mean_confidence.values - r.accuracy.values
        se = np.sqrt(
            np.maximum(r.accuracy.values * (1 - r.accuracy.values), 1e-12) / float(result.num_episodes)
        )
        words = [
            f"{b} steps: {'over' if g > 2 * s else 'under' if g < -2 * s else 'neither over- nor under'}-confident "
            f"(mean top probability {c:.2f} vs accuracy {a:.2f}; ECE {e:.3g}, bound {u:.3g})"
            for b, g, s, c, a, e, u in zip(
                result.budget.values,
                gaps,
                se,
                r.mean_confidence.values,
                r.accuracy.values,
                r.ece.values,
                r.ece_bound.values,
            )
        ]
        calibrated = (
            "within its consistency bound at every budget"
            if bool(r.within_bound.all())
            else (
                "outside its consistency bound at "
                + ", ".join(str(b) for b in r.budget.values[~r.within_bound.values])
                + " steps"
            )
        )
        lines.append(f"{name} is {calibrated}; " + "; ".join(words) + ".")
    mse = ", ".join(f"{b}: {a:.2f}" for b, a in zip(result.budget.values, result.mse_accuracy.values))
    return (
        f"Four-corner library, slip {settings['slip']}, random exploration, {int(result.num_episodes)} episodes "
        f"per budget. "
        + " ".join(lines)
        + f" MSE gives no probability; its argmin accuracy by budget is {mse}."
    )
