r"""Active localization: information-directed policies against random exploration and task switching.

For each suite (four-corner, single-goal), slip and reward keying, every
policy of :data:`~btlt_ppl.learning.rollout.POLICIES` localizes library
targets (``run_localization``, seed ``j`` of target ``t`` from
``fold_in(fold_in(key(seed), t), j)``) and, except the oracle, novel targets
(a library task with every goal mean raised by ``shift_sd`` goal sd). Per run:

- the localization step: the first step from which BTLT's :math:`P(\text{true}) \ge 0.95`
  holds to the end (``num_steps + 1`` when it does not);
- the final accuracy: BTLT's argmax is the target at the last step;
- the negative rewards received up to the localization step;
- the reward collected over the first ``reward_window`` steps;
- for novel targets, the novelty decision step: the first step from which the
  Bayesian :math:`P(T_{n+1}) > 0.95` (``Localizer.prob_novel``) holds to the end,
  and for library targets whether that decision was ever wrongly made.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr
from matplotlib.figure import Figure
from tqdm.auto import tqdm

from btlt_ppl.envs.keys import key_index
from btlt_ppl.inference.checks import check_in_open_interval, check_positive
from btlt_ppl.learning.active import ACTIVE_POLICIES
from btlt_ppl.learning.rollout import make_localizer, run_localization
from btlt_ppl.validation.libraries import four_corner_library, single_goal_library
from btlt_ppl.validation.results import make_result, result_settings
from btlt_ppl.validation.sizes import check_count, resolve_sizes

__all__ = ["LOCALIZED", "POLICIES", "SIZES", "SUITES", "TITLE", "describe", "median_ratio_interval", "plot", "run"]

TITLE = "Active localization: information-directed policies"

POLICIES = ("random", "task_switching") + ACTIVE_POLICIES
SUITES = {"four_corner": four_corner_library, "single_goal": single_goal_library}
#: :math:`P` at which a posterior counts as decided (the project's localization level).
LOCALIZED = 0.95

_BASE = {"num_targets": 2, "num_seeds": 2, "shift_sd": 4.0, "reward_window": 1000, "info_lambda": 1.0}
SIZES = {
    "tiny": {
        **_BASE,
        "suites": ["four_corner"], "slips": [0.01], "reward_keys": ["transition"],
        "num_tasks": 4, "width": 4, "samples_per_pair": 1000, "num_steps": 400, "reward_window": 200,
    },
    "quick": {
        **_BASE,
        "suites": ["four_corner", "single_goal"], "slips": [0.01], "reward_keys": ["transition"],
        "num_tasks": 6, "width": 5, "samples_per_pair": 2000, "num_steps": 1000,
    },
    # The paper's world and library (10 x 10, 14 tasks, 10,000 samples per
    # key) at the slip its figures use, under the keying whose rewards the
    # gain describes exactly, with fig_active's 14 targets x 2 seeds x 3,000
    # steps per policy. At 3 seeds one case took about 5.5 min here (float32,
    # alone), most of it replanning for the shifted (novel) targets, whose
    # posterior keeps moving (info_planned: 92 s for them against 38 s for
    # the library targets); in the float64 paper report these sizes took
    # 25.6 min beside another suite (stop 27). Every slip and both keyings at
    # 5 seeds x 5,000 steps would take hours. Pass ``slips``,
    # ``reward_keys``, ``num_seeds`` and ``num_steps`` to ``run`` for a
    # larger grid.
    "paper": {
        **_BASE,
        "suites": ["four_corner", "single_goal"], "slips": [0.01], "reward_keys": ["transition"],
        "num_tasks": 14, "width": 10, "samples_per_pair": 10_000, "num_steps": 3000,
        "num_targets": 14, "num_seeds": 2,
    },
}


def median_ratio_interval(numerator, denominator, level: float = 0.95, num_boot: int = 2000, seed: int = 0):
    r"""Percentile-bootstrap interval of the ratio of two medians.

    .. math::

        \rho = \frac{\operatorname{med}(x)}{\operatorname{med}(y)}, \qquad
        [\rho^*_{(1 - c)/2},\ \rho^*_{(1 + c)/2}]

    where :math:`\rho^*` are the ratios of ``num_boot`` resamples (with
    replacement) of ``x`` and ``y``, drawn independently, and :math:`c` is
    ``level``.

    Parameters
    ----------
    numerator, denominator : array_like
        The samples :math:`x` and :math:`y` (positive; 1-d, non-empty).
    level : float
        :math:`c \in (0, 1)`.
    num_boot : int
        Resamples, >= 1.
    seed : int
        Seeds the resampling (numpy).

    Returns
    -------
    (float, float, float)
        :math:`\rho` and the interval's ends.

    Raises
    ------
    ValueError
        On empty or non-positive samples, ``level`` outside (0, 1) or ``num_boot`` < 1.
    """
    x, y = np.asarray(numerator, float).ravel(), np.asarray(denominator, float).ravel()
    for name, v in (("numerator", x), ("denominator", y)):
        if v.size == 0:
            raise ValueError(f"{name} must be a non-empty sample")
        check_positive(name, v)
    check_in_open_interval("level", level, 0.0, 1.0)
    num_boot = check_count("num_boot", num_boot)
    rng = np.random.default_rng(seed)
    bx = np.median(rng.choice(x, (num_boot, x.size)), axis=-1)
    by = np.median(rng.choice(y, (num_boot, y.size)), axis=-1)
    low, high = np.quantile(bx / by, [(1 - level) / 2, (1 + level) / 2])
    return float(np.median(x) / np.median(y)), float(low), float(high)


def _settle(ok, num_steps):
    holds = np.flip(np.logical_and.accumulate(np.flip(ok, -1), axis=-1), -1)
    return np.where(holds[..., -1], np.argmax(holds, axis=-1) + 1, num_steps + 1)


@jax.jit
def _prob_novel(localizer, keys, rewards):
    def one(run_keys, run_rewards):
        def body(state, xs):
            state = localizer.update(state, *xs)
            return state, localizer.prob_novel(state)

        return jax.lax.scan(body, localizer.init(), (run_keys, run_rewards))[1]

    return jax.vmap(one)(keys, rewards)


def _runs(library, targets, policy, size, key):
    """Every target's runs, stacked ``[target * seed, ...]``: (btlt probs, reward, P(novel))."""
    parts = [
        run_localization(
            library, None, t, size["num_steps"], size["num_seeds"], policy=policy,
            key=jax.random.fold_in(key, i), methods=("btlt",), info_lambda=size["info_lambda"],
        )
        for i, t in enumerate(targets)
    ]
    probs = np.concatenate([ds.btlt.values for ds in parts])
    reward = np.concatenate([ds.reward.values for ds in parts])
    keys = np.concatenate(
        [key_index(library.world, library.reward_key, ds.pair.values, ds.outcome.values) for ds in parts]
    )
    novel = np.asarray(_prob_novel(make_localizer(library), jnp.asarray(keys), jnp.asarray(reward)))
    return probs, reward, novel


def _measure(probs, reward, novel, target, size):
    n = size["num_steps"]
    p_true = np.take_along_axis(probs, target[:, None, None], -1)[..., 0]
    loc = _settle(p_true >= LOCALIZED, n)
    steps = np.arange(1, n + 1)
    negative = np.sum((reward < 0) & (steps[None] <= loc[:, None]), axis=-1)
    return {
        "localization_step": loc,
        "final_correct": probs[:, -1].argmax(-1) == target,
        "negative_before": negative,
        "reward_window": reward[:, : size["reward_window"]].sum(-1),
        "false_novel": np.any(novel > LOCALIZED, axis=-1),
    }


def run(profile: str = "quick", seed: int = 0, progress: bool = True, **overrides) -> xr.Dataset:
    """Run the suite; returns a labelled result over ``suite``, ``slip``, ``reward_key``, ``policy``, ``run``.

    Parameters
    ----------
    profile : {"tiny", "quick", "paper"}
    seed : int
        Seeds the runs; the libraries are the shared ones of seed 0.
    progress : bool
        Show a progress bar over the cases.
    **overrides
        Replace entries of ``SIZES[profile]``.

    Raises
    ------
    ValueError
        On an unknown profile, override, suite, or sizes that are not integers >= 1.
    """
    size = resolve_sizes(SIZES, profile, overrides)
    for name in ("num_targets", "num_seeds", "num_steps", "num_tasks", "width", "samples_per_pair", "reward_window"):
        check_count(name, size[name])
    unknown = set(size["suites"]) - set(SUITES)
    if unknown:
        raise ValueError(f"suites must be among {tuple(SUITES)}; got {sorted(unknown)}")
    if size["num_targets"] > size["num_tasks"]:
        raise ValueError(f"num_targets must be <= num_tasks={size['num_tasks']}; got {size['num_targets']}")
    cases = list(itertools.product(size["suites"], size["slips"], size["reward_keys"]))
    runs = size["num_targets"] * size["num_seeds"]
    shape = (len(size["suites"]), len(size["slips"]), len(size["reward_keys"]), len(POLICIES), runs)
    out = {k: np.zeros(shape) for k in ("localization_step", "final_correct", "negative_before", "reward_window", "false_novel")}
    novel_step = np.full(shape, np.nan)
    for c, (suite, slip, reward_key) in enumerate(tqdm(cases, disable=not progress, desc="active")):
        index = np.unravel_index(c, shape[:3])
        library = SUITES[suite](
            slip=float(slip), num_tasks=size["num_tasks"], samples_per_pair=size["samples_per_pair"],
            seed=0, width=size["width"], height=size["width"], reward_key=reward_key,
        )
        targets = list(range(size["num_targets"]))
        target = np.repeat(targets, size["num_seeds"])
        tasks = jax.tree.map(np.asarray, library.tasks)
        shifted = [
            library.task(t)._replace(goal_mean=jnp.asarray(tasks.goal_mean[t] + size["shift_sd"] * tasks.goal_std[t]))
            for t in targets
        ]
        for p, policy in enumerate(POLICIES):
            key = jax.random.fold_in(jax.random.fold_in(jax.random.key(seed), c), p)
            measured = _measure(*_runs(library, targets, policy, size, key), target, size)
            for k, v in measured.items():
                out[k][index + (p,)] = v
            if policy != "oracle":
                _, _, novel = _runs(library, shifted, policy, size, jax.random.fold_in(key, 1))
                novel_step[index + (p,)] = _settle(novel > LOCALIZED, size["num_steps"])
    dims = ("suite", "slip", "reward_key", "policy", "run")
    data = {k: (dims, v) for k, v in out.items()}
    data["novel_decision_step"] = (dims, novel_step)
    loc = out["localization_step"]
    median = np.median(loc, axis=-1)
    acc = out["final_correct"].mean(-1)
    at = {p: POLICIES.index(p) for p in POLICIES}
    checks = {
        "planned_localizes_no_later_than_random": bool(np.all(median[..., at["info_planned"]] <= median[..., at["random"]])),
        "planned_accuracy_no_lower_than_switching": bool(
            np.all(acc[..., at["info_planned"]] >= acc[..., at["task_switching"]] - 1e-12)
        ),
    }
    ratio = np.zeros(shape[:3] + (3,))
    for index in np.ndindex(*shape[:3]):
        ratio[index] = median_ratio_interval(loc[index + (at["info_planned"],)], loc[index + (at["task_switching"],)])
    case = ("suite", "slip", "reward_key")
    data["planned_over_switching"] = (case, ratio[..., 0])
    data["planned_over_switching_low"] = (case, ratio[..., 1])
    data["planned_over_switching_high"] = (case, ratio[..., 2])
    coords = {"suite": size["suites"], "slip": [float(s) for s in size["slips"]], "reward_key": size["reward_keys"],
              "policy": list(POLICIES), "run": np.arange(runs)}
    return make_result("active", data, checks, {"profile": profile, "seed": seed, **size}, coords=coords)


def plot(result: xr.Dataset) -> dict[str, Figure]:
    """Localization-step distributions per policy, one panel per case, from the saved result."""
    figures = {}
    for suite in result.suite.values:
        one = result.sel(suite=suite)
        cases = [(s, k) for s in one.slip.values for k in one.reward_key.values]
        fig = Figure(figsize=(4 * len(cases), 3.5), layout="constrained")
        axes = np.atleast_1d(fig.subplots(1, len(cases), sharey=True))
        for ax, (slip, reward_key) in zip(axes, cases):
            steps = one.localization_step.sel(slip=slip, reward_key=reward_key)
            ax.boxplot([steps.sel(policy=p).values for p in result.policy.values], whis=(0, 100))
            ax.set_xticks(range(1, result.sizes["policy"] + 1), list(result.policy.values), rotation=45, ha="right")
            ax.set(yscale="log", title=f"slip {slip:g}, {reward_key} keys", ylabel="localization step")
        figures[f"active_{suite}"] = fig
    return figures


def describe(result: xr.Dataset) -> str:
    """A short paragraph of what the numbers show."""
    s = result_settings(result)
    parts = []
    for suite, slip, reward_key in itertools.product(result.suite.values, result.slip.values, result.reward_key.values):
        one = result.sel(suite=suite, slip=slip, reward_key=reward_key)
        rows = ", ".join(
            f"{p} {float(one.localization_step.sel(policy=p).median()):,.0f} "
            f"({float(one.final_correct.sel(policy=p).mean()):.0%} right)"
            for p in result.policy.values
        )
        ratio = (f"planned over task switching {float(one.planned_over_switching):.2f} (95% bootstrap "
                 f"{float(one.planned_over_switching_low):.2f}-{float(one.planned_over_switching_high):.2f})")
        parts.append(f"{suite}, slip {slip:g}, {reward_key} keys: median localization step {rows}; {ratio}.")
    return (
        f"<p>{s['num_targets']} targets x {s['num_seeds']} seeds of {s['num_steps']:,} steps per case, "
        f"{s['num_tasks']} tasks on a {s['width']}x{s['width']} grid. " + " ".join(parts) + "</p>"
    )
