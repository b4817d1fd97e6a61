"""Fig. 3: P(T_i) of 14 tasks against world steps, BTLT with random exploration, slip 1 %.

The paper (Fig. 3 and the Results text): with 1 % world randomness the
rewards are not normal, yet BTLT, assuming the target is in the library,
converges to the true task, "often ... quite suddenly ... when an essential
piece of information was sampled"; in the single-goal suite it localizes
"after sampling from the goal state a few times".

We run every target of the four-corner suite (and, as a second panel, of
the single-goal suite) with several seeds each and show one representative
run (the run with the median localization step) and the median and
interquartile band of P(true task) over all runs.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np
from matplotlib.figure import Figure

from btlt_ppl.validation.libraries import four_corner_library, single_goal_library
from btlt_ppl.validation.results import load_result, result_settings

from . import common
from .common import Claim, fmt, spread, verdict

NAME = "fig3_random_exploration"
SLIP = 0.01
PROFILES = {
    "tiny": dict(num_steps=300, num_seeds=2, num_targets=2, num_tasks=4, width=5, height=5, samples_per_pair=500),
    "quick": dict(num_steps=5_000, num_seeds=4, num_targets=14, num_tasks=14, width=10, height=10, samples_per_pair=10_000),
    "paper": dict(num_steps=10_000, num_seeds=10, num_targets=14, num_tasks=14, width=10, height=10, samples_per_pair=10_000),
}
#: A rise of P(true) by at least this much in one step counts as "sudden".
SUDDEN_JUMP = 0.5
#: "A few" goal visits: at most this many before localization.
FEW_VISITS = 10


def _library_kwargs(size: dict, seed: int) -> dict:
    keys = ("num_tasks", "samples_per_pair", "width", "height")
    return dict(slip=SLIP, seed=seed, **{k: size[k] for k in keys})


def compute(profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides) -> Path:
    """Run both suites and save the summaries as ``out_dir/fig3_random_exploration.nc``."""
    size = common.sizes(PROFILES, profile, overrides)
    key_four, key_single = jax.random.split(jax.random.key(seed))
    targets = range(size["num_targets"])
    library = four_corner_library(**_library_kwargs(size, seed))
    runs = common.localization_runs(
        library, targets, size["num_seeds"], size["num_steps"], "random", key_four, progress
    )
    data = common.localization_summary(runs)

    single = single_goal_library(**_library_kwargs(size, seed))
    sg_runs = common.localization_runs(
        single, targets, size["num_seeds"], size["num_steps"], "random", key_single, progress
    )
    sg = common.localization_summary(sg_runs)
    # Task i's goal is the world's goal i (single_goal_suite activates one goal per task).
    entries = np.stack(
        [
            common.cell_entries(single.world, sg_runs.pair.values[r], single.world.goals[t])
            for r, t in enumerate(sg_runs.run_target.values)
        ]
    )
    # Entries on steps 1..L, L the localization step: the entry that localizes counts.
    before = np.arange(1, size["num_steps"] + 1) <= sg["localization_step"][1][:, None]
    data["sg_p_true_quartiles"] = sg["p_true_quartiles"]
    data["sg_localization_step"] = (("sg_run",), sg["localization_step"][1])
    data["sg_goal_entries"] = (("sg_run",), np.sum(entries & before, axis=1))
    coords = {
        "step": runs.step.values,
        "quantile": list(common.QUANTILES),
        "task": list(library.names),
        "run": runs.run.values,
        "sg_run": sg_runs.run.values,
    }
    settings = dict(profile=profile, seed=seed, slip=SLIP, policy="random", localized_at=common.LOCALIZED, **size)
    return common.finish(NAME, data, coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """The paper's Fig. 3 claims, measured on ``ds``."""
    steps = ds.sizes["step"]
    loc = ds.localization_step.values
    localized = loc <= steps
    frac = localized.mean()
    sudden = (ds.max_jump.values[localized] >= SUDDEN_JUMP).mean() if localized.any() else 0.0
    sg_loc = ds.sg_localization_step.values
    sg_frac = (sg_loc <= steps).mean()
    sg_entries = ds.sg_goal_entries.values[sg_loc <= steps]
    sg_median = np.median(sg_entries) if sg_entries.size else np.inf
    return [
        Claim(
            "fig3_converges",
            "Fig. 3: with 1 % world randomness (rewards not normal) BTLT converges to the true task "
            "under random exploration.",
            f"P(true) ≥ {common.LOCALIZED} to the end in {fmt(frac)} of runs by step {steps:,}; "
            f"localization step {spread(loc, steps)}.",
            verdict(frac >= 0.9, frac >= 0.5),
            "" if frac >= 0.9 else f"only {fmt(frac)} of runs stay at P(true) ≥ {common.LOCALIZED} by the last step",
        ),
        Claim(
            "fig3_sudden",
            "Often the probabilities would swing quite suddenly to the correct answer when an "
            "essential piece of information was sampled.",
            f"{fmt(sudden)} of localized runs have a one-step rise of P(true) ≥ {SUDDEN_JUMP}; "
            f"largest one-step rise {spread(ds.max_jump.values)}.",
            verdict(sudden >= 0.5, sudden >= 0.2),
            "" if sudden >= 0.5 else "most runs converge through many small steps, not one jump",
        ),
        Claim(
            "fig3_single_goal_few_visits",
            "In the case with the single goal locations, BTLT was able to localize after sampling "
            "from the goal state a few times.",
            f"single-goal suite: localized in {fmt(sg_frac)} of runs; entries into the true goal up to "
            f"and including the localization step {spread(sg_entries) if sg_entries.size else 'n/a (none localized)'}.",
            verdict(sg_frac >= 0.9 and sg_median <= FEW_VISITS, sg_frac >= 0.5),
            ""
            if sg_frac >= 0.9 and sg_median <= FEW_VISITS
            else f"localized in {fmt(sg_frac)} of runs, median goal entries {fmt(sg_median)} (few: ≤ {FEW_VISITS})",
        ),
    ]


def plot_localization(ax_run, ax_band, ds, prefix: str = "", title: str = ""):
    """The representative run's P(T_i) and the P(true) band over runs (shared with Fig. 4)."""
    steps = ds.step.values
    settings = result_settings(ds)
    rep = int(ds[f"{prefix}representative_run"]) if f"{prefix}representative_run" in ds else None
    if rep is not None:
        true = int(ds[f"{prefix}run_target"].values[rep])
        probs = ds[f"{prefix}representative_probs"].values
        for i in range(probs.shape[1]):
            ax_run.plot(steps, probs[:, i], lw=2.2 if i == true else 0.8, color="k" if i == true else None)
        ax_run.set_title(f"{title}one run (median localization), true task bold")
        ax_run.set_ylabel("P(T_i)")
    q = ds[f"{prefix}p_true_quartiles"].values
    ax_band.fill_between(steps, q[0], q[2], alpha=0.3, label="IQR")
    ax_band.plot(steps, q[1], label="median")
    ax_band.set_title(f"{title}P(true task) over runs")
    ax_band.legend(loc="lower right")
    for ax in (ax_run, ax_band):
        ax.set_xlabel("world steps")
        ax.set_ylim(-0.02, 1.02)
    return settings


def plot(nc_path, out_dir=None) -> Path:
    """Draw Fig. 3 from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    ds = load_result(nc_path)
    fig = Figure(figsize=(12, 8), layout="constrained")
    axes = fig.subplots(2, 2)
    plot_localization(axes[0, 0], axes[0, 1], ds, title="four corners: ")
    q = ds.sg_p_true_quartiles.values
    steps = ds.step.values
    axes[1, 0].fill_between(steps, q[0], q[2], alpha=0.3, label="IQR")
    axes[1, 0].plot(steps, q[1], label="median")
    axes[1, 0].set(title="single goal: P(true task) over runs", xlabel="world steps", ylim=(-0.02, 1.02))
    axes[1, 0].legend(loc="lower right")
    axes[1, 1].hist(ds.localization_step.values, bins=20, alpha=0.6, label="four corners")
    axes[1, 1].hist(ds.sg_localization_step.values, bins=20, alpha=0.6, label="single goal")
    axes[1, 1].set(title=f"localization step (P(true) ≥ {common.LOCALIZED} to the end)", xlabel="world steps")
    axes[1, 1].legend()
    fig.suptitle(f"Fig. 3: BTLT, random exploration, slip {SLIP:g}")
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig3_random_exploration --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
