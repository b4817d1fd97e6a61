r"""Calibration of the task posterior against the truth: reliability, ECE and KL to the exact posterior.

Episodes: the four-corner library (slip 1 %), random exploration, every
library task in turn as the target, ``num_seeds`` agents each, read at
several step budgets. The visits of an episode do not depend on its task
(random actions, goals in the same corners), so each episode's visit sequence
carries two reward sequences, the two **data** sources:

``grid_world``
    the world's own rewards, keyed by the report's ``reward_key``: with pair
    keys and slip every method's model is misspecified (the rewards of a pair
    beside a wall are a mixture), with transition keys the generative model is
    the world's exact law;
``generative``
    rewards simulated from the generative task-identity model (SPEC section
    6) given the episode's task: per key :math:`(M, \lambda)` from the task's
    library posterior, every reward :math:`\mathcal N(M, 1/\lambda)`. Here the
    exact posterior is known, and every method is measured against it.

Every (data, episode, budget) gives one probability vector over the 14 tasks
from each **predictor**, all computed from the per-key statistics of the
rewards so far:

===========================  ========================================================
predictor                    probabilities
===========================  ========================================================
``generative``               the exact posterior of the generative model
                             (:func:`~btlt_ppl.inference.generative_log_likelihood`)
``btlt``                     BTLT on the sample means (the default)
``btlt_posterior_mean``      BTLT on the posterior means under the moment-matched
                             across-library prior (the paper read literally)
``trivial_bayes``            Trivial Bayes
``generative_overconfident`` the exact posterior computed as if every key had
                             ``OVERCONFIDENCE`` times its rewards (negative control)
===========================  ========================================================

MSE gives no probability, so it has no reliability diagram; its argmin accuracy
is reported beside the others.

Figures of merit, per data, predictor and budget:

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
  is valid per budget;
- top-label confidence :math:`\overline{\max_i p_{ei}}` against the accuracy of
  :math:`\arg\max_i p_{ei}`; confidence above accuracy is over-confidence;
- the mean :math:`\mathrm{KL}(p^{\mathrm{exact}}_e \,\|\, p_e) = \sum_i
  p^{\mathrm{exact}}_{ei} \log(p^{\mathrm{exact}}_{ei}/p_{ei})` over episodes,
  the information a method loses against the generative model's posterior.

The reliability diagram (pooled over budgets) shows per bin the frequency
:math:`\bar y_b` with 95 % Clopper-Pearson intervals against :math:`\bar p_b`.

Checks (gates) concern what must hold whatever the world does: on generative
data the exact posterior is within its consistency bound at every budget
(false alarm ``LEVEL`` per budget) and the over-confident control exceeds its
bound at some budget; on the grid world with pair keys Trivial Bayes exceeds
its bound (the paper's negative result). How calibrated BTLT is, on either
data, is a *finding* (``within_bound``, ``kl_to_exact``), stated by
:func:`describe`.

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

from btlt_ppl.envs.keys import check_reward_key, key_index
from btlt_ppl.inference import (
    btlt_log_likelihood,
    generative_log_likelihood,
    log_task_posterior,
    mse_distance,
    trivial_bayes_log_likelihood,
)
from btlt_ppl.inference.checks import check_count
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats, posterior
from btlt_ppl.inference.priors import across_library_prior
from btlt_ppl.learning.rollout import make_localizer
from btlt_ppl.validation.kit import explore, target_params
from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.results import make_result, result_settings
from btlt_ppl.validation.sbc import OVERCONFIDENCE
from btlt_ppl.validation.sizes import resolve_sizes

__all__ = [
    "DATA",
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

TITLE = "Calibration of the task posterior: reliability and KL to the exact posterior, per method"

DATA = ("grid_world", "generative")
PREDICTORS = ("generative", "btlt", "btlt_posterior_mean", "trivial_bayes", "generative_overconfident")
NUM_BINS = 10
#: Level of the consistency bound: its false-alarm rate per budget.
LEVEL = 1e-3
_CREDIBILITY = 0.95
_KEY_TAG = 17  # folded into the seed for the generative rewards

SIZES = {
    "tiny": {"slip": 0.01, "num_seeds": 4, "budgets": (100, 1000), "num_resamples": 2000},
    "quick": {"slip": 0.01, "num_seeds": 24, "budgets": (100, 300, 1000, 3000), "num_resamples": 2000},
    "paper": {
        "slip": 0.01,
        "num_seeds": 100,
        "budgets": (100, 300, 1000, 3000, 10_000),
        "num_resamples": 5000,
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


@partial(jax.jit, static_argnames=("world", "num_steps"))
def _trajectories(keys, params, localizer, world, num_steps):
    rec = explore(keys, params, localizer, world, num_steps)
    return rec.pair, rec.outcome, rec.reward


@jax.jit
def _generative_rewards(key, library: NormalGamma, task, keys):
    r"""Rewards of one episode from the generative model: :math:`(M, \lambda) \sim \mathrm{NG}_T` per key, then :math:`\mathcal N(M_{k_t}, 1/\lambda_{k_t})`."""
    key_lambda, key_mean, key_reward = jax.random.split(key, 3)
    theta, tau, alpha, beta = (x[task] for x in library)
    precision = jax.random.gamma(key_lambda, alpha) / beta
    mean = theta + jax.random.normal(key_mean, theta.shape) * jax.lax.rsqrt(tau * precision)
    noise = jax.random.normal(key_reward, keys.shape)
    return mean[keys] + noise * jax.lax.rsqrt(precision[keys])


def _stats_at(keys, rewards, budget, num_keys) -> RewardStats:
    """Statistics per key of the first ``budget`` rewards of one episode (two-pass, exact)."""
    used = (jnp.arange(keys.shape[0]) < budget).astype(rewards.dtype)
    count = jax.ops.segment_sum(used, keys, num_keys)
    total = jax.ops.segment_sum(used * rewards, keys, num_keys)
    mean = jnp.where(count > 0, total / jnp.maximum(count, 1), 0.0)
    m2 = jax.ops.segment_sum(used * (rewards - mean[keys]) ** 2, keys, num_keys)
    return RewardStats(count, mean, m2)


@jax.jit
def _predictions(library, target_prior, keys, rewards, budget):
    """Log posteriors ``[episode, predictor, task]`` and MSE's argmin ``[episode]`` after ``budget`` steps."""
    num_keys = library.theta.shape[1]

    def one(k, r):
        stats = _stats_at(k, r, budget, num_keys)
        scaled = RewardStats(stats.count * OVERCONFIDENCE, stats.mean, stats.m2 * OVERCONFIDENCE)
        log_lik = jnp.stack(
            [
                generative_log_likelihood(library, stats),
                btlt_log_likelihood(library, stats),
                btlt_log_likelihood(library, stats, statistic="posterior_mean", target_prior=target_prior),
                trivial_bayes_log_likelihood(library, stats),
                generative_log_likelihood(library, scaled),
            ]
        )
        target = posterior(target_prior, stats)
        return log_task_posterior(log_lik), jnp.argmin(mse_distance(library, target, stats.count))

    return jax.vmap(one)(keys, rewards)


def _check_sizes(profile: str, overrides: dict) -> dict:
    sizes = resolve_sizes(SIZES, profile, overrides)
    budgets = [check_count("budgets entry", b) for b in sizes["budgets"]]
    if not budgets or budgets != sorted(set(budgets)):
        raise ValueError(f"budgets must be increasing integers >= 1; got {sizes['budgets']!r}")
    for name in ("num_seeds", "num_resamples"):
        check_count(name, sizes[name])
    if not 0 <= sizes["slip"] < 1:
        raise ValueError(f"slip must lie in [0, 1); got {sizes['slip']!r}")
    return {**sizes, "budgets": budgets}


def _episodes(library, sizes, seed, progress):
    """Log posteriors ``[data, predictor, budget, episode, task]``, truths and MSE answers ``[data, budget, episode]``."""
    budgets = sizes["budgets"]
    flat = NormalGamma(*(jnp.asarray(x).reshape(library.num_tasks, -1) for x in library.posterior))
    target_prior = across_library_prior(flat)
    localizer = make_localizer(library)
    key_explore, key_rewards = jax.random.split(jax.random.key(seed))
    num_seeds = sizes["num_seeds"]
    log_post, mse_best, truth = [], [], []
    for target in tqdm(range(library.num_tasks), desc="calibration episodes", disable=not progress):
        keys = jax.random.split(jax.random.fold_in(key_explore, target), num_seeds)
        params = target_params(library, np.full(num_seeds, target))
        pair, outcome, world_rewards = _trajectories(keys, params, localizer, library.world, budgets[-1])
        flat_keys = key_index(library.world, library.reward_key, pair, outcome)
        generated = jax.vmap(_generative_rewards, in_axes=(0, None, None, 0))(
            jax.random.split(jax.random.fold_in(key_rewards, target), num_seeds), flat, target, flat_keys
        )
        per_data = [
            [jax.device_get(_predictions(flat, target_prior, flat_keys, rewards, b)) for b in budgets]
            for rewards in (world_rewards, generated)
        ]
        log_post.append(np.stack([np.stack([p[0] for p in data]) for data in per_data]))
        mse_best.append(np.stack([np.stack([p[1] for p in data]) for data in per_data]))
        truth.append(np.full(num_seeds, target))
    # log_post: [data, budget, episode, predictor, task] -> [data, predictor, budget, episode, task]
    log_post = np.concatenate(log_post, axis=2).transpose(0, 3, 1, 2, 4)
    return log_post, np.concatenate(truth), np.concatenate(mse_best, axis=2)


def run(
    profile: str = "quick", seed: int = 0, progress: bool = True, reward_key: str = "pair", **overrides
) -> xr.Dataset:
    """Run the calibration suite (module docstring).

    Parameters
    ----------
    profile : {"tiny", "quick", "paper"}
        Sizes from :data:`SIZES`.
    seed : int
        Target ``i``'s agents explore with ``split(fold_in(key_explore, i),
        num_seeds)`` and draw their generative rewards with
        ``split(fold_in(key_rewards, i), num_seeds)``, where
        ``key_explore, key_rewards = split(key(seed))``; the consistency
        resampling uses ``numpy.random.default_rng(seed)``.
    progress : bool
        Progress bar over the targets.
    reward_key : {"pair", "transition"}
        Keying of the library's statistics (:mod:`btlt_ppl.envs.keys`). The gate
        ``trivial_bayes_miscalibrated_under_slip`` is the paper's negative
        control and applies to pair keys only: keyed by transition the world's
        rewards are normal.
    **overrides
        Replace entries of the profile's sizes.

    Returns
    -------
    xarray.Dataset
        A labelled result: ``ece``, ``ece_bound``, ``within_bound``,
        ``mean_confidence``, ``accuracy`` and ``kl_to_exact`` over
        ``(data, predictor, budget)``; ``mse_accuracy`` over ``(data,
        budget)``; the reliability diagram ``bin_confidence``,
        ``bin_frequency``, ``bin_count``, ``bin_low``, ``bin_high`` over
        ``(data, predictor, bin)``; checks
        ``exact_posterior_within_consistency_bound_on_its_model``,
        ``overconfident_control_flagged`` and (pair keys)
        ``trivial_bayes_miscalibrated_under_slip``.

    Raises
    ------
    ValueError
        For an unknown profile or override, or invalid sizes.
    """
    sizes = _check_sizes(profile, overrides)
    library = four_corner_library(slip=sizes["slip"], reward_key=check_reward_key(reward_key))
    log_post, truth, mse_best = _episodes(library, sizes, seed, progress)
    probs = np.exp(log_post)  # [data, predictor, budget, episode, task]

    rng = np.random.default_rng(seed)
    ece = np.array([[[expected_calibration_error(p, truth) for p in b] for b in d] for d in probs])
    bound = np.array(
        [[[_consistency_bound(rng, p, sizes["num_resamples"]) for p in b] for b in d] for d in probs]
    )
    mean_confidence = probs.max(axis=-1).mean(axis=-1)
    accuracy = (probs.argmax(axis=-1) == truth).mean(axis=-1)
    exact = log_post[:, PREDICTORS.index("generative")][:, None]
    kl = np.sum(np.exp(exact) * (exact - log_post), axis=-1).mean(axis=-1)
    tiled = np.tile(truth, len(sizes["budgets"]))
    pooled = [[_reliability(p.reshape(-1, p.shape[-1]), tiled) for p in d] for d in probs]
    bin_confidence, bin_frequency, bin_count, bin_low, bin_high = (
        np.array([[cell[j] for cell in row] for row in pooled]) for j in range(5)
    )

    within = ece <= bound
    gen, grid = DATA.index("generative"), DATA.index("grid_world")
    index = {name: j for j, name in enumerate(PREDICTORS)}
    checks = {
        "exact_posterior_within_consistency_bound_on_its_model": bool(within[gen, index["generative"]].all()),
        "overconfident_control_flagged": bool(not within[gen, index["generative_overconfident"]].all()),
    }
    if reward_key == "pair":
        checks["trivial_bayes_miscalibrated_under_slip"] = bool(not within[grid, index["trivial_bayes"]].all())
    dpb, dpbin = ("data", "predictor", "budget"), ("data", "predictor", "bin")
    data_vars = {
        "ece": (dpb, ece),
        "ece_bound": (dpb, bound),
        "within_bound": (dpb, within),
        "mean_confidence": (dpb, mean_confidence),
        "accuracy": (dpb, accuracy),
        "kl_to_exact": (dpb, kl),
        "mse_accuracy": (("data", "budget"), (mse_best == truth).mean(axis=-1)),
        "bin_confidence": (dpbin, bin_confidence),
        "bin_frequency": (dpbin, bin_frequency),
        "bin_count": (dpbin, bin_count),
        "bin_low": (dpbin, bin_low),
        "bin_high": (dpbin, bin_high),
        "num_episodes": ((), truth.size),
    }
    coords = {
        "data": list(DATA),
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
        target_prior="across_library_prior(tau='moment') (btlt_posterior_mean, MSE)",
        library="four_corner_library(num_tasks=14, samples_per_pair=10000, seed=0)",
        reward_key=reward_key,
        **sizes,
    )
    return make_result("calibration", data_vars, checks, settings, coords)


_SHOWN = ("generative", "btlt", "btlt_posterior_mean", "trivial_bayes")


def plot(result: xr.Dataset) -> dict:
    """Reliability diagrams with Clopper-Pearson bars per data and predictor; ECE and KL to the exact posterior by budget."""
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        len(DATA), len(_SHOWN), figsize=(3.6 * len(_SHOWN), 3.6 * len(DATA)), sharex=True, sharey=True
    )
    for row, data in zip(axes, DATA):
        for ax, name in zip(row, _SHOWN):
            r = result.sel(data=data, predictor=name)
            conf, freq = r.bin_confidence.values, r.bin_frequency.values
            ax.plot([0, 1], [0, 1], color="grey", linestyle="--", linewidth=1)
            ax.errorbar(conf, freq, yerr=[freq - r.bin_low.values, r.bin_high.values - freq], fmt="o-", capsize=3)
            ax.set(title=f"{data}: {name}\nECE (mean over budgets) {float(r.ece.mean()):.3g}", xlim=(0, 1), ylim=(0, 1))
        row[0].set_ylabel("frequency of T_i = truth")
    for ax in axes[-1]:
        ax.set_xlabel("P(T_i)")
    fig.tight_layout()

    fig2, grid = plt.subplots(len(DATA), 2, figsize=(11, 3.8 * len(DATA)), squeeze=False)
    budgets = result.budget.values
    for (ax_ece, ax_kl), data in zip(grid, DATA):
        for name in _SHOWN:
            r = result.sel(data=data, predictor=name)
            (line,) = ax_ece.plot(budgets, r.ece.values, "o-", label=name)
            ax_ece.plot(budgets, r.ece_bound.values, ":", color=line.get_color())
            if name != "generative":
                ax_kl.plot(budgets, np.maximum(r.kl_to_exact.values, 1e-6), "o-", color=line.get_color(), label=name)
        ax_ece.set(xscale="log", yscale="log", xlabel="world steps", ylabel="ECE (dotted: consistency bound)", title=data)
        ax_kl.set(xscale="log", yscale="log", xlabel="world steps", ylabel="mean KL(exact || method), nats", title=data)
        ax_ece.legend(fontsize="small")
    fig2.tight_layout()
    return {"calibration_reliability": fig, "calibration_by_budget": fig2}


def describe(result: xr.Dataset) -> str:
    """Where each method is over- or under-confident, and how far from the exact posterior, in plain words."""
    settings = result_settings(result)
    lines = []
    for data in DATA:
        for name in _SHOWN:
            r = result.sel(data=data, predictor=name)
            gaps = r.mean_confidence.values - r.accuracy.values
            se = np.sqrt(
                np.maximum(r.accuracy.values * (1 - r.accuracy.values), 1e-12) / float(result.num_episodes)
            )
            words = [
                f"{b} steps: {'over' if g > 2 * s else 'under' if g < -2 * s else 'neither over- nor under'}-confident "
                f"(mean top probability {c:.2f} vs accuracy {a:.2f}; ECE {e:.3g}, bound {u:.3g}; KL {k:.3g})"
                for b, g, s, c, a, e, u, k in zip(
                    result.budget.values,
                    gaps,
                    se,
                    r.mean_confidence.values,
                    r.accuracy.values,
                    r.ece.values,
                    r.ece_bound.values,
                    r.kl_to_exact.values,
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
            lines.append(f"On {data} data, {name} is {calibrated}; " + "; ".join(words) + ".")
    mse = "; ".join(
        f"{data}: " + ", ".join(f"{b}: {a:.2f}" for b, a in zip(result.budget.values, result.mse_accuracy.sel(data=data).values))
        for data in DATA
    )
    return (
        f"Four-corner library, slip {settings['slip']}, {settings['reward_key']} keys, random exploration, "
        f"{int(result.num_episodes)} episodes per budget; KL is to the exact posterior of the generative model. "
        + " ".join(lines)
        + f" MSE gives no probability; its argmin accuracy by budget is {mse}."
    )
