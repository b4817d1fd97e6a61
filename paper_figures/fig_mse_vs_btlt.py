"""MSE's steps to settle on the true task against BTLT's and Trivial Bayes'.

The paper (Results): "The simple Mean Squared Error Technique did not
require the normal assumption, and eventually converged to the correct
solution even in situations without normally distributed rewards. However
this technique required many samples to localize correctly."

The runs of the Trivial Bayes figure (random exploration, slip 0 and 0.01):
for each method, the settle step, from which its answer (MSE's argmin,
BTLT's and Trivial Bayes' argmax) is the true task to the end of the run.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from btlt_ppl.validation.results import load_result, result_settings

from . import common
from .common import Claim, fmt, fmt_step, spread, verdict
from .fig3_random_exploration import PROFILES
from .fig_trivial_bayes import SLIPS, two_slip_runs

NAME = "fig_mse_vs_btlt"
SHOWN_METHODS = ("mse", "btlt", "trivial_bayes")
#: "Many more samples": MSE's median settle step at least this many times BTLT's.
MANY_MORE = 2


def compute(profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides) -> Path:
    """Run both slips and save the settle steps as ``out_dir/fig_mse_vs_btlt.nc``."""
    size = common.sizes(PROFILES, profile, overrides)
    runs = two_slip_runs(size, seed, progress)
    target = runs["target"][:, None]
    best = {"mse": runs["mse_best"], "btlt": runs["btlt"].argmax(-1), "trivial_bayes": runs["trivial_bayes"].argmax(-1)}
    settle = np.stack([common.settle_step(best[m] == target) for m in SHOWN_METHODS], axis=1)
    data = {"settle_step": (("slip", "method", "run"), settle)}
    coords = {"slip": list(SLIPS), "method": list(SHOWN_METHODS), "run": np.arange(len(runs["target"]))}
    settings = dict(profile=profile, seed=seed, policy="random", **size)
    return common.finish(NAME, data, coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """The paper's MSE claims, measured on ``ds``."""
    steps = result_settings(ds)["num_steps"]
    settle = {(s, m): ds.settle_step.sel({"slip": s, "method": m}).values for s in SLIPS for m in SHOWN_METHODS}
    settled = (settle[0.01, "mse"] <= steps).mean()
    ratio = {s: np.median(settle[s, "mse"]) / np.median(settle[s, "btlt"]) for s in SLIPS}
    slower = [ratio[s] >= MANY_MORE for s in SLIPS]
    return [
        Claim(
            "mse_converges_without_normality",
            "The simple Mean Squared Error Technique did not require the normal assumption, and eventually "
            "converged to the correct solution even without normally distributed rewards.",
            f"slip 0.01: MSE's argmin settles on the true task within {steps:,} steps in {fmt(settled)} of "
            f"runs; settle step {spread(settle[0.01, 'mse'], steps)}.",
            verdict(settled >= 0.9, settled >= 0.5),
            "" if settled >= 0.9 else f"settled in only {fmt(settled)} of runs",
        ),
        Claim(
            "mse_needs_many_samples",
            "However this technique required many samples to localize correctly (compared with BTLT).",
            "; ".join(
                f"slip {s:g}: MSE settles at {spread(settle[s, 'mse'], steps)}, BTLT at "
                f"{spread(settle[s, 'btlt'], steps)} (ratio of medians {fmt(ratio[s])})"
                for s in SLIPS
            )
            + ".",
            verdict(all(slower), any(slower)),
            ""
            if all(slower)
            else "MSE does not need many more samples than BTLT at slip "
            + ", ".join(f"{s:g} (ratio {fmt(ratio[s])})" for s, ok in zip(SLIPS, slower) if not ok)
            + "; at slip 0.01 pair-keyed BTLT is slowed by rarely visited slip pairs near goals, "
            f"whose one-sample means are scored as if normal (median BTLT settle "
            f"{fmt_step(np.median(settle[0.01, 'btlt']), steps)})",
        ),
    ]


def plot(nc_path, out_dir=None) -> Path:
    """Draw the figure from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    ds = load_result(nc_path)
    steps = result_settings(ds)["num_steps"]
    fig = Figure(figsize=(12, 4.5), layout="constrained")
    for ax, slip in zip(fig.subplots(1, 2), SLIPS):
        for method in SHOWN_METHODS:
            values = ds.settle_step.sel({"slip": slip, "method": method}).values
            ax.ecdf(np.where(values > steps, np.inf, values), label=method.replace("_", " "))
        ax.set(title=f"slip {slip:g}: settle step (answer right to the end)", xlabel="world steps",
               ylabel="fraction of runs settled")
        ax.legend()
    fig.suptitle("MSE vs BTLT vs Trivial Bayes, random exploration")
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig_mse_vs_btlt --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
