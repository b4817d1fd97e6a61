"""Fig. 5: average reward per step, learning from scratch against BTLT task switching.

The paper (Fig. 5): with the target in the library, "when compared to
learning from scratch the time to localize appears immediate", and
"localization took place long before learning from scratch could have
re-learned the problem".

For every four-corner target and seed we run epsilon-greedy Q-learning from
zeros, BTLT task switching (the greedy policy of the most probable library
task, same epsilon), and, as the ceiling, the target's own optimal policy
with the same epsilon. Rewards are averaged over windows of world steps;
the figure shows the mean over runs with the interquartile band.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np
from matplotlib.figure import Figure
from tqdm.auto import tqdm

from btlt_ppl.learning.agents import evaluate_policy, q_learning
from btlt_ppl.learning.rollout import run_localization
from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.results import load_result

from . import common
from .common import Claim, fmt, spread, verdict

NAME = "fig5_average_reward"
SLIP = 0.01
EPSILON = 0.1
AGENTS = ("q_learning", "btlt_task_switching", "optimal")
PROFILES = {
    "tiny": dict(num_steps=300, num_seeds=2, num_targets=2, num_windows=10, num_tasks=4, samples_per_pair=500,
                 width=5, height=5),
    "quick": dict(num_steps=20_000, num_seeds=4, num_targets=14, num_windows=100, **common.LIBRARY),
    "paper": dict(num_steps=30_000, num_seeds=10, num_targets=14, num_windows=100, **common.LIBRARY),
}
#: An agent has "reached" the learned level when its window mean is at least
#: this fraction of Q-learning's final level (Q-learning's own plateau, so
#: both agents are held to a level that learning from scratch does attain).
LEVEL_FRACTION = 0.9
#: "Appears immediate": BTLT reaches the level at least this many times sooner.
IMMEDIATE_RATIO = 10


def reward_runs(size: dict, seed: int, progress: bool = False) -> dict:
    """Rewards ``[run, step]`` of the three agents and BTLT's localization step per run.

    Runs are ``target x seed``; target ``t`` uses ``fold_in(key, t)``, split
    into one key per agent.
    """
    library = four_corner_library(
        slip=SLIP, seed=seed, **{k: size[k] for k in ("num_tasks", "samples_per_pair", "width", "height")}
    )
    steps, seeds = size["num_steps"], size["num_seeds"]
    out = {agent: [] for agent in AGENTS} | {"localization_step": []}
    for t in tqdm(range(size["num_targets"]), desc="targets", disable=not progress, leave=False):
        key_ts, key_ql, key_opt = jax.random.split(jax.random.fold_in(jax.random.key(seed), t), 3)
        params = library.task(t)
        ts = run_localization(
            library, None, t, steps, seeds, policy="task_switching", methods=("btlt",), key=key_ts, epsilon=EPSILON
        )
        out["btlt_task_switching"].append(ts.reward.values)
        out["localization_step"].append(common.settle_step(ts.btlt.values[..., t] >= common.LOCALIZED))
        out["q_learning"].append(np.asarray(q_learning(key_ql, library.world, params, steps, seeds, EPSILON).reward))
        opt = evaluate_policy(key_opt, library.world, params, library.q_values[t], steps, seeds, EPSILON)
        out["optimal"].append(np.asarray(opt.reward))
    return {k: np.concatenate(v) for k, v in out.items()}


def compute(profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides) -> Path:
    """Run the three agents and save window summaries as ``out_dir/fig5_average_reward.nc``."""
    size = common.sizes(PROFILES, profile, overrides)
    runs = reward_runs(size, seed, progress)
    window = size["num_steps"] // size["num_windows"]
    used = window * size["num_windows"]
    windowed = np.stack([runs[a][:, :used].reshape(-1, size["num_windows"], window).mean(-1) for a in AGENTS])
    level = LEVEL_FRACTION * windowed[0, :, -1].mean()
    reached = windowed >= level
    # First window at or above the level, as the world step that ends it; never: num_steps + 1.
    reach = np.where(reached.any(-1), (np.argmax(reached, -1) + 1) * window, size["num_steps"] + 1)
    data = {
        "mean_reward": (("agent", "window_end"), windowed.mean(1)),
        "reward_quartiles": (("agent", "quantile", "window_end"), np.moveaxis(common.quartiles(windowed, 1), 0, 1)),
        "level": ((), level),
        "reach_step": (("agent", "run"), reach),
        "localization_step": (("run",), runs["localization_step"]),
    }
    coords = {
        "agent": list(AGENTS),
        "quantile": list(common.QUANTILES),
        "window_end": window * np.arange(1, size["num_windows"] + 1),
        "run": np.arange(windowed.shape[1]),
    }
    settings = dict(profile=profile, seed=seed, slip=SLIP, epsilon=EPSILON, window=window, **size)
    return common.finish(NAME, data, coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """The paper's Fig. 5 claim, measured on ``ds``."""
    steps = int(ds.window_end.values[-1])
    first_window = int(ds.window_end.values[0])
    reach = {a: ds.reach_step.sel(agent=a).values for a in AGENTS}
    ratio = np.median(reach["q_learning"]) / np.median(reach["btlt_task_switching"])
    # Reach steps are window ends: a BTLT median at the first window end only
    # says "within the first window", so the ratio is then a lower bound.
    bounded = np.median(reach["btlt_task_switching"]) <= first_window
    ratio_text = (
        f"at least {fmt(ratio)}: BTLT's median is the first window's end, so it reached the level "
        f"within {first_window:,} steps"
        if bounded
        else fmt(ratio)
    )
    return [
        Claim(
            "fig5_localization_immediate",
            "When compared to learning from scratch the time to localize appears immediate; "
            "localization took place long before learning from scratch could have re-learned the problem.",
            f"steps to a window-mean reward ≥ {fmt(ds.level)} ({LEVEL_FRACTION:g} of Q-learning's final level): "
            f"BTLT task switching {spread(reach['btlt_task_switching'], steps)}, Q-learning "
            f"{spread(reach['q_learning'], steps)} (ratio of medians {ratio_text}); BTLT localization step "
            f"{spread(ds.localization_step.values, steps)}.",
            verdict(ratio >= IMMEDIATE_RATIO, ratio > 1),
            "" if ratio >= IMMEDIATE_RATIO else f"BTLT is only {fmt(ratio)} times sooner (immediate: ≥ {IMMEDIATE_RATIO})",
        )
    ]


def plot(nc_path, out_dir=None) -> Path:
    """Draw Fig. 5 from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    ds = load_result(nc_path)
    fig = Figure(figsize=(8, 4.5), layout="constrained")
    ax = fig.subplots()
    x = ds.window_end.values
    for agent in AGENTS:
        q = ds.reward_quartiles.sel(agent=agent).values
        ax.fill_between(x, q[0], q[2], alpha=0.25)
        ax.plot(x, ds.mean_reward.sel(agent=agent), label=agent.replace("_", " "))
    ax.axhline(float(ds.level), color="grey", ls=":", lw=1, label="level for the reach step")
    ax.set(xlabel="world steps", ylabel="average reward per step (window mean)",
           title=f"Fig. 5: learning from scratch vs BTLT task switching (mean, IQR over {ds.sizes['run']} runs)")
    ax.legend()
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig5_average_reward --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
