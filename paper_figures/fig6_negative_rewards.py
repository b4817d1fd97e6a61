"""Fig. 6: a close-up of Fig. 5's early steps and the negative rewards received.

The paper (Fig. 6 and the Results text): "the number of negative rewards
received before localization were considerably less than when learning from
scratch", because the agent explores by following library policies and
"fault avoidant behavior is often uniform across tasks".

The same three agents as Fig. 5 over the first world steps: the cumulative
count of negative rewards (walls, backward moves) per run, its median and
interquartile band, and the counts of both agents at each BTLT run's
localization step (paired with the Q-learning run of the same target and seed).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from btlt_ppl.validation.results import load_result

from . import common
from .common import Claim, fmt, spread, verdict
from .fig5_average_reward import AGENTS, EPSILON, SLIP, reward_runs

NAME = "fig6_negative_rewards"
PROFILES = {
    "tiny": dict(num_steps=300, num_seeds=2, num_targets=2, num_tasks=4, samples_per_pair=500, width=5, height=5),
    "quick": dict(num_steps=2_000, num_seeds=4, num_targets=14, **common.LIBRARY),
    "paper": dict(num_steps=3_000, num_seeds=10, num_targets=14, **common.LIBRARY),
}
#: "Considerably less": BTLT's median count at most this fraction of Q-learning's.
CONSIDERABLY = 0.5


def compute(profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides) -> Path:
    """Run the agents of Fig. 5 for the early steps; save as ``out_dir/fig6_negative_rewards.nc``."""
    size = common.sizes(PROFILES, profile, overrides)
    runs = reward_runs(size, seed, progress)
    cumulative = np.stack([np.cumsum(runs[a] < 0, axis=1) for a in AGENTS])
    loc = runs["localization_step"]
    at = np.minimum(loc, size["num_steps"]) - 1
    data = {
        "negative_quartiles": (("agent", "quantile", "step"), np.moveaxis(common.quartiles(cumulative, 1), 0, 1)),
        "negative_at_localization": (("agent", "run"), cumulative[:, np.arange(len(loc)), at]),
        "localization_step": (("run",), loc),
    }
    coords = {
        "agent": list(AGENTS),
        "quantile": list(common.QUANTILES),
        "step": np.arange(1, size["num_steps"] + 1),
        "run": np.arange(len(loc)),
    }
    settings = dict(profile=profile, seed=seed, slip=SLIP, epsilon=EPSILON, **size)
    return common.finish(NAME, data, coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """The paper's Fig. 6 claim, measured on ``ds``."""
    neg = {a: ds.negative_at_localization.sel(agent=a).values for a in AGENTS}
    ratio = np.median(neg["btlt_task_switching"]) / max(np.median(neg["q_learning"]), 1)
    return [
        Claim(
            "fig6_fewer_negative_rewards",
            "The number of negative rewards received before localization were considerably less than "
            "when learning from scratch.",
            f"negative rewards up to each run's BTLT localization step: BTLT task switching "
            f"{spread(neg['btlt_task_switching'])}, Q-learning {spread(neg['q_learning'])} "
            f"(ratio of medians {fmt(ratio)}).",
            verdict(ratio <= CONSIDERABLY, ratio < 1),
            "" if ratio <= CONSIDERABLY else f"ratio {fmt(ratio)} (considerably less: ≤ {CONSIDERABLY})",
        )
    ]


def plot(nc_path, out_dir=None) -> Path:
    """Draw Fig. 6 from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    ds = load_result(nc_path)
    fig = Figure(figsize=(12, 4.5), layout="constrained")
    ax_cum, ax_box = fig.subplots(1, 2)
    steps = ds.step.values
    for agent in AGENTS:
        q = ds.negative_quartiles.sel(agent=agent).values
        ax_cum.fill_between(steps, q[0], q[2], alpha=0.25)
        ax_cum.plot(steps, q[1], label=agent.replace("_", " "))
    ax_cum.axvline(np.median(ds.localization_step), color="grey", ls=":", label="median BTLT localization")
    ax_cum.set(xlabel="world steps", ylabel="cumulative negative rewards", title="median and IQR over runs")
    ax_cum.legend()
    ax_box.boxplot([ds.negative_at_localization.sel(agent=a).values for a in AGENTS[:2]],
                   tick_labels=[a.replace("_", " ") for a in AGENTS[:2]])
    ax_box.set(ylabel="negative rewards", title="up to each run's BTLT localization step")
    fig.suptitle("Fig. 6: early steps, negative rewards")
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig6_negative_rewards --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
