"""Learning curves on novel tasks: Q-learning from scratch vs transfer from library tasks (beyond the paper).

The paper's future work: "Once the agent has determined that its current
situation does not match any task in its library, it should then find the
most similar task in its library, and apply transfer, thus automating this
part of the process." The experiment is :mod:`btlt_ppl.validation.transfer`'s
(near and far novel targets made from four-corner tasks; scratch, automatic
transfer, and the oracle nearest and farthest sources), run here with the
figure's step and seed counts; its result is saved as it comes and plotted
by the suite's own plot.
"""

from __future__ import annotations

import sys
from pathlib import Path

from btlt_ppl.validation import transfer
from btlt_ppl.validation.results import load_result, result_settings

from . import common
from .common import Claim, fmt, verdict

NAME = "fig_transfer"
#: ``num_steps`` is the Q-learning steps after localization (the suite's ``num_learn_steps``).
PROFILES = {
    p: {"num_steps": transfer.SIZES[p]["num_learn_steps"], "num_seeds": transfer.SIZES[p]["num_seeds"]}
    for p in common.PROFILE_NAMES
}


def compute(
    profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides
) -> Path:
    """Run the transfer experiment and save its learning curves and margins as ``out_dir/fig_transfer.nc``."""
    size = common.sizes(PROFILES, profile, overrides)
    result = transfer.run(
        profile, seed, progress, num_learn_steps=size["num_steps"], num_seeds=size["num_seeds"]
    )
    data = {k: v for k, v in result.data_vars.items() if k != "check_passed"}
    coords = {k: v for k, v in result.coords.items() if k != "check"}
    settings = dict(result_settings(result), profile=profile, seed=seed, **size)
    return common.finish(NAME, data, coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """The future-work claim that transfer from the most similar library task helps, measured on ``ds``."""
    m, se = ds.margin_over_scratch, ds.margin_se

    def beats(kind, agent, sign=1):
        return bool(
            sign * m.sel(kind=kind, agent=agent) - transfer.MARGIN_SE * se.sel(kind=kind, agent=agent) > 0
        )

    near_auto, near_oracle = beats("near", "auto"), beats("near", "nearest")
    far_loses = beats("far", "farthest", sign=-1)
    far_below = bool(m.sel(kind="far", agent="farthest") < 0)
    show = lambda kind, agent: (
        f"{fmt(float(m.sel(kind=kind, agent=agent)))} ± {fmt(float(se.sel(kind=kind, agent=agent)))}"
    )
    return [
        Claim(
            "transfer_near_novel_tasks",
            "Future work: once the task is found not to be in the library, find the most similar library "
            "task and apply transfer, automating the process.",
            f"near novel tasks, mean reward per step over scratch: automatic {show('near', 'auto')}, "
            f"oracle nearest {show('near', 'nearest')} (± 1 SE over {ds.sizes['target'] * ds.sizes['seed']} runs).",
            verdict(near_auto, near_oracle),
            "" if near_auto else f"automatic transfer is not {transfer.MARGIN_SE:g} SE above scratch",
        ),
        Claim(
            "transfer_far_novel_tasks",
            "Transfer from tasks with a low similarity can be detrimental [11].",
            f"far novel tasks: automatic {show('far', 'auto')}, oracle farthest {show('far', 'farthest')} over scratch.",
            verdict(far_loses, far_below),
            "" if far_loses else f"the farthest source is not {transfer.MARGIN_SE:g} SE below scratch",
        ),
    ]


def plot(nc_path, out_dir=None) -> Path:
    """Draw the learning curves from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    fig = transfer.plot(load_result(nc_path))["learning_curves"]
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig_transfer --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
