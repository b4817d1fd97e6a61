"""A novel task recognised after few unexpected rewards; the confidence and minimum-sample settings.

The paper (Results): "When the goal was not in the library, the agent would
recognize this fact with very few examples of an unexpected reward, as long
as the confidence intervals were set correctly. We noticed that the results
were very sensitive to this parameter. ... to avoid mistakenly rejecting the
hypothesis that the task is in the library, results from state-action pairs
with too few samples (in our case approximately less than or equal to 6)
should be ignored." And MSE "had no mechanism for determining when to reject".

Leave-one-out on the four-corner suite: the target is left out of the
library (novel case), and, with the same keys and hence the same actions and
rewards, kept in it (in-library case, where any flag is a false rejection).
Random exploration; the recorded rewards are replayed through localizers
that differ only in the confidence :math:`c` and the minimum sample count,
``vmap``-ped over those settings. An "unexpected reward" is a goal reward
(the tasks differ only there): we count goal entries before the first flag.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure
from tqdm.auto import tqdm

from btlt_ppl.inference import Localizer
from btlt_ppl.learning.rollout import make_localizer, replay, run_localization
from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.results import load_result, result_settings

from . import common
from .common import Claim, fmt, spread, verdict
from .fig3_random_exploration import PROFILES, SLIP

NAME = "fig_novelty"
CASES = ("novel", "in_library")
CONFIDENCES = (0.9, 0.95, 0.99, 0.999)
MIN_SAMPLES = (1, 7)
#: The paper's settings.
DEFAULT = {"confidence": 0.95, "min_samples": 7}
FEW_REWARDS = 10


def _sweep(library) -> Localizer:
    """One localizer per (confidence, min_samples), stacked on a leading axis for ``vmap``."""
    localizers = [
        make_localizer(library, confidence=c, novelty_min_samples=m) for c in CONFIDENCES for m in MIN_SAMPLES
    ]
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *localizers)


def compute(profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides) -> Path:
    """Run both cases, replay every setting and save as ``out_dir/fig_novelty.nc``."""
    size = common.sizes(PROFILES, profile, overrides)
    library = four_corner_library(
        slip=SLIP, seed=seed, **{k: size[k] for k in ("num_tasks", "samples_per_pair", "width", "height")}
    )
    steps, seeds = size["num_steps"], size["num_seeds"]
    replay_all = jax.vmap(jax.vmap(replay, in_axes=(None, 0, 0)), in_axes=(0, None, None))
    flags = {case: [] for case in CASES}
    entries = []
    for t in tqdm(range(size["num_targets"]), desc="targets", disable=not progress, leave=False):
        key = jax.random.fold_in(jax.random.key(seed), t)
        others = library.subset([i for i in range(library.num_tasks) if i != t])
        for case, lib, target in (("novel", others, library.task(t)), ("in_library", library, t)):
            runs = run_localization(lib, None, target, steps, seeds, methods=("btlt",), key=key)
            rec = replay_all(_sweep(lib), runs.pair.values, runs.reward.values)
            flags[case].append(np.asarray(rec.novel))
        entries.append(np.cumsum(runs.done.values, axis=1))
    shape = (len(CASES), len(CONFIDENCES), len(MIN_SAMPLES), -1, steps)
    novel = np.stack([np.concatenate(flags[c], axis=1) for c in CASES]).reshape(shape)
    entries = np.concatenate(entries)
    ever = novel.any(-1)
    first = np.where(ever, np.argmax(novel, -1), steps - 1)
    data = {
        "flagged_fraction": (("case", "confidence", "min_samples", "step"), novel.mean(3).astype(np.float32)),
        "ever_flagged": (("case", "confidence", "min_samples", "run"), ever),
        "flagged_at_end": (("case", "confidence", "min_samples", "run"), novel[..., -1]),
        "first_flag_step": (("case", "confidence", "min_samples", "run"), np.where(ever, first + 1, steps + 1)),
        "entries_before_flag": (("case", "confidence", "min_samples", "run"), entries[np.arange(entries.shape[0]), first]),
    }
    coords = {
        "case": list(CASES),
        "confidence": list(CONFIDENCES),
        "min_samples": list(MIN_SAMPLES),
        "step": np.arange(1, steps + 1),
        "run": np.arange(entries.shape[0]),
    }
    settings = dict(profile=profile, seed=seed, slip=SLIP, policy="random", **size)
    return common.finish(NAME, data, coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """The paper's novelty claims, measured on ``ds``."""
    steps = result_settings(ds)["num_steps"]
    paper = ds.sel(DEFAULT)
    novel = paper.sel(case="novel")
    detected = novel.flagged_at_end.values.mean()
    delay = novel.entries_before_flag.values[novel.ever_flagged.values]
    few = detected >= 0.9 and delay.size and np.median(delay) <= FEW_REWARDS
    false = ds.ever_flagged.sel(case="in_library").mean("run")
    by_c = false.sel(min_samples=7).values
    delays = [
        np.median(v[f]) if f.any() else np.inf
        for v, f in zip(
            ds.entries_before_flag.sel(case="novel", min_samples=7).values,
            ds.ever_flagged.sel(case="novel", min_samples=7).values,
        )
    ]
    finite = [d for d in delays if np.isfinite(d)]
    # Sensitive: false rejections move by 0.3, detection needs twice the rewards, or happens at some c only.
    sensitive = (
        by_c.max() - by_c.min() >= 0.3
        or 0 < len(finite) < len(delays)
        or (len(finite) > 1 and max(finite) >= 2 * max(min(finite), 1))
    )
    m1, m7 = (float(false.sel(confidence=0.95, min_samples=m)) for m in MIN_SAMPLES)
    helps = m1 > 0 and m7 <= 0.5 * m1
    cs = ", ".join(f"{c:g}" for c in CONFIDENCES)
    return [
        Claim(
            "novelty_few_unexpected_rewards",
            "When the goal was not in the library, the agent would recognize this fact with very few "
            "examples of an unexpected reward, as long as the confidence intervals were set correctly.",
            f"left-out target, c = 0.95, pairs with ≤ 6 samples ignored: flagged novel at step {steps:,} in "
            f"{fmt(detected)} of runs; goal rewards before the first flag "
            f"{spread(delay) if delay.size else 'n/a (never flagged)'}.",
            verdict(bool(few), detected >= 0.5),
            "" if few else f"flagged at the end in {fmt(detected)} of runs (few: ≤ {FEW_REWARDS} goal rewards, ≥ 0.9 flagged)",
        ),
        Claim(
            "novelty_sensitive_to_confidence",
            "We noticed that the results were very sensitive to this parameter (the confidence).",
            f"c = {cs}: false rejection of an in-library target (ever flagged in {steps:,} steps) "
            + ", ".join(fmt(v) for v in by_c)
            + "; median goal rewards before flagging a novel target "
            + ", ".join(fmt(v) if np.isfinite(v) else "never" for v in delays)
            + ".",
            verdict(bool(sensitive)),
            "" if sensitive else "false rejections and delays change little across c",
        ),
        Claim(
            "novelty_min_samples",
            "To avoid mistakenly rejecting the hypothesis that the task is in the library, results from "
            "state-action pairs with too few samples (≤ 6) should be ignored.",
            f"in-library target, c = 0.95: ever flagged novel in {fmt(m1)} of runs testing every pair, "
            f"{fmt(m7)} when pairs with ≤ 6 samples are ignored.",
            verdict(helps, m7 < m1),
            "" if helps else f"ignoring small pairs does not halve the false rejections ({fmt(m1)} → {fmt(m7)})",
        ),
        Claim(
            "mse_cannot_reject",
            "If the task was not in the library, [MSE] had no mechanism for determining when to reject the "
            "hypothesis that the current task was somewhere in the library.",
            f"MSE's argmin names a library task in every run by construction; BTLT's novelty test flags the "
            f"left-out target at step {steps:,} in {fmt(detected)} of runs.",
            verdict(True),
        ),
    ]


def plot(nc_path, out_dir=None) -> Path:
    """Draw the figure from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    ds = load_result(nc_path)
    fig = Figure(figsize=(15, 4.5), layout="constrained")
    axes = fig.subplots(1, 3)
    steps = ds.step.values
    for ax, case in zip(axes, CASES):
        for c in CONFIDENCES:
            for m, ls in zip(MIN_SAMPLES, (":", "-")):
                ax.plot(steps, ds.flagged_fraction.sel(case=case, confidence=c, min_samples=m),
                        ls=ls, label=f"c={c:g}, min {m}")
        ax.set(title=f"{case.replace('_', ' ')} target: fraction of runs flagged novel", xlabel="world steps",
               ylim=(-0.02, 1.02))
    axes[0].legend(fontsize=7)
    paper = ds.sel(DEFAULT).sel(case="novel")
    axes[2].hist(paper.entries_before_flag.values[paper.ever_flagged.values], bins=20)
    axes[2].set(title="novel target (c=0.95, min 7): goal rewards before the first flag", xlabel="goal rewards")
    fig.suptitle("Novelty: a task left out of the library")
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig_novelty --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
