"""Localization-step distributions per policy, and a trajectory coloured by information gain (issue 17).

Beyond the paper. Four-corner suite at slip 0.01, transition keys (whose laws
are exact under slip; pair keys mislead the gain there): random
exploration, task switching, the information-directed policies of
:mod:`btlt_ppl.learning.active` and the oracle localize every target; the
example trajectory is the planned policy's first run, each step coloured by the
expected information gain of the action taken under the posterior before it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from btlt_ppl.envs.grid import NUM_ACTIONS
from btlt_ppl.learning.active import action_gains, build_active_model
from btlt_ppl.learning.rollout import POLICIES
from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.results import load_result, result_settings

from . import common
from .common import Claim, fmt, spread, verdict

NAME = "fig_active"
SLIP = 0.01
REWARD_KEY = "transition"
EXAMPLE = "info_planned"
PROFILES = {
    "tiny": {"num_tasks": 4, "width": 4, "samples_per_pair": 1000, "num_targets": 2, "num_seeds": 2,
             "num_steps": 300, "example_steps": 100},
    "quick": {"num_tasks": 14, "width": 10, "samples_per_pair": 10_000, "num_targets": 14, "num_seeds": 2,
              "num_steps": 3000, "example_steps": 300},
    "paper": {"num_tasks": 14, "width": 10, "samples_per_pair": 10_000, "num_targets": 14, "num_seeds": 10,
              "num_steps": 10_000, "example_steps": 300},
}


def compute(profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides) -> Path:
    """Localize every target under every policy; save ``out_dir/fig_active.nc``."""
    size = common.sizes(PROFILES, profile, overrides)
    library = four_corner_library(
        slip=SLIP, num_tasks=size["num_tasks"], samples_per_pair=size["samples_per_pair"], seed=seed,
        width=size["width"], height=size["width"], reward_key=REWARD_KEY,
    )
    targets = range(size["num_targets"])
    loc, correct = [], []
    for p, policy in enumerate(POLICIES):
        runs = common.localization_runs(
            library, targets, size["num_seeds"], size["num_steps"], policy, jax.random.fold_in(jax.random.key(seed), p),
            progress, methods=("btlt", "generative"),
        )
        summary = common.localization_summary(runs)
        loc.append(summary["localization_step"][1])
        correct.append(runs.btlt.values[:, -1].argmax(-1) == runs.run_target.values)
        if policy == EXAMPLE:
            example = runs.isel(run=0, step=slice(0, size["example_steps"]))
    model = build_active_model(library)
    pair = example.pair.values
    before = np.concatenate([np.full((1, library.num_tasks), 1 / library.num_tasks), example.generative.values[:-1]])
    gains = jax.vmap(lambda probs, s: action_gains(model, probs, s))(jnp.asarray(before), jnp.asarray(pair // NUM_ACTIONS))
    gain = np.asarray(gains)[np.arange(len(pair)), pair % NUM_ACTIONS]
    x, y, _ = library.world.decode(jnp.asarray(pair // NUM_ACTIONS))
    data = {
        "localization_step": (("policy", "run"), np.asarray(loc)),
        "final_correct": (("policy", "run"), np.asarray(correct)),
        "example_x": (("example_step",), np.asarray(x)),
        "example_y": (("example_step",), np.asarray(y)),
        "example_gain": (("example_step",), gain),
        "example_p_true": (("example_step",), example.btlt.values[:, int(example.run_target)]),
    }
    coords = {"policy": list(POLICIES), "run": np.arange(len(loc[0])), "example_step": np.arange(1, len(pair) + 1)}
    settings = dict(profile=profile, seed=seed, slip=SLIP, reward_key=REWARD_KEY, **size)
    return common.finish(NAME, data, coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """Issue 17's target: the planned policy localizes in a third of task switching's steps, no less accurately."""
    steps = int(np.max(ds.localization_step.values))
    median = {p: float(np.median(ds.localization_step.sel(policy=p).values)) for p in ds.policy.values}
    acc = {p: float(ds.final_correct.sel(policy=p).values.mean()) for p in ds.policy.values}
    ratio = median["info_planned"] / median["task_switching"]
    ok = ratio <= 1 / 3 and acc["info_planned"] >= acc["task_switching"]
    reason = "" if ok else f"median ratio {fmt(ratio)}, accuracy {fmt(acc['info_planned'])} vs {fmt(acc['task_switching'])}"
    return [
        Claim(
            "active_planned_third_of_switching",
            "Beyond the paper: planning routes to the most informative keys localizes in at most a third of "
            "task switching's steps, with no lower final accuracy (four-corner suite, slip 0.01).",
            "; ".join(
                f"{p}: {spread(ds.localization_step.sel(policy=p).values, steps - 1)}, right {fmt(acc[p])}"
                for p in ds.policy.values
            ) + ".",
            verdict(ok, ratio < 1),
            reason,
        )
    ]


def plot(nc_path, out_dir=None) -> Path:
    """Draw the figure from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    ds = load_result(nc_path)
    fig = Figure(figsize=(12, 4.8), layout="constrained")
    left, right = fig.subplots(1, 2, width_ratios=(1.4, 1))
    left.boxplot([ds.localization_step.sel(policy=p).values for p in ds.policy.values], whis=(0, 100))
    left.set_xticks(range(1, ds.sizes["policy"] + 1), list(ds.policy.values), rotation=30, ha="right")
    left.set(yscale="log", ylabel="localization step (P(true) ≥ 0.95 to the end)",
             title=f"Four-corner suite, slip {SLIP:g}, {REWARD_KEY} keys, {ds.sizes['run']} runs per policy")
    rng = np.random.default_rng(0)
    x = ds.example_x.values + rng.uniform(-0.25, 0.25, ds.sizes["example_step"])
    y = ds.example_y.values + rng.uniform(-0.25, 0.25, ds.sizes["example_step"])
    right.plot(x, y, color="0.8", lw=0.6, zorder=1)
    dots = right.scatter(x, y, c=ds.example_gain.values, cmap="viridis", s=14, zorder=2)
    fig.colorbar(dots, ax=right, label="expected information gain of the action (nats)")
    width = int(result_settings(ds)["width"])
    right.set(xlim=(-0.6, width - 0.4), ylim=(-0.6, width - 0.4), aspect="equal", xlabel="x", ylabel="y",
              title=f"{EXAMPLE}: first {ds.sizes['example_step']} steps of one run")
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig_active --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
