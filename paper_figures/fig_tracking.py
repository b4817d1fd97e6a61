r"""P(task) against world steps while the target switches tasks unannounced, the true task path beneath.

Beyond the paper, which assumes that the agent knows when a new task begins.
One run in a slip-0.1 four-corner world whose target follows a fixed path of
segments (library tasks, one novel task, back to the library), each
``segment_steps`` long; the agent follows library greedy policies
(:func:`~btlt_ppl.validation.tracking.switching_rollout`), transition keys.
The tracking filter (:class:`~btlt_ppl.inference.tracking.Tracker`, novel
runs kept) gives the filtered :math:`P(T_t \mid r_{1:t})` online and the
smoothed :math:`P(T_t \mid r_{1:T})` offline.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

from btlt_ppl.envs.keys import key_index
from btlt_ppl.envs.suites import four_corner_suite
from btlt_ppl.inference.normal_gamma import NormalGamma
from btlt_ppl.inference.tracking import Tracker, forward
from btlt_ppl.inference.tracking_offline import smooth
from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.results import load_result
from btlt_ppl.validation.tracking import NUM_RUNS, switching_rollout

from . import common
from .common import Claim, fmt, verdict

NAME = "fig_tracking"
SLIP = 0.1
#: The filter's switch probability: about one switch per segment.
SWITCH_PROB = 1e-3
PROFILES = {
    "tiny": {"segment_steps": 300, "num_tasks": 4, "width": 5, "height": 5, "samples_per_pair": 500},
    "quick": dict(segment_steps=1500, **common.LIBRARY),
    "paper": dict(segment_steps=3000, **common.LIBRARY),
}


def _path(num_tasks: int) -> list[int]:
    """The segments' tasks: three library tasks, the novel task (label ``n``), two library tasks."""
    return [0, num_tasks - 1, 1, num_tasks, 2, 0]


def compute(
    profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides
) -> Path:
    """Run the target along its path, filter and smooth, save ``out_dir/fig_tracking.nc``."""
    overrides = {k: v for k, v in overrides.items() if k in PROFILES[profile]}
    size = common.sizes(PROFILES, profile, overrides)
    n = size["num_tasks"]
    library = four_corner_library(slip=SLIP, num_tasks=n, samples_per_pair=size["samples_per_pair"],
                                  width=size["width"], height=size["height"], seed=seed, reward_key="transition")
    novel = four_corner_suite(1, SLIP, key=jax.random.fold_in(jax.random.key(seed), 99),
                              width=size["width"], height=size["height"])
    params = jax.tree.map(lambda a, b: jnp.concatenate([jnp.asarray(a), jnp.asarray(b)]), library.tasks, novel.params)
    truth = np.repeat(_path(n), size["segment_steps"])
    pair, outcome, reward = switching_rollout(jax.random.key(seed), params, jnp.asarray(library.q_values),
                                              jnp.asarray(truth), library.world)
    keys = key_index(library.world, "transition", pair, outcome)
    tracker = Tracker.build(NormalGamma(*(jnp.asarray(x) for x in library.posterior)), SWITCH_PROB,
                            num_runs=NUM_RUNS)
    _, record = forward(tracker, keys, reward)
    lib, runs = np.exp(np.asarray(record.log_prob[:, :n])), np.exp(np.asarray(record.log_prob[:, n:]))
    filtered = np.concatenate([lib, runs.sum(1, keepdims=True)], 1)
    data = {
        "p_filtered": (("step", "task"), filtered),
        "p_smoothed": (("step", "task"), np.asarray(smooth(tracker, record))),
        "true_task": (("step",), truth),
    }
    coords = {"step": np.arange(1, truth.size + 1), "task": [*(f"T{i + 1}" for i in range(n)), "novel"]}
    settings = dict(profile=profile, seed=seed, slip=SLIP, switch_prob=SWITCH_PROB, num_runs=NUM_RUNS, **size)
    return common.finish(NAME, data, coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """The filter's argmax reaches each segment's task before the segment ends, and holds most of its steps."""
    truth = ds.true_task.values
    best = ds.p_filtered.values.argmax(1)
    starts = np.flatnonzero(np.r_[True, np.diff(truth) != 0])
    ends = np.r_[starts[1:], truth.size]
    reached = [bool((best[a:b] == truth[a]).any()) for a, b in zip(starts, ends)]
    accuracy = float(np.mean(best == truth))
    result = verdict(all(reached) and accuracy > 0.8, all(reached))
    reason = "" if result == "yes" else (
        f"step accuracy only {fmt(accuracy)}" if all(reached) else f"{reached.count(False)} segment(s) never found")
    return [Claim(
        "tracking_follows_every_switch",
        "Beyond the paper: the tracking filter follows a target that switches between library tasks and into "
        "and out of a novel task without warning.",
        f"argmax reaches the task of {sum(reached)} of {len(reached)} segments; right at {fmt(accuracy)} of steps.",
        result,
        reason,
    )]


def plot(nc_path, out_dir=None) -> Path:
    """Draw the figure from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    ds = load_result(nc_path)
    fig = Figure(figsize=(11, 6.5), layout="constrained")
    ax_f, ax_s, ax_t = fig.subplots(3, 1, sharex=True, height_ratios=[3, 3, 1])
    steps, labels = ds.step.values, [str(t) for t in ds.task.values]
    for ax, var, title in ((ax_f, "p_filtered", "filtered P(task | rewards so far), online"),
                           (ax_s, "p_smoothed", "smoothed P(task | all rewards), offline")):
        probs = ds[var].values
        for j, label in enumerate(labels):
            ax.plot(steps, probs[:, j], lw=1.2 if label == "novel" else 0.9,
                    ls="--" if label == "novel" else "-", label=label)
        ax.set(ylabel="probability", ylim=(-0.02, 1.02), title=title)
    ax_f.legend(ncol=min(len(labels), 8), fontsize="small", loc="upper right")
    ax_t.step(steps, ds.true_task.values, where="post", color="black")
    ax_t.set(yticks=range(len(labels)), yticklabels=labels, xlabel="world steps", title="true task")
    ax_t.tick_params(axis="y", labelsize="x-small")
    fig.suptitle(f"Tracking a task that changes without warning, slip {ds.attrs.get('slip', SLIP)}")
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig_tracking --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
