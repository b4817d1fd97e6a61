"""P(true task) against world steps at slip 0.1: pair-keyed against transition-keyed statistics.

Beyond the paper. The paper models :math:`R(s, a)`, a slip mixture; keying
the statistics by the observed transition :math:`(s, a, s')` makes every
reward normal or constant (:mod:`btlt_ppl.envs.keys`). Random exploration of
every four-corner target is recorded once, in a slip-0.1 world, and replayed
through the pair-keyed and the transition-keyed localizers of two libraries
learned from the same draws, so both keyings see identical rewards.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np
from matplotlib.figure import Figure

from btlt_ppl.envs.keys import REWARD_KEYS, key_index
from btlt_ppl.learning.rollout import make_localizer, replay
from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.results import load_result

from . import common
from .common import Claim, fmt, verdict
from .fig3_random_exploration import PROFILES

NAME = "fig_transition_keys"
SLIP = 0.1
SHOWN_METHODS = ("btlt", "trivial_bayes")


def compute(
    profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides
) -> Path:
    """Record the runs, replay them under both keyings, save ``out_dir/fig_transition_keys.nc``."""
    size = common.sizes(PROFILES, profile, overrides)
    lib_kwargs = {k: size[k] for k in ("num_tasks", "samples_per_pair", "width", "height")}
    libraries = {
        k: four_corner_library(slip=SLIP, seed=seed, reward_key=k, **lib_kwargs) for k in REWARD_KEYS
    }
    runs = common.localization_runs(
        libraries["pair"],
        range(size["num_targets"]),
        size["num_seeds"],
        size["num_steps"],
        "random",
        jax.random.key(seed),
        progress,
    )
    target = runs.run_target.values
    probs = []
    for reward_key, library in libraries.items():
        keys = key_index(library.world, reward_key, runs.pair.values, runs.outcome.values)
        rec = jax.vmap(replay, in_axes=(None, 0, 0))(make_localizer(library), keys, runs.reward.values)
        probs.append([np.asarray(rec.probs_btlt), np.asarray(rec.probs_trivial)])
    probs = np.asarray(probs)  # reward_key, method, run, step, task
    p_true = np.take_along_axis(probs, target[None, None, :, None, None], axis=-1)[..., 0]
    data = {
        "p_true_quartiles": (
            ("reward_key", "method", "quantile", "step"),
            np.moveaxis(common.quartiles(p_true, 2), 0, 2),
        ),
        "final_correct": (("reward_key", "method", "run"), probs[..., -1, :].argmax(-1) == target),
        "final_p_true": (("reward_key", "method", "run"), p_true[..., -1]),
    }
    coords = {
        "reward_key": list(REWARD_KEYS),
        "method": list(SHOWN_METHODS),
        "quantile": list(common.QUANTILES),
        "step": np.arange(1, size["num_steps"] + 1),
        "run": np.arange(len(target)),
    }
    settings = dict(profile=profile, seed=seed, policy="random", slip=SLIP, **size)
    return common.finish(NAME, data, coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """The claim: transition keys localize at slip 0.1 where pair keys do not."""
    steps = ds.sizes["step"]
    rows = []
    for method in SHOWN_METHODS:
        rate = {
            k: float(ds.final_correct.sel({"reward_key": k, "method": method}).values.mean())
            for k in REWARD_KEYS
        }
        result = verdict(rate["transition"] > 0.5 > rate["pair"], rate["transition"] > rate["pair"])
        if result == "yes":
            reason = ""
        elif rate["transition"] <= 0.5:
            reason = f"transition-keyed right in only {fmt(rate['transition'])} of runs"
        elif rate["pair"] >= 0.5:
            reason = f"pair keys also right in most runs ({fmt(rate['pair'])}), if fewer than transition keys"
        else:
            reason = "pair keys do as well as transition keys"
        rows.append(
            Claim(
                f"transition_keys_{method}",
                f"Beyond the paper: {method.replace('_', ' ')} with transition keys localizes at slip 0.1 in "
                "most runs; with pair keys it does not.",
                f"argmax right at step {steps:,}: transition {fmt(rate['transition'])}, pair {fmt(rate['pair'])}.",
                result,
                reason,
            )
        )
    return rows


def plot(nc_path, out_dir=None) -> Path:
    """Draw the figure from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    ds = load_result(nc_path)
    fig = Figure(figsize=(11, 4.5), layout="constrained")
    axes = fig.subplots(1, len(SHOWN_METHODS), sharey=True)
    steps = ds.step.values
    for ax, method in zip(axes, SHOWN_METHODS):
        for reward_key in REWARD_KEYS:
            q = ds.p_true_quartiles.sel({"reward_key": reward_key, "method": method}).values
            ax.fill_between(steps, q[0], q[2], alpha=0.25)
            ax.plot(steps, q[1], label=f"{reward_key}-keyed")
        ax.set(
            title=f"{method.replace('_', ' ')}: P(true task), median and IQR",
            xlabel="world steps",
            ylim=(-0.02, 1.02),
        )
        ax.legend()
    fig.suptitle(f"Pair against transition keys, random exploration, slip {SLIP:g}")
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig_transition_keys --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
