r"""Which number BTLT scores: the sample mean (the default) against the paper's posterior mean.

The paper writes BTLT's likelihood as the Student-t of the target's expected
mean :math:`E[M_k]`, the posterior mean under a target prior, with the
sample-mean scale :math:`\sqrt{\beta_i/(\alpha_i n_k)}`. That law is the
sampling law of the *sample mean* :math:`\bar r_k`; the posterior mean is
pulled toward the prior mean, which the law does not include (SPEC section
3). The figure measures both readings on the same runs: random exploration of
every four-corner target, recorded once per setting and replayed through both
localizers (``statistic="sample_mean"`` and ``"posterior_mean"``, the
across-library prior with its moment-matched pseudo-count), at slip 0 with pair
keys (normal rewards), at slip 0.01 with pair keys (the paper's setting) and
at slip 0.01 with transition keys. Beside them, the one-reward counterexample
on the single-goal suite: a reward of 0 on the move into task :math:`j`'s goal,
where every other task predicts exactly 0, is evidence against :math:`j`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np
from matplotlib.figure import Figure

from btlt_ppl.envs.keys import key_index
from btlt_ppl.inference import STATISTICS
from btlt_ppl.learning.rollout import make_localizer, replay
from btlt_ppl.validation.libraries import four_corner_library, single_goal_library
from btlt_ppl.validation.results import load_result, result_settings

from . import common
from .common import Claim, fmt, spread, verdict

NAME = "fig_statistic"
#: (slip, reward key) of each setting.
SETTINGS = ((0.0, "pair"), (0.01, "pair"), (0.01, "transition"))
PROFILES = {
    "tiny": dict(num_steps=400, num_seeds=2, num_targets=4, num_tasks=4, width=5, height=5, samples_per_pair=500),
    "quick": dict(num_steps=6_000, num_seeds=4, num_targets=14, num_tasks=14, width=10, height=10, samples_per_pair=10_000),
    "paper": dict(num_steps=10_000, num_seeds=10, num_targets=14, num_tasks=14, width=10, height=10, samples_per_pair=10_000),
}
#: "Right in almost every run": the audit's bar for normal rewards.
ALMOST_EVERY = 0.97


def _library_kwargs(size: dict, seed: int) -> dict:
    return dict(seed=seed, **{k: size[k] for k in ("num_tasks", "samples_per_pair", "width", "height")})


def _goal_entry(library, task: int) -> int:
    """The flat pair into ``task``'s goal where every other task's mean reward is 0 (-1 if none)."""
    theta = np.asarray(library.posterior.theta).reshape(library.num_tasks, -1)
    others = np.delete(theta, task, axis=0)
    candidates = np.where(np.abs(others).max(axis=0) < 1e-3, theta[task], -np.inf)
    return int(np.argmax(candidates)) if np.isfinite(candidates.max()) else -1


def _one_reward_evidence(library) -> np.ndarray:
    """``[statistic, task]``: P(T_j) after one reward of 0 on the move into task j's goal."""
    out = np.full((len(STATISTICS), library.num_tasks), np.nan)
    for s, statistic in enumerate(STATISTICS):
        localizer = make_localizer(library, statistic=statistic)
        for task in range(library.num_tasks):
            pair = _goal_entry(library, task)
            if pair >= 0:
                state = localizer.update(localizer.init(), pair, 0.0)
                out[s, task] = float(localizer.posterior(state)[task])
    return out


def compute(profile: str = "quick", seed: int = 0, out_dir=Path("figures"), progress: bool = False, **overrides) -> Path:
    """Record the runs of every setting, replay them under both statistics, save ``out_dir/fig_statistic.nc``."""
    size = common.sizes(PROFILES, profile, overrides)
    correct, p_true, localization = [], [], []
    for i, (slip, reward_key) in enumerate(SETTINGS):
        pair_library = four_corner_library(slip=slip, **_library_kwargs(size, seed))
        library = four_corner_library(slip=slip, reward_key=reward_key, **_library_kwargs(size, seed))
        runs = common.localization_runs(
            pair_library,
            range(size["num_targets"]),
            size["num_seeds"],
            size["num_steps"],
            "random",
            jax.random.fold_in(jax.random.key(seed), i),
            progress,
            methods=("btlt",),
        )
        target = runs.run_target.values
        keys = key_index(library.world, reward_key, runs.pair.values, runs.outcome.values)
        per_statistic = []
        for statistic in STATISTICS:
            localizer = make_localizer(library, statistic=statistic)
            per_statistic.append(np.asarray(jax.vmap(replay, in_axes=(None, 0, 0))(localizer, keys, runs.reward.values).probs_btlt))
        probs = np.stack(per_statistic)  # statistic, run, step, task
        p = np.take_along_axis(probs, target[None, :, None, None], axis=-1)[..., 0]
        correct.append(probs[:, :, -1].argmax(-1) == target)
        p_true.append(p[:, :, -1])
        localization.append(common.settle_step(p >= common.LOCALIZED))
    single = single_goal_library(slip=0.01, **_library_kwargs(size, seed))
    data = {
        "final_correct": (("setting", "statistic", "run"), np.stack(correct)),
        "final_p_true": (("setting", "statistic", "run"), np.stack(p_true)),
        "localization_step": (("setting", "statistic", "run"), np.stack(localization)),
        "one_reward_p_task": (("statistic", "task"), _one_reward_evidence(single)),
    }
    coords = {
        "setting": [f"slip {s:g}, {k} keys" for s, k in SETTINGS],
        "statistic": list(STATISTICS),
        "run": np.arange(size["num_targets"] * size["num_seeds"]),
        "task": np.arange(single.num_tasks),
    }
    settings = dict(profile=profile, seed=seed, policy="random", prior_tau="moment", **size)
    return common.finish(NAME, data, coords, settings, claims, out_dir)


def claims(ds) -> list[Claim]:
    """The paper's BTLT read literally, measured beside the default on ``ds``."""
    steps = result_settings(ds)["num_steps"]
    rate = ds.final_correct.mean("run")
    rows = []
    for setting in ds.setting.values:
        literal = float(rate.sel(setting=setting, statistic="posterior_mean"))
        default = float(rate.sel(setting=setting, statistic="sample_mean"))
        loc = {s: ds.localization_step.sel(setting=setting, statistic=s).values for s in STATISTICS}
        rows.append((setting, literal, default, loc))
    normal = [r for r in rows if r[0] != "slip 0.01, pair keys"]
    literal_ok = all(r[1] >= ALMOST_EVERY for r in normal)
    default_ok = all(r[2] >= ALMOST_EVERY for r in normal)
    measured = "; ".join(
        f"{setting}: right at the end in {fmt(literal)} of runs scoring E[M_k], {fmt(default)} scoring the "
        f"sample mean; localization step {spread(loc['posterior_mean'], steps)} vs {spread(loc['sample_mean'], steps)}"
        for setting, literal, default, loc in rows
    )
    one = ds.one_reward_p_task
    wrong = float(np.nanmean(one.sel(statistic="posterior_mean").values > 0.5))
    right = float(np.nanmean(one.sel(statistic="sample_mean").values < 1e-3))
    return [
        Claim(
            "btlt_as_written_localizes",
            "BTLT (as written): the target's expected mean E[M_k] of every visited pair is scored under each "
            "library task's Student-t with variance E[S_i^2]/n_k; the true task becomes the most probable.",
            measured + ".",
            verdict(literal_ok, default_ok),
            ""
            if literal_ok
            else "scoring the prior-shrunk E[M_k] with the sample-mean law misses the shrinkage; scoring the "
            "sample mean, as the law is derived for, localizes in almost every run where rewards are normal",
        ),
        Claim(
            "btlt_evidence_direction",
            "A reward a task cannot produce is evidence against that task (implicit in the likelihood).",
            f"single-goal suite, one reward of 0 on the move into task j's goal (every other task predicts "
            f"exactly 0): scoring E[M_k], P(T_j) > 0.5 for {fmt(wrong)} of the tasks; scoring the sample mean, "
            f"P(T_j) < 0.001 for {fmt(right)}.",
            verdict(wrong == 0, right == 1),
            "" if wrong == 0 else "the shrunk E[M_k] is pulled off 0 toward the library average, which only "
            "task j's wide goal law allows, so the reward points the wrong way",
        ),
    ]


def plot(nc_path, out_dir=None) -> Path:
    """Draw the figure from the saved result; the PNG goes beside it unless ``out_dir`` is given."""
    nc_path = Path(nc_path)
    ds = load_result(nc_path)
    fig = Figure(figsize=(14, 4.8), layout="constrained")
    ax_rate, ax_loc, ax_one = fig.subplots(1, 3)
    x = np.arange(ds.sizes["setting"])
    ticks = [str(s).replace(", ", "\n") for s in ds.setting.values]
    width = 0.38
    labels = {"sample_mean": "sample mean (default)", "posterior_mean": "E[M_k] (paper, literal)"}
    for j, (statistic, color) in enumerate(zip(STATISTICS, ("C0", "C1"))):
        ax_rate.bar(
            x + (j - 0.5) * width, ds.final_correct.sel(statistic=statistic).mean("run"), width,
            color=color, label=labels[statistic],
        )
        box = ax_loc.boxplot(
            list(ds.localization_step.sel(statistic=statistic).values), positions=x + (j - 0.5) * width,
            widths=width * 0.9, manage_ticks=False, patch_artist=True,
        )
        for patch in box["boxes"]:
            patch.set(facecolor=color, alpha=0.5)
    ax_rate.set_xticks(x, ticks)
    ax_rate.set(ylabel="fraction of runs right at the end", ylim=(0, 1.05), title="final argmax")
    ax_rate.legend(fontsize="small", loc="lower left")
    ax_loc.set_xticks(x, ticks)
    ax_loc.set(yscale="log", ylabel="world steps", title="step from which P(true) ≥ 0.95\n(a run that never gets there: its length + 1)")
    for statistic, marker, color in zip(STATISTICS, ("o", "x"), ("C0", "C1")):
        ax_one.plot(ds.task.values, ds.one_reward_p_task.sel(statistic=statistic), marker, color=color, label=labels[statistic])
    ax_one.set(yscale="log", xlabel="task j", ylabel="P(T_j)",
               title="after one reward of 0 on the move into j's goal\n(every other task predicts exactly 0)")
    ax_one.legend(fontsize="small", loc="center right")
    fig.suptitle("BTLT's statistic: the sample mean against the prior-shrunk posterior mean (four-corner suite, random exploration)")
    return common.save_figure(fig, out_dir or nc_path.parent, NAME)


def main(args=None):
    """Command line: ``python -m btlt_ppl.paper_figures.fig_statistic --profile paper``."""
    return common.main(sys.modules[__name__], args)


if __name__ == "__main__":
    main()
