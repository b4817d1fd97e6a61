"""The pathological two-goal case: BTLT first converges to the wrong task until the far goal is sampled.

The paper (Results): "In some pathological cases (for example if we placed
two goals in the world, one where a goal was in one of the tasks in the
library, and another, far out of the way in a corner) BTLT can initially
converge to the wrong solution. However, if the second goal was
sufficiently sampled the agent would realize that the task was novel."

The library is the single-goal suite (the base tasks, learned in the world
that has the far corner as an inactive goal cell); the target is base task
``t`` plus a non-absorbing far goal (:func:`~btlt_ppl.envs.suites.two_goal_suite`).
Random exploration. We follow P(base task t), the far-goal entries and the
novelty flag.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np
from matplotlib.figure import Figure
from tqdm.auto import tqdm

from btlt_ppl.envs.suites import single_goal_suite, two_goal_suite
from btlt_ppl.learning.library import build_library
from btlt_ppl.learning.rollout import run_localization
from btlt_ppl.validation.results import load_result, result_settings

from . import common
from .common import Claim, fmt, spread, verdict
from .fig3_random_exploration import PROFILES, SLIP

NAME = "fig_two_goal"


def _libraries(size: dict, seed: int):
    """Per target, its two-goal target and a library of the base tasks in that target's world.

    Targets whose far goal lands in the same corner share one world, hence one library.
    """
    base = single_goal_suite(size["num_tasks"], SLIP, seed, size["width"], size["height"])
    libraries = {}
    for t in range(size["num_targets"]):
        suite = two_goal_suite(base, t)
        if suite.world not in libraries:
            params = jax.tree.map(lambda x: x[: base.num_tasks], suite.params)
            libraries[suite.world] = build_library(
                params, suite.world, size["samples_per_pair"], key=jax.random.key(seed), names=base.names
            )
        yield t, suite, libraries[suite.world]


def compute(profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides) -> Path:
    """Run every two-goal target and save the summaries as ``out_dir/fig_two_goal.nc``."""
    size = common.sizes(PROFILES, profile, overrides)
    steps = size["num_steps"]
    p_base, far, novel = [], [], []
    for t, suite, library in tqdm(list(_libraries(size, seed)), desc="targets", disable=not progress, leave=False):
        runs = run_localization(
            library, None, suite.task(-1), steps, size["num_seeds"], methods=("btlt",),
            key=jax.random.fold_in(jax.random.key(seed), t),
        )
        p_base.append(runs.btlt.values[..., t])
        far.append(common.cell_entries(suite.world, runs.pair.values, suite.world.goals[-1]))
        novel.append(runs.novel.values)
    p_base, far, novel = (np.concatenate(x) for x in (p_base, far, novel))
    run = np.arange(len(p_base))
    first_far = np.where(far.any(1), np.argmax(far, 1), steps)
    before = np.arange(steps) < first_far[:, None]
    after = ~before
    flag_after = novel & after
    first_flag = np.where(flag_after.any(1), np.argmax(flag_after, 1), steps - 1)
    representative = int(np.argsort(first_far, kind="stable")[(len(run) - 1) // 2])
    data = {
        "p_base_quartiles": (("quantile", "step"), common.quartiles(p_base)),
        "flagged_fraction": (("step",), novel.mean(0)),
        "max_p_base_before_far": (("run",), np.max(np.where(before, p_base, 0.0), 1)),
        "first_far_step": (("run",), first_far + 1),
        "flag_before_far": (("run",), np.any(novel & before, 1)),
        "flagged_at_end": (("run",), novel[:, -1]),
        "far_entries_to_flag": (("run",), np.cumsum(far, 1)[run, first_flag]),
        "ever_flagged_after_far": (("run",), flag_after.any(1)),
        "representative_p_base": (("step",), p_base[representative]),
        "representative_novel": (("step",), novel[representative]),
        "representative_far": (("step",), far[representative]),
    }
    coords = {"quantile": list(common.QUANTILES), "step": np.arange(1, steps + 1), "run": run}
    settings = dict(profile=profile, seed=seed, slip=SLIP, policy="random", **size)
    return common.finish(NAME, data, coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """The paper's two-goal claim, measured on ``ds``."""
    steps = result_settings(ds)["num_steps"]
    wrong = (ds.max_p_base_before_far.values >= common.LOCALIZED).mean()
    visited = ds.first_far_step.values <= steps
    realised = ds.flagged_at_end.values[visited].mean() if visited.any() else 0.0
    entries = ds.far_entries_to_flag.values[ds.ever_flagged_after_far.values]
    return [
        Claim(
            "two_goal_wrong_then_novel",
            "With a second goal far out of the way in a corner, BTLT can initially converge to the wrong "
            "solution. However, if the second goal was sufficiently sampled the agent would realize that "
            "the task was novel.",
            f"P(base task) ≥ {common.LOCALIZED} before the far goal's first entry in {fmt(wrong)} of runs; "
            f"first far-goal entry {spread(ds.first_far_step.values, steps)}; of the runs that entered it, "
            f"{fmt(realised)} are flagged novel at step {steps:,}; far-goal entries until the flag "
            f"{spread(entries) if entries.size else 'n/a (never flagged)'}; flagged before any far entry in "
            f"{fmt(ds.flag_before_far.values.mean())} of runs.",
            verdict(wrong >= 0.5 and realised >= 0.9, wrong >= 0.5 or realised >= 0.9),
            ""
            if wrong >= 0.5 and realised >= 0.9
            else f"wrong convergence in {fmt(wrong)} of runs, novelty realised in {fmt(realised)} "
            "(reproduces: ≥ 0.5 and ≥ 0.9)",
        )
    ]


def plot(nc_path, out_dir=None) -> Path:
    """Draw the figure from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    ds = load_result(nc_path)
    steps = ds.step.values
    fig = Figure(figsize=(12, 4.5), layout="constrained")
    ax_run, ax_band = fig.subplots(1, 2)
    ax_run.plot(steps, ds.representative_p_base, label="P(base task)")
    ax_run.plot(steps, ds.representative_novel.astype(float), label="novelty flag", lw=0.8)
    for s in steps[ds.representative_far.values]:
        ax_run.axvline(s, color="red", lw=0.5, alpha=0.6)
    ax_run.set(title="one run (median first far entry); red: far-goal entries", xlabel="world steps", ylim=(-0.02, 1.05))
    ax_run.legend()
    q = ds.p_base_quartiles.values
    ax_band.fill_between(steps, q[0], q[2], alpha=0.25)
    ax_band.plot(steps, q[1], label="P(base task), median and IQR")
    ax_band.plot(steps, ds.flagged_fraction, label="fraction flagged novel")
    ax_band.set(title=f"over {ds.sizes['run']} runs", xlabel="world steps", ylim=(-0.02, 1.05))
    ax_band.legend()
    fig.suptitle("Two goals: a library goal plus a far corner goal")
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig_two_goal --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
