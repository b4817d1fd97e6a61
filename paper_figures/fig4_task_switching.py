"""Fig. 4: P(T_i) of 14 tasks against world steps, BTLT with task switching, slip 1 %.

The paper (Fig. 4 and the Results text): the agent follows the policy of
the currently most probable library task and re-decides at every step; "it
took much longer to localize when using task switching than it did when
using random exploration", because the agent spends time on inappropriate
tasks and is less likely to stumble into the key sample.

We run every target of the four-corner suite with several seeds under both
policies (same targets, same seeds) and show the task-switching run with the
median localization step, the P(true task) band, and the distribution of
localization steps of both policies side by side.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.results import load_result

from . import common
from .common import Claim, fmt, fmt_step, spread, verdict
from .fig3_random_exploration import PROFILES, SLIP, plot_localization

NAME = "fig4_task_switching"
POLICIES = ("random", "task_switching")
#: Exploration rate of task switching (the paper says "some exploration").
EPSILON = 0.1


def compute(profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides) -> Path:
    """Run both policies and save the summaries as ``out_dir/fig4_task_switching.nc``."""
    size = common.sizes(PROFILES, profile, overrides)
    library = four_corner_library(
        slip=SLIP, seed=seed, **{k: size[k] for k in ("num_tasks", "samples_per_pair", "width", "height")}
    )
    key = jax.random.key(seed)
    summaries = []
    for policy in POLICIES:
        # The same key for both policies: run r has the same target, start and seed.
        runs = common.localization_runs(
            library, range(size["num_targets"]), size["num_seeds"], size["num_steps"], policy, key, progress,
            epsilon=EPSILON,
        )
        summaries.append(xr.Dataset(common.localization_summary(runs)))
    data = xr.concat(summaries, dim="policy")
    coords = {
        "policy": list(POLICIES),
        "step": runs.step.values,
        "quantile": list(common.QUANTILES),
        "task": list(library.names),
        "run": runs.run.values,
    }
    settings = dict(profile=profile, seed=seed, slip=SLIP, epsilon=EPSILON, localized_at=common.LOCALIZED, **size)
    return common.finish(NAME, dict(data.data_vars), coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """The paper's Fig. 4 claim, measured on ``ds``."""
    steps = ds.sizes["step"]
    loc = {p: ds.localization_step.sel(policy=p).values for p in POLICIES}
    median = {p: np.median(v) for p, v in loc.items()}
    slower = median["task_switching"] > median["random"]
    frac = {p: (v <= steps).mean() for p, v in loc.items()}
    return [
        Claim(
            "fig4_task_switching_slower",
            "It took much longer to localize when using task switching than it did when using "
            "random exploration (Figs. 3 and 4).",
            f"localization step, random: {spread(loc['random'], steps)}; task switching: "
            f"{spread(loc['task_switching'], steps)}; localized by step {steps:,}: "
            f"{fmt(frac['random'])} vs {fmt(frac['task_switching'])}.",
            verdict(slower),
            ""
            if slower
            else f"task switching localizes sooner here (median {fmt_step(median['task_switching'], steps)} vs "
            f"{fmt_step(median['random'], steps)}): following a library policy heads for the goal corners, "
            "whose rewards are the informative samples, while random exploration rarely reaches them",
        )
    ]


def plot(nc_path, out_dir=None) -> Path:
    """Draw Fig. 4 from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    ds = load_result(nc_path)
    fig = Figure(figsize=(15, 4.5), layout="constrained")
    axes = fig.subplots(1, 3)
    plot_localization(axes[0], axes[1], ds.sel(policy="task_switching"), title="task switching: ")
    steps = ds.sizes["step"]
    for policy in POLICIES:
        loc = ds.localization_step.sel(policy=policy).values
        axes[2].ecdf(np.where(loc > steps, np.inf, loc), label=policy)
    axes[2].set(title="localization step (ECDF; censored runs never reach 1)", xlabel="world steps",
                ylabel="fraction of runs localized", xlim=(0, steps))
    axes[2].legend()
    fig.suptitle(f"Fig. 4: BTLT with task switching (epsilon {EPSILON:g}), slip {SLIP:g}")
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig4_task_switching --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
