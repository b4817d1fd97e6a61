r"""Automatic transfer to novel tasks against learning from scratch (SPEC section 7).

For each of ``num_targets`` library tasks :math:`t` of the four-corner suite
two novel targets are made:

- **near**: :math:`t`'s goal means shifted by :math:`\pm` ``near_shift``
  (alternating signs over the corners), so its optimal policy is
  nearly :math:`t`'s;
- **far**: :math:`t`'s goal means reflected in the suite's mean range,
  :math:`\mu' = \mu_{\min} + \mu_{\max} - \mu` (the best corner becomes the
  worst).

Each target is learned by four agents over ``num_seeds`` seeds, for the same
number of world steps:

- ``scratch``: Q-learning from zeros;
- ``auto``: :func:`~btlt_ppl.learning.transfer.localize_and_transfer`, random
  exploration for ``num_localize_steps`` (counted in its reward trace), then
  Q-learning from the chosen source's :math:`Q^*`;
- ``nearest`` / ``farthest``: Q-learning from the :math:`Q^*` of the library
  task nearest to / farthest from the target in the BTLT distance of the
  target's *thoroughly learned* reward model (oracles of the source choice;
  ``farthest`` shows negative transfer).

``scratch``, ``nearest`` and ``farthest`` share their keys (common random
numbers). Figures of merit: the learning curve (mean reward per window of
steps), the mean reward over all steps per run, and the paired margin of each
agent over scratch with its standard error over the (target, seed) runs.

Gated checks: transfer from the chosen source beats scratch on near tasks by
more than :data:`MARGIN_SE` standard errors, and so does the oracle nearest
source. Recorded, not gated (``claim_holds``): whether automatic transfer
beats scratch on far tasks, and whether the farthest source does worse than
scratch (negative transfer).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from tqdm.auto import tqdm

from btlt_ppl.envs.exact import reward_moments
from btlt_ppl.envs.suites import DEFAULT_MEAN_RANGE
from btlt_ppl.inference.normal_gamma import NormalGamma, variance_mean
from btlt_ppl.inference.similarity import task_distance
from btlt_ppl.learning.transfer import localize_and_transfer, q_learning_from
from btlt_ppl.validation.libraries import LIBRARY_SIZES, four_corner_library
from btlt_ppl.validation.results import make_result, result_settings
from btlt_ppl.validation.sizes import check_count as _check_count
from btlt_ppl.validation.sizes import resolve_sizes

__all__ = ["AGENTS", "KINDS", "SIZES", "TITLE", "describe", "novel_targets", "plot", "run"]

TITLE = "Transfer to novel tasks: from the most similar library task vs from scratch"

KINDS = ("near", "far")
AGENTS = ("scratch", "auto", "nearest", "farthest")
#: A margin counts when the paired mean difference exceeds this many standard
#: errors (a one-sided 0.1 % z-test over the runs).
MARGIN_SE = 3.0
CLAIMS = ("auto_beats_scratch_on_far_tasks", "farthest_source_worse_than_scratch_on_far_tasks")

SIZES = {
    "tiny": {
        "slip": 0.01,
        "num_tasks": 4,
        "width": 5,
        "height": 5,
        "samples_per_pair": 500,
        "num_targets": 4,
        "num_seeds": 16,
        "num_localize_steps": 300,
        "num_learn_steps": 3000,
        "num_windows": 11,
        "near_shift": 0.5,
    },
    "quick": {
        "slip": 0.01,
        "num_tasks": 14,
        "width": 10,
        "height": 10,
        "samples_per_pair": 10_000,
        "num_targets": 7,
        "num_seeds": 8,
        "num_localize_steps": 2000,
        "num_learn_steps": 20_000,
        "num_windows": 22,
        "near_shift": 0.5,
    },
    "paper": {
        "slip": 0.01,
        "num_tasks": 14,
        "width": 10,
        "height": 10,
        "samples_per_pair": 10_000,
        "num_targets": 14,
        "num_seeds": 32,
        "num_localize_steps": 2000,
        "num_learn_steps": 50_000,
        "num_windows": 52,
        "near_shift": 0.5,
    },
}

_KEY_TAG = 11  # folded into the seed for the learning keys


def _check_sizes(sizes: dict) -> dict:
    out = dict(sizes)
    slip = float(sizes["slip"])
    if not 0 <= slip < 1:
        raise ValueError(f"slip must lie in [0, 1); got {sizes['slip']!r}")
    out["slip"] = slip
    for name in ("num_tasks", "width", "height", "num_targets", "num_seeds", "num_localize_steps",
                 "num_learn_steps", "num_windows"):
        out[name] = _check_count(name, sizes[name])
    out["samples_per_pair"] = _check_count("samples_per_pair", sizes["samples_per_pair"], 2)
    if out["num_targets"] > out["num_tasks"]:
        raise ValueError(f"num_targets must be <= num_tasks={out['num_tasks']}; got {out['num_targets']}")
    if (out["num_localize_steps"] + out["num_learn_steps"]) % out["num_windows"]:
        raise ValueError("num_windows must divide num_localize_steps + num_learn_steps")
    shift = float(sizes["near_shift"])
    if not shift > 0:
        raise ValueError(f"near_shift must be > 0; got {sizes['near_shift']!r}")
    out["near_shift"] = shift
    return out


def novel_targets(library, task: int, near_shift: float):
    """The near and far novel targets made from library task ``task`` (module docstring)."""
    params = library.task(task)
    signs = jnp.where(jnp.arange(params.goal_mean.shape[0]) % 2 == 0, 1.0, -1.0)
    low, high = DEFAULT_MEAN_RANGE
    return {
        "near": params._replace(goal_mean=params.goal_mean + near_shift * signs),
        "far": params._replace(goal_mean=low + high - params.goal_mean),
    }


def _oracle_distances(library, targets):
    r"""BTLT distance of each thoroughly learned target to every library task, ``[target, task]``.

    A target's model is its exact per-pair mean and variance
    (:func:`~btlt_ppl.envs.exact.reward_moments`), as a normal-gamma law
    concentrated there. Its variance is floored at the smallest of the
    library's :math:`E[S^2]` at that pair: a constant reward (a wall) has
    variance 0 exactly, which no sampled library posterior reaches, and the
    evidence rate divides by it.
    """
    post = NormalGamma(*(jnp.asarray(x) for x in library.posterior))
    floor = jnp.min(variance_mean(post), axis=0)
    concentration = float(library.samples_per_pair)

    def one(params):
        moments = reward_moments(library.world, params)
        variance = jnp.maximum(moments.variance, floor)
        alpha = concentration / 2
        exact = NormalGamma(moments.mean, concentration, alpha, (alpha - 1) * variance)
        return jax.vmap(lambda task: task_distance(exact, task))(post)

    return np.asarray(jax.vmap(one)(jax.tree.map(lambda *x: jnp.stack(x), *targets)))


def run(profile: str = "quick", seed: int = 0, progress: bool = True, **overrides):
    """Run the transfer suite.

    Parameters
    ----------
    profile : {"tiny", "quick", "paper"}
        Sizes from :data:`SIZES`.
    seed : int
        Target ``(kind, t)`` number ``j`` learns with
        ``fold_in(fold_in(key(seed), 11), j)``, split into the automatic
        agent's key and the shared key of the other three. The library is the
        shared one of seed 0 with the profile's sizes.
    progress : bool
        Show a progress bar over the targets.
    **overrides
        Replace entries of ``SIZES[profile]``.

    Returns
    -------
    xarray.Dataset
        Over ``kind``, ``target``, ``agent``, ``seed`` and ``window``.

    Raises
    ------
    ValueError
        For an unknown profile or override, or sizes out of range.
    """
    sizes = _check_sizes(resolve_sizes(SIZES, profile, overrides))
    _check_count("seed", seed, 0)
    library = four_corner_library(**{k: sizes[k] for k in LIBRARY_SIZES}, seed=0)
    made = [novel_targets(library, t, sizes["near_shift"]) for t in range(sizes["num_targets"])]
    cases = [(kind, t, made[t][kind]) for kind in KINDS for t in range(sizes["num_targets"])]
    distance = _oracle_distances(library, [c[2] for c in cases])
    total = sizes["num_localize_steps"] + sizes["num_learn_steps"]
    base = jax.random.fold_in(jax.random.key(seed), _KEY_TAG)
    window = total // sizes["num_windows"]
    # Each target's rewards ([agent, seed, step], 53 MB at the paper sizes) are
    # reduced as they come: the stacked rewards of every target (1.5 GB) took
    # 20 s to stack alone. numpy reduces each row of the last axis the same
    # way whether or not it is stacked, so the numbers are the same.
    curves, means, finite, source, prob_novel, is_novel, chosen_rank = [], [], [], [], [], [], []
    for j, (kind, t, params) in enumerate(tqdm(cases, desc="transfer suite: targets", disable=not progress)):
        key_auto, key_shared = jax.random.split(jax.random.fold_in(base, j))
        auto = localize_and_transfer(
            key_auto, library, params, sizes["num_localize_steps"], sizes["num_learn_steps"], sizes["num_seeds"]
        )
        order = np.argsort(distance[j])
        q = np.asarray(library.q_values)
        starts = np.stack([np.zeros_like(q[0]), q[order[0]], q[order[-1]]])
        fixed = q_learning_from(
            key_shared, library.world, params, np.repeat(starts, sizes["num_seeds"], axis=0), total
        )
        per_agent = np.asarray(fixed.reward).reshape(3, sizes["num_seeds"], total)
        reward = np.stack([per_agent[0], np.asarray(auto.reward), per_agent[1], per_agent[2]])
        curves.append(reward.reshape(*reward.shape[:-1], sizes["num_windows"], window).mean(-1))
        means.append(reward.mean(-1))
        finite.append(bool(np.isfinite(reward).all()))
        source.append(np.asarray(auto.choice.source))
        prob_novel.append(np.asarray(auto.choice.prob_novel))
        is_novel.append(np.asarray(auto.choice.is_novel))
        rank = np.empty(library.num_tasks, int)
        rank[order] = np.arange(library.num_tasks)
        chosen_rank.append(rank[np.asarray(auto.choice.source)])
    shape = (len(KINDS), sizes["num_targets"])
    curve = np.stack(curves).reshape(*shape, len(AGENTS), sizes["num_seeds"], sizes["num_windows"])
    mean_reward = np.stack(means).reshape(*shape, len(AGENTS), sizes["num_seeds"])  # [kind, target, agent, seed]
    diff = mean_reward - mean_reward[:, :, :1]
    runs = sizes["num_targets"] * sizes["num_seeds"]
    margin = diff.mean((1, 3))
    margin_se = diff.std((1, 3), ddof=1) / np.sqrt(runs)
    by_kind = lambda x: x.reshape(*shape, sizes["num_seeds"])  # noqa: E731
    data_vars = {
        "learning_curve": (("kind", "target", "agent", "seed", "window"), curve),
        "mean_reward": (("kind", "target", "agent", "seed"), mean_reward),
        "margin_over_scratch": (("kind", "agent"), margin),
        "margin_se": (("kind", "agent"), margin_se),
        "auto_source": (("kind", "target", "seed"), by_kind(np.stack(source))),
        "auto_source_rank": (("kind", "target", "seed"), by_kind(np.stack(chosen_rank))),
        "auto_prob_novel": (("kind", "target", "seed"), by_kind(np.stack(prob_novel))),
        "auto_declared_novel": (("kind", "target", "seed"), by_kind(np.stack(is_novel))),
        "oracle_distance": (("kind", "target", "task"), distance.reshape(*shape, library.num_tasks)),
    }
    coords = {
        "kind": list(KINDS),
        "target": np.arange(sizes["num_targets"]),
        "agent": list(AGENTS),
        "seed": np.arange(sizes["num_seeds"]),
        "window": (np.arange(sizes["num_windows"]) + 1) * window,
        "task": list(library.names),
    }
    ds = xr.Dataset(data_vars, coords=coords)
    beats = (ds.margin_over_scratch - MARGIN_SE * ds.margin_se) > 0
    data_vars["claim_holds"] = (
        ("claim",),
        np.array([bool(beats.sel(kind="far", agent="auto")), bool(ds.margin_over_scratch.sel(kind="far", agent="farthest") < 0)]),
    )
    coords["claim"] = list(CLAIMS)
    checks = {
        "auto_transfer_beats_scratch_on_near_tasks": bool(beats.sel(kind="near", agent="auto")),
        "nearest_source_beats_scratch_on_near_tasks": bool(beats.sel(kind="near", agent="nearest")),
        "rewards_are_finite": all(finite),
    }
    settings = dict(
        profile=profile, seed=seed, epsilon=0.1, learning_rate=0.1, gamma=0.95, novel_threshold=0.5,
        target_prior="across_library_prior(tau='moment')", reward_key="pair", **sizes,
    )
    return make_result("transfer", data_vars, checks, settings, coords)


def plot(result: xr.Dataset) -> dict[str, Figure]:
    """Learning curves per agent and kind, and the per-run margins over scratch, from a (saved) result."""
    fig = Figure(figsize=(13, 4.5), layout="constrained")
    axes = fig.subplots(1, len(KINDS) + 1)
    steps = result.window.values
    for ax, kind in zip(axes, KINDS):
        for agent in AGENTS:
            runs = result.learning_curve.sel(kind=kind, agent=agent).stack(run=("target", "seed"))
            mean = runs.mean("run").values
            se = runs.std("run").values / np.sqrt(runs.sizes["run"])
            ax.plot(steps, mean, label=agent)
            ax.fill_between(steps, mean - 2 * se, mean + 2 * se, alpha=0.2)
        ax.set(title=f"{kind} novel targets", xlabel="world steps", ylabel="mean reward per step (window)")
        ax.legend(fontsize="small")
    ax = axes[-1]
    for i, kind in enumerate(KINDS):
        for j, agent in enumerate(AGENTS[1:]):
            diff = (result.mean_reward.sel(kind=kind, agent=agent) - result.mean_reward.sel(kind=kind, agent="scratch"))
            x = i * (len(AGENTS)) + j
            ax.scatter(np.full(diff.size, x), diff.values.ravel(), s=8, alpha=0.5)
            ax.errorbar(x, float(result.margin_over_scratch.sel(kind=kind, agent=agent)),
                        yerr=MARGIN_SE * float(result.margin_se.sel(kind=kind, agent=agent)), fmt="k_", capsize=4)
    ax.axhline(0, color="grey", lw=0.8)
    ax.set_xticks([i * len(AGENTS) + j for i in range(len(KINDS)) for j in range(len(AGENTS) - 1)],
                  [f"{k}\n{a}" for k in KINDS for a in AGENTS[1:]], fontsize="small")
    ax.set(title=f"mean reward minus scratch (bars: ±{MARGIN_SE:g} SE)", ylabel="reward per step")
    fig.suptitle("Transfer from library tasks vs learning from scratch")
    return {"learning_curves": fig}


def describe(result: xr.Dataset) -> str:
    """A short paragraph of what the numbers show."""
    s = result_settings(result)
    m, se = result.margin_over_scratch, result.margin_se
    parts = [
        f"{s['num_targets']} targets per kind, {s['num_seeds']} seeds, "
        f"{s['num_localize_steps'] + s['num_learn_steps']:,} steps (automatic transfer spends the first "
        f"{s['num_localize_steps']:,} exploring at random). Mean reward per step over scratch:"
    ]
    for kind in KINDS:
        novel = float(result.auto_declared_novel.sel(kind=kind).mean())
        nearest = float((result.auto_source_rank.sel(kind=kind) == 0).mean())
        parts.append(
            f"{kind} tasks: "
            + ", ".join(f"{a} {float(m.sel(kind=kind, agent=a)):+.3f} ± {float(se.sel(kind=kind, agent=a)):.3f}"
                        for a in AGENTS[1:])
            + f"; declared novel in {novel:.0%} of runs, true nearest source chosen in {nearest:.0%}."
        )
    far = float(m.sel(kind="far", agent="farthest"))
    parts.append(
        "Negative transfer: starting from the farthest library task "
        + ("loses" if far < 0 else "does not lose")
        + f" against scratch on far tasks ({far:+.3f} per step)."
    )
    return "<p>" + " ".join(parts) + "</p>"
