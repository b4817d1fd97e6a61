"""Trivial Bayes against BTLT at slip 0 (normal rewards) and slip 1 % (not normal).

The paper (Results): "The Trivial Bayesian Technique functioned so long as
the rewards were distributed normally. However, no consistent convergence
was noted ... when the world randomness generated nonnormal rewards", the
probabilities "swing erratically".

Random exploration of every four-corner target with several seeds, in a
library learned at slip 0 and one at slip 0.01; both methods see the same
rewards. We show the P(true task) bands and count the argmax swings (steps
at which the most probable task changes).
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np
from matplotlib.figure import Figure

from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.results import load_result

from . import common
from .common import Claim, fmt, spread, verdict
from .fig3_random_exploration import PROFILES

NAME = "fig_trivial_bayes"
SLIPS = (0.0, 0.01)
SHOWN_METHODS = ("btlt", "trivial_bayes")


def two_slip_runs(size: dict, seed: int, progress: bool = False) -> dict:
    """Random-exploration runs at each slip of :data:`SLIPS` (same keys): per slip, P(T_i) and MSE's answer.

    Returns ``{"btlt", "trivial_bayes"}: [slip, run, step, task]``,
    ``"mse_best": [slip, run, step]``, ``"target": [run]``.
    """
    out = {m: [] for m in (*SHOWN_METHODS, "mse_best")}
    for slip in SLIPS:
        library = four_corner_library(
            slip=slip, seed=seed, **{k: size[k] for k in ("num_tasks", "samples_per_pair", "width", "height")}
        )
        runs = common.localization_runs(
            library, range(size["num_targets"]), size["num_seeds"], size["num_steps"], "random",
            jax.random.key(seed), progress,
        )
        for m in out:
            out[m].append(runs[m].values)
    return {m: np.stack(v) for m, v in out.items()} | {"target": runs.run_target.values}


def compute(profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides) -> Path:
    """Run both slips and save the summaries as ``out_dir/fig_trivial_bayes.nc``."""
    size = common.sizes(PROFILES, profile, overrides)
    runs = two_slip_runs(size, seed, progress)
    target = runs["target"]
    probs = np.stack([runs[m] for m in SHOWN_METHODS], axis=1)  # slip, method, run, step, task
    p_true = np.take_along_axis(probs, target[None, None, :, None, None], axis=-1)[..., 0]
    best = np.argmax(probs, axis=-1)
    data = {
        "p_true_quartiles": (("slip", "method", "quantile", "step"), np.moveaxis(common.quartiles(p_true, 2), 0, 2)),
        "final_correct": (("slip", "method", "run"), best[..., -1] == target),
        "swings": (("slip", "method", "run"), np.sum(best[..., 1:] != best[..., :-1], axis=-1)),
    }
    coords = {
        "slip": list(SLIPS),
        "method": list(SHOWN_METHODS),
        "quantile": list(common.QUANTILES),
        "step": np.arange(1, size["num_steps"] + 1),
        "run": np.arange(len(target)),
    }
    settings = dict(profile=profile, seed=seed, policy="random", **size)
    return common.finish(NAME, data, coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """The paper's Trivial Bayes claims, measured on ``ds``."""
    correct = {s: ds.final_correct.sel({"slip": s, "method": "trivial_bayes"}).values.mean() for s in SLIPS}
    btlt_correct = ds.final_correct.sel({"slip": 0.01, "method": "btlt"}).values.mean()
    swings = {m: ds.swings.sel({"slip": 0.01, "method": m}).values for m in SHOWN_METHODS}
    erratic = np.median(swings["trivial_bayes"]) > np.median(swings["btlt"])
    no_convergence = correct[0.01] < 0.5
    steps = ds.sizes["step"]
    return [
        Claim(
            "trivial_bayes_normal_rewards",
            "The Trivial Bayesian Technique functioned so long as the rewards were distributed normally.",
            f"slip 0: Trivial Bayes' most probable task is the true one at step {steps:,} in "
            f"{fmt(correct[0.0])} of runs.",
            verdict(correct[0.0] >= 0.9, correct[0.0] >= 0.5),
            "" if correct[0.0] >= 0.9 else f"right in only {fmt(correct[0.0])} of runs",
        ),
        Claim(
            "trivial_bayes_erratic",
            "No consistent convergence was noted when the world randomness generated nonnormal rewards; "
            "the probabilities for the tasks swing erratically.",
            f"slip 0.01, at step {steps:,}: Trivial Bayes right in {fmt(correct[0.01])} of runs (BTLT "
            f"{fmt(btlt_correct)}); argmax swings, Trivial Bayes {spread(swings['trivial_bayes'])}, "
            f"BTLT {spread(swings['btlt'])}.",
            verdict(no_convergence and erratic, no_convergence or erratic),
            ""
            if no_convergence and erratic
            else "Trivial Bayes " + ("converges in most runs" if not no_convergence else "does not swing more than BTLT"),
        ),
    ]


def plot(nc_path, out_dir=None) -> Path:
    """Draw the figure from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    ds = load_result(nc_path)
    fig = Figure(figsize=(15, 4.5), layout="constrained")
    axes = fig.subplots(1, 3)
    steps = ds.step.values
    for ax, slip in zip(axes, SLIPS):
        for method in SHOWN_METHODS:
            q = ds.p_true_quartiles.sel({"slip": slip, "method": method}).values
            ax.fill_between(steps, q[0], q[2], alpha=0.25)
            ax.plot(steps, q[1], label=method.replace("_", " "))
        ax.set(title=f"slip {slip:g}: P(true task), median and IQR", xlabel="world steps", ylim=(-0.02, 1.02))
        ax.legend()
    data = [ds.swings.sel({"slip": s, "method": m}).values for s in SLIPS for m in SHOWN_METHODS]
    labels = [f"{m.replace('_', ' ')}\nslip {s:g}" for s in SLIPS for m in SHOWN_METHODS]
    axes[2].boxplot(data, tick_labels=labels)
    axes[2].set(title="argmax swings per run", ylabel="changes of the most probable task")
    fig.suptitle("Trivial Bayes vs BTLT, random exploration")
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig_trivial_bayes --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
