"""What the slip suite shows, drawn from its saved result alone: the summary table, the figures, the paragraph.

The figures of :func:`plot` and the paragraph of :func:`describe` read only
the result of :func:`btlt_ppl.validation.slip.run` (its coordinates and
settings), so a saved report redraws them without the suite's code paths.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import xarray as xr
from matplotlib.figure import Figure

from btlt_ppl.validation.results import result_settings

__all__ = ["describe", "plot", "table"]


def table(result: xr.Dataset) -> pd.DataFrame:
    """The suite's summary table, from a saved result.

    One row per method and slip; each figure of merit has a column per keying,
    side by side.
    """
    rows = []
    for reward_key in result.reward_key.values:
        for method in result.technique.values:
            for slip in result.slip.values:
                one = result.sel(reward_key=reward_key, technique=method, slip=slip)
                row = {"reward_key": str(reward_key), "technique": str(method), "slip": float(slip)}
                row |= {
                    f"right@{b}": float(one.correct_rate.sel(budget=b))
                    for b in result.budget.values
                }
                row |= {
                    f"P>=0.95@{b}": float(one.confident_rate.sel(budget=b))
                    for b in result.budget.values
                }
                row |= {
                    "median steps to settle": float(one.median_steps_to_settle),
                    "median steps to P>=0.95": float(one.median_steps_to_confident),
                    "mean swings": float(one.mean_swings),
                }
                rows.append(row)
    return (
        pd.DataFrame(rows)
        .set_index(["technique", "slip", "reward_key"])
        .unstack("reward_key")
        .reindex(
            pd.MultiIndex.from_product(
                [result.technique.values, result.slip.values], names=["technique", "slip"]
            )
        )
        .reindex(columns=list(result.reward_key.values), level="reward_key")
    )


def _grouped_bars(ax, result, values, labels, colors) -> None:
    """Bars of ``values[group, slip]`` grouped by slip; a transition-keyed group is hatched."""
    x = np.arange(result.sizes["slip"])
    width = 0.8 / len(values)
    for i, (v, label, color) in enumerate(zip(values, labels, colors)):
        hatch = "//" if "transition" in label else None
        ax.bar(x + i * width, v, width, label=label, hatch=hatch, color=color)
    ax.set_xticks(x + width * (len(values) - 1) / 2, [f"{s:g}" for s in result.slip.values])
    ax.set_xlabel("slip")


def _plotnon_normality(result) -> Figure:
    fig = Figure(figsize=(11, 4), layout="tight")
    ax_scatter, ax_frac = fig.subplots(1, 2)
    for slip in result.slip.values[result.slip.values > 0]:
        one = result.sel(slip=slip)
        mixed = (one.pair_skewness != 0) | (one.pair_excess_kurtosis != 0)
        ax_scatter.scatter(
            one.pair_skewness.values[mixed],
            one.pair_excess_kurtosis.values[mixed],
            s=8,
            alpha=0.6,
            label=f"slip {slip:g}",
        )
    largest = float(result.max_abs_shape.sel(reward_key="transition").max())
    ax_scatter.set(
        xscale="symlog",
        yscale="symlog",
        xlabel="skewness",
        ylabel="excess kurtosis",
        title=f"Pair-keyed moments of the non-normal pairs (task 0)\n"
        f"transition-keyed: every |shape moment| <= {largest:.1g}",
    )
    ax_scatter.legend()
    keys = [str(k) for k in result.reward_key.values]
    _grouped_bars(
        ax_frac,
        result,
        [result.fraction_non_normal.sel(reward_key=k).values for k in keys],
        [f"{k}-keyed" for k in keys],
        ["C0"] * len(keys),
    )
    ax_frac.set(ylabel="fraction of keys", title="Non-normal reward keys (all tasks)")
    ax_frac.legend()
    return fig


def _plot_localization(result) -> Figure:
    slips, keys = result.slip.values, result.reward_key.values
    fig = Figure(figsize=(3.2 * len(slips), 3.4 * len(keys)), layout="tight")
    axes = fig.subplots(len(keys), len(slips), sharex=True, sharey=True, squeeze=False)
    steps = result.curve_step.values
    for row, reward_key in zip(axes, keys):
        for ax, slip in zip(row, slips):
            for i, method in enumerate(result.technique.values):
                one = result.sel(reward_key=reward_key, slip=slip, technique=method)
                (line,) = ax.plot(
                    steps, one.correct_curve.values, color=f"C{i}", label=f"{method} argmax right"
                )
                if np.isfinite(one.confident_curve.values).all():
                    ax.plot(
                        steps,
                        one.confident_curve.values,
                        "--",
                        color=line.get_color(),
                        label=f"{method} P(true) >= {result_settings(result)['confident']}",
                    )
            ax.set(xscale="log", title=f"{reward_key}-keyed, slip {slip:g}", ylim=(0, 1.02))
        row[0].set_ylabel("fraction of runs")
    for ax in axes[-1]:
        ax.set_xlabel("world steps")
    axes[0, -1].legend(fontsize="small", loc="lower right")
    settings = result_settings(result)
    fig.suptitle(
        "Localization under random exploration (four-corner suite), pair- against "
        f"transition-keyed, target prior {settings['target_prior']}"
    )
    return fig


def _plot_swings(result) -> Figure:
    fig = Figure(figsize=(11, 4), layout="tight")
    ax_swing, ax_settle = fig.subplots(1, 2)
    groups = [
        (i, str(m), str(k))
        for i, m in enumerate(result.technique.values)
        for k in result.reward_key.values
    ]
    labels = [f"{m}, {k}" for _, m, k in groups]
    colors = [f"C{i}" for i, _, _ in groups]
    for ax, name, label in (
        (ax_swing, "mean_swings", "mean argmax swings per run"),
        (ax_settle, "settled_fraction", "fraction of runs settled"),
    ):
        values = [result[name].sel(technique=m, reward_key=k).values for _, m, k in groups]
        _grouped_bars(ax, result, values, labels, colors)
        ax.set_ylabel(label)
    ax_swing.legend(fontsize="small", ncol=2)
    return fig


def plot(result: xr.Dataset) -> dict[str, Figure]:
    """Figures drawn from a (saved) result: non-normality, localization curves, swings."""
    return {
        "non_normality": _plotnon_normality(result),
        "localization": _plot_localization(result),
        "swings": _plot_swings(result),
    }


def _rates(final, reward_key, slip) -> str:
    one = final.sel(reward_key=reward_key, slip=slip)
    return ", ".join(f"{float(one.sel(technique=m)):.0%} ({m})" for m in final.technique.values)


def describe(result: xr.Dataset) -> str:
    """A short HTML paragraph of what the numbers show, and the summary table."""
    settings = result_settings(result)
    final = result.correct_rate.isel(budget=-1)
    budget = int(result.budget.values[-1])
    slip0 = result.slip.values[0]
    worst = result.slip.values[-1]
    pair_key = result.sel(reward_key="pair")
    transition = result.sel(reward_key="transition")
    text = [
        (
            f"Pair-keyed rewards are exactly normal only at slip 0; at slip {worst:g}, "
            f"{float(pair_key.fraction_non_normal.sel(slip=worst)):.0%} of the pairs are mixtures "
            f"(median |skewness| {float(pair_key.abs_skewness_quantile.sel(slip=worst, quantile=0.5)):.3g}). "
            f"Transition-keyed rewards are non-normal at "
            f"{float(transition.fraction_non_normal.max()):.0%} of the keys at any slip "
            f"(largest |skewness| or |excess kurtosis| {float(transition.max_abs_shape.max()):.1g})."
        ),
        f"At slip 0, after {budget} steps, the argmax is right in {_rates(final, 'pair', slip0)} "
        "of runs"
        + (
            ", and both keyings agree run by run."
            if bool(result.check_passed.sel(check="keyings_agree_at_slip_0"))
            else "; the keyings DISAGREE there."
        ),
    ]
    for slip in result.slip.values[1:]:
        sentence = [f"Slip {slip:g}, argmax right after {budget} steps:"]
        for reward_key in result.reward_key.values:
            holds = result.claim_holds.sel(slip=slip, reward_key=reward_key)
            sentence.append(
                f"{reward_key}-keyed {_rates(final, reward_key, slip)}, BTLT "
                + ("beats" if bool(holds.sel(claim="btlt_beats_trivial_bayes")) else "does not beat")
                + " Trivial Bayes and "
                + (
                    "settles before"
                    if bool(holds.sel(claim="btlt_settles_before_mse"))
                    else "does not settle before"
                )
                + " MSE;"
            )
        text.append(" ".join(sentence)[:-1] + ".")
    text.append(
        "BTLT scores each key's sample mean (the default); btlt_posterior_mean scores the target's "
        f"posterior mean under the target prior {settings['target_prior']}, the paper read literally, "
        "whose shrinkage its Student-t does not include; generative is the exact posterior of the "
        "generative task-identity model, and Trivial Bayes its limit for an exactly known library. "
        "Pair-keyed, a pair seen once next to a goal is far from its CLT limit; transition-keyed, "
        "every reward is normal and the generative posterior is the world's exact one."
    )
    return (
        "<p>" + " ".join(text) + "</p>\n" + table(result).to_html(float_format=lambda v: f"{v:.3g}")
    )
