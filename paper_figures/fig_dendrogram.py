"""BTLT-distance dendrograms: the four-corner library and the two-centre suite (beyond the paper).

The paper's future work: BTLT "could be modified ... to provide a distance
measure between various tasks in the library that could be used for task
clustering as in [5]". The distance is
:func:`~btlt_ppl.inference.similarity.task_distance` (evidence per visit), clustered by
average linkage (:func:`btlt_ppl.validation.similarity.library_tree`). The
four-corner library has no planted structure, so its tree shows which tasks
BTLT finds hard to tell apart; the two-centre suite of
:mod:`btlt_ppl.validation.similarity` has two planted clusters, which the top
split should recover exactly.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from btlt_ppl.validation import similarity
from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.results import load_result

from . import common
from .common import Claim, fmt, verdict
from .fig3_random_exploration import PROFILES as FIG3_PROFILES
from .fig3_random_exploration import SLIP

NAME = "fig_dendrogram"
_LIBRARY = ("num_tasks", "width", "height", "samples_per_pair")
PROFILES = {p: {k: FIG3_PROFILES[p][k] for k in _LIBRARY} for p in common.PROFILE_NAMES}


def compute(
    profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides
) -> Path:
    """Both libraries' BTLT distances and trees, saved as ``out_dir/fig_dendrogram.nc``."""
    size = common.sizes(PROFILES, profile, overrides)
    corners = four_corner_library(slip=SLIP, seed=seed, **size)
    fc_distance, fc_found, fc_tree = similarity.library_tree(corners, "btlt")
    two_sizes = similarity.SIZES[profile]
    library, labels, _, _ = similarity.two_centre_library(two_sizes, seed)
    tc_distance, tc_found, tc_tree = similarity.library_tree(library, "btlt")
    data = {
        "fc_distance": (("fc_task", "fc_task_b"), fc_distance),
        "fc_linkage": (("fc_merge", "linkage_column"), fc_tree),
        "fc_found_label": (("fc_task",), fc_found),
        "fc_goal_mean": (("fc_task", "goal"), np.asarray(corners.tasks.goal_mean)),
        "tc_distance": (("tc_task", "tc_task_b"), tc_distance),
        "tc_linkage": (("tc_merge", "linkage_column"), tc_tree),
        "tc_label": (("tc_task",), labels),
        "tc_found_label": (("tc_task",), tc_found),
        "tc_ari": ((), similarity.adjusted_rand_index(labels, tc_found)),
    }
    coords = {
        "fc_task": list(corners.names),
        "fc_task_b": list(corners.names),
        "fc_merge": np.arange(corners.num_tasks - 1),
        "tc_task": list(library.names),
        "tc_task_b": list(library.names),
        "tc_merge": np.arange(library.num_tasks - 1),
        "linkage_column": ["left", "right", "height", "size"],
        "goal": np.arange(corners.world.num_goals),
    }
    two_centre = {
        f"two_centre_{k}": two_sizes[k]
        for k in ("num_per_cluster", "separation", "spread", "samples_per_pair")
    }
    settings = dict(profile=profile, seed=seed, slip=SLIP, linkage=similarity.LINKAGE, **size, **two_centre)
    return common.finish(NAME, data, coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """The future-work claim that a BTLT distance supports task clustering, measured on ``ds``."""
    ari = float(ds.tc_ari)
    n = ds.sizes["tc_task"]
    return [
        Claim(
            "dendrogram_two_centres",
            "Future work: BTLT could provide a distance measure between tasks in the library that "
            "could be used for task clustering as in [5].",
            f"two-centre suite ({n} tasks): the BTLT-distance tree cut in two recovers the planted "
            f"centres with adjusted Rand index {fmt(ari)}.",
            verdict(ari >= similarity.RECOVERED_ARI, ari > 0.5),
            "" if ari >= similarity.RECOVERED_ARI else f"the top split mixes the centres (ARI {fmt(ari)})",
        )
    ]


def plot(nc_path, out_dir=None) -> Path:
    """Draw both dendrograms from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    ds = load_result(nc_path)
    fig = Figure(figsize=(13, 5), layout="constrained")
    ax_fc, ax_tc = fig.subplots(1, 2)
    # A four-corner task's best corner names it: the goal it is worth heading for.
    best = np.argmax(ds.fc_goal_mean.values, axis=1)
    names = [f"{t} (best {g})" for t, g in zip(ds.fc_task.values, best)]
    palette = ("tab:blue", "tab:orange", "tab:green", "tab:red")
    similarity.draw_dendrogram(ax_fc, ds.fc_linkage.values, names, [palette[g] for g in best])
    ax_fc.set(
        title="four-corner library (leaf colour: best corner)", ylabel="average linkage (nats per visit)"
    )
    similarity.draw_dendrogram(
        ax_tc,
        ds.tc_linkage.values,
        [str(t) for t in ds.tc_task.values],
        [palette[int(c)] for c in ds.tc_label.values],
    )
    ax_tc.set(
        title=f"two-centre suite (leaf colour: centre), ARI {float(ds.tc_ari):.2f}",
        ylabel="average linkage (nats per visit)",
    )
    fig.suptitle("Libraries clustered by the BTLT task distance")
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig_dendrogram --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
