r"""Confidence threshold and minimum samples of the novelty test (SPEC sections 3 and 6).

The paper's novelty test flags the target as new when some pair with
:math:`n_k \ge m` has :math:`|z| > \Phi^{-1}((1 + c)/2)` against BTLT's most
probable task; it found the results very sensitive to :math:`c` and that small
samples cause false rejections, and used :math:`c = 0.95`, :math:`m = 7`. Two
readings of :math:`z` run side by side along ``novelty_test``
(:data:`NOVELTY_TESTS`): ``z``, the default, compares each pair's sample mean
with the most probable task's mean against the sampling variance of the
target's mean, and ``z_posterior_mean``, the paper read literally, compares the
target's posterior mean under the target prior against
:math:`\mathrm{Var}[M_k] + \mathrm{Var}[M_g]` (the localizer's BTLT then scores
the posterior mean too). The suite sweeps :data:`CONFIDENCES` :math:`\times`
:data:`MIN_SAMPLES` on the four-corner suite (14 tasks, the shared thoroughly learned library of
:func:`~btlt_ppl.validation.libraries.four_corner_library`):

- **in the library** (target ``j mod 14`` of run ``j``, full library): the
  *false-novelty rate*, the fraction of runs flagged novel after each step
  (``false_novelty_rate``, over ``budget`` and ``curve_step``), and the
  fraction flagged at least once by then (``false_novelty_ever``);
- **held out** (the same run replayed through the library without its target,
  leave-one-out over the 14 tasks): the *detection rate*
  (``detection_rate``, ``detection_ever``) and the *detection delay*: the
  step of the first flag (``first_detection``, NaN if never) and the first step
  from which the run stays flagged to its end (``settled_detection``,
  ``num_steps + 1`` if it is not flagged at the end). ``median_detection_delay`` is the median of
  ``first_detection`` with never-flagged runs counted as :math:`+\infty` (so it
  is inf when more than half the runs are never flagged).

Every figure of merit is given side by side along ``reward_key`` for both
keyings of the statistics (:mod:`btlt_ppl.envs.keys`): by the pair
:math:`(s, a)`, the paper's, and by the observed transition :math:`(s, a, s')`,
given which every reward is normal or constant; transition-keyed, the novelty
test compares per-transition means.

Random exploration does not depend on the localizer, so each trajectory is
recorded once (one jitted, vmapped :func:`~btlt_ppl.slip.explore`) and
replayed (:func:`~btlt_ppl.learning.rollout.replay_novelty`: one localizer
update per step, with the novelty count of each of the 30 settings of
``critical_value`` and ``novelty_min_samples`` per statistic beside it; the
flags equal those of a replay per setting bit for bit), under each keying
(libraries learned from the same draws, keys from the recorded pairs and
outcomes), with the full library and with the one that
leaves out the runs' target (every leave-one-out library has 13 tasks, so one compiled function
serves them all). The novelty flags are reduced to the figures of merit inside
the jit. The runs are a :class:`~btlt_ppl.validation.sweeps.Sweep` over the target
task, in chunks of ``runs_per_chunk`` runs of one target, run in-process or on
a Dask cluster by ``runner`` (:class:`~btlt_ppl.validation.sweeps.SweepRunner`);
run :math:`j` has its own key, so the result does not depend on the chunking.

Checks: the flags of every run and step are non-increasing in :math:`c` and in
:math:`m` (an exact property: the argmax does not depend on either, a higher
:math:`c` raises the bar and a higher :math:`m` tests fewer pairs); the
multiplicity control: at :math:`c = 0.8, m = 1` nearly every library run is
falsely flagged, and the paper's claim that ignoring pairs with 6 or fewer
samples lowers false novelty (both pair-keyed); and that transition keys flag
fewer library runs over the grid. Whether the defaults detect held-out tasks
better than they falsely flag library ones is recorded in ``claim_holds``, not
gated: it is a finding about the paper's test, which the report and the README
state, not a property a correct implementation must have.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr
from jax.scipy.stats import norm
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from btlt_ppl.envs.keys import REWARD_KEYS, key_index
from btlt_ppl.learning.library import TaskLibrary
from btlt_ppl.learning.rollout import make_localizer, replay_novelty
from btlt_ppl.validation.kit import check_budgets, curve_steps, explore, settle_step, target_params
from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.results import make_result, result_settings
from btlt_ppl.validation.sizes import check_count as _check_count
from btlt_ppl.validation.sizes import resolve_sizes
from btlt_ppl.validation.slip import LIBRARY
from btlt_ppl.validation.sweeps import Sweep, SweepRunner, replication_keys

__all__ = [
    "CONFIDENCES",
    "MIN_SAMPLES",
    "NOVELTY_TESTS",
    "PAPER_DEFAULT",
    "SIZES",
    "TITLE",
    "describe",
    "plot",
    "run",
]

TITLE = "Novelty test: confidence threshold and minimum samples"

CONFIDENCES = (0.8, 0.9, 0.95, 0.99, 0.999)
MIN_SAMPLES = (1, 2, 4, 7, 10, 15)
#: The paper's settings, marked on every heat map.
PAPER_DEFAULT = {"confidence": 0.95, "min_samples": 7}
#: The paper's claim "a novel task is recognised": detected in at least this
#: fraction of held-out runs at the defaults and the final budget.
DETECTED_RATE = 0.8
#: At c = 0.8 and m = 1 each of the hundreds of visited pairs exceeds with
#: probability about 0.2 under H0, so (nearly) every library run must be
#: falsely flagged; 0.9 leaves room for a run that visits few pairs.
LOOSEST_FLAG_RATE = 0.9
#: Claims of the paper recorded in ``claim_holds`` (not gated): at the
#: defaults, held-out targets are flagged more often than library targets, and
#: in most runs.
CLAIMS = ("defaults_detect_more_than_they_falsely_flag", "defaults_detect_most_held_out_runs")

SIZES = {
    "tiny": {
        "slip": 0.01,
        "runs_per_task": 2,
        "runs_per_chunk": 2,
        "num_steps": 3000,
        "budgets": [500, 3000],
        "num_curve_points": 30,
    },
    # 4 runs per task: each run is replayed under both keyings, which doubles
    # the replay work of the 8 per task that the pair-keyed suite ran.
    "quick": {
        "slip": 0.01,
        "runs_per_task": 4,
        "runs_per_chunk": 4,
        "num_steps": 10_000,
        "budgets": [500, 1000, 2000, 5000, 10_000],
        "num_curve_points": 100,
    },
    "paper": {
        "slip": 0.01,
        "runs_per_task": 32,
        "runs_per_chunk": 8,
        "num_steps": 20_000,
        "budgets": [500, 1000, 2000, 5000, 10_000, 20_000],
        "num_curve_points": 200,
    },
}

_KEY_TAG = 7  # folded into the seed for the exploration keys


def _z_flags(localizer, pairs, rewards, statistic):
    """Novelty flags ``[confidence, min_samples, run, step]`` of the per-pair z-test on ``statistic``."""
    cv, nm = jnp.meshgrid(
        norm.ppf((1 + jnp.asarray(CONFIDENCES)) / 2), jnp.asarray(MIN_SAMPLES), indexing="ij"
    )

    settings = ({"critical_value": cv.ravel(), "novelty_min_samples": nm.ravel()},)
    base = localizer.replace(statistic=statistic)
    flags = jax.vmap(lambda p, r: replay_novelty(base, p, r, settings).flags[0], out_axes=1)(pairs, rewards)
    return flags.reshape(len(CONFIDENCES), len(MIN_SAMPLES), *flags.shape[1:])


#: Novelty tests, in the order of the ``novelty_test`` dimension: name ->
#: ``(localizer, pairs, rewards) -> flags[confidence, min_samples, run, step]``.
#: ``z`` compares each key's sample mean with the most probable task's mean,
#: against the sampling variance of the target's mean (the default,
#: :func:`~btlt_ppl.inference.novelty_test`);
#: ``z_posterior_mean`` is the paper read literally, the target's posterior
#: mean under the target prior against :math:`\mathrm{Var}[M_k] + \mathrm{Var}[M_g]`.
#: A new test (a multiplicity correction, a Bayesian novelty hypothesis) is
#: an added entry.
NOVELTY_TESTS = {
    "z": partial(_z_flags, statistic="sample_mean"),
    "z_posterior_mean": partial(_z_flags, statistic="posterior_mean"),
}


@partial(jax.jit, static_argnames=("world", "num_steps"))
def _trajectories(keys, params, localizer, world, num_steps):
    rec = explore(keys, params, localizer, world, num_steps)
    return rec.pair, rec.outcome, rec.reward


@partial(jax.jit, static_argnames="test")
def _flag_metrics(test, localizer, pairs, rewards, budget_index, curve_index):
    flags = NOVELTY_TESTS[test](localizer, pairs, rewards)
    ever = jax.lax.cummax(flags.astype(jnp.int8), axis=flags.ndim - 1).astype(bool)
    t = jnp.arange(flags.shape[-1])
    first = jnp.min(jnp.where(flags, t, flags.shape[-1]), axis=-1)
    return {
        "flagged_at": flags[..., budget_index],
        "ever_at": ever[..., budget_index],
        "curve": flags[..., curve_index],
        "first_flag": jnp.where(first < flags.shape[-1], first + 1.0, jnp.nan),
        "settled_flag": settle_step(flags),
        # Per run ([run]), so that chunks of runs concatenate.
        "monotone_in_confidence": jnp.all(flags[1:] <= flags[:-1], axis=(0, 1, 3)),
        "monotone_in_min_samples": jnp.all(flags[:, 1:] <= flags[:, :-1], axis=(0, 1, 3)),
    }


def _check_sizes(sizes: dict) -> dict:
    slip = float(sizes["slip"])
    if not 0 <= slip < 1:
        raise ValueError(f"slip must lie in [0, 1); got {sizes['slip']!r}")
    out = dict(sizes, slip=slip)
    for name in ("runs_per_task", "runs_per_chunk", "num_steps", "num_curve_points"):
        out[name] = _check_count(name, sizes[name])
    out["budgets"] = check_budgets(sizes["budgets"], out["num_steps"])
    return out


def _mean_false_novelty(ds: xr.Dataset, reward_key: str):
    """Mean false-novelty-ever rate of ``reward_key`` over every test and setting at the last budget."""
    return ds.false_novelty_ever.sel(reward_key=reward_key).isel(budget=-1).mean()


def _leave_one_out(library: TaskLibrary, task: int) -> TaskLibrary:
    return library.subset([i for i in range(library.num_tasks) if i != task])


def _metrics(localizer, pairs, rewards, budget_index, curve_index) -> dict:
    """Every novelty test's metrics, stacked along a leading ``novelty_test`` axis."""
    per_test = [
        jax.device_get(_flag_metrics(test, localizer, pairs, rewards, budget_index, curve_index))
        for test in NOVELTY_TESTS
    ]
    return {k: np.stack([m[k] for m in per_test]) for k in per_test[0]}


_GRID = ("reward_key", "novelty_test", "confidence", "min_samples")
#: Dimensions of the per-run metrics of :func:`_flag_metrics` in a chunk.
_METRIC_DIMS = {
    "flagged_at": _GRID + ("replication", "budget"),
    "ever_at": _GRID + ("replication", "budget"),
    "curve": _GRID + ("replication", "curve_step"),
    "first_flag": _GRID + ("replication",),
    "settled_flag": _GRID + ("replication",),
    "monotone_in_confidence": ("reward_key", "novelty_test", "replication"),
    "monotone_in_min_samples": ("reward_key", "novelty_test", "replication"),
}
_CASES = ("in_library", "held_out")


def _task_chunk(task, replications, seed, sizes) -> xr.Dataset:
    """Runs ``replications * 14 + task`` (target ``task``): metrics with the full and the leave-one-out library.

    The chunk function of the threshold :class:`~btlt_ppl.validation.sweeps.Sweep`:
    run :math:`j` explores with key ``fold_in(fold_in(key(seed), 7), j)``,
    once, and is replayed under every keying (:data:`~btlt_ppl.envs.keys.REWARD_KEYS`,
    libraries learned from the same draws). Variables ``<case>_<metric>`` for
    the cases ``in_library`` and ``held_out``.
    """
    libraries = [
        four_corner_library(slip=sizes["slip"], reward_key=k, **LIBRARY) for k in REWARD_KEYS
    ]
    world = libraries[0].world
    runs = jnp.asarray(replications) * libraries[0].num_tasks + task
    keys = replication_keys(jax.random.fold_in(jax.random.key(seed), _KEY_TAG), runs)
    params = target_params(libraries[0], np.full(runs.shape, task))
    pairs, outcomes, rewards = _trajectories(
        keys, params, make_localizer(libraries[0]), world, sizes["num_steps"]
    )
    budget_index = jnp.asarray(sizes["budgets"]) - 1
    curve_index = jnp.asarray(curve_steps(sizes["num_steps"], sizes["num_curve_points"])) - 1
    per_key = {case: [] for case in _CASES}
    for reward_key, library in zip(REWARD_KEYS, libraries):
        flat = key_index(world, reward_key, pairs, outcomes)
        localizers = {
            "in_library": make_localizer(library),
            "held_out": make_localizer(_leave_one_out(library, task)),
        }
        for case, localizer in localizers.items():
            per_key[case].append(_metrics(localizer, flat, rewards, budget_index, curve_index))
    data = {}
    for case, metrics in per_key.items():
        data |= {
            f"{case}_{k}": (_METRIC_DIMS[k], np.stack([m[k] for m in metrics])) for k in metrics[0]
        }
    return xr.Dataset(data)


def run(
    profile: str = "quick",
    seed: int = 0,
    progress: bool = True,
    runner: SweepRunner | None = None,
    **overrides,
) -> xr.Dataset:
    """Run the threshold suite.

    Parameters
    ----------
    profile : {"tiny", "quick", "paper"}
        Sizes from :data:`SIZES`.
    seed : int
        Seeds the exploration: run ``j`` (target task ``j mod 14``) uses
        ``fold_in(fold_in(key(seed), 7), j)``. The library is the shared one
        of seed 0.
    progress : bool
        Show a progress bar over the chunks (with the default ``runner``).
    runner : SweepRunner, optional
        Runs the chunks (in-process by default; a Dask client, a chunk store
        and resume through :class:`~btlt_ppl.validation.sweeps.SweepRunner`).
    **overrides
        Replace entries of ``SIZES[profile]`` (``slip``, ``runs_per_task``,
        ``runs_per_chunk``, ``num_steps``, ``budgets``, ``num_curve_points``).

    Returns
    -------
    xarray.Dataset
        A labelled result over ``novelty_test``, ``confidence``,
        ``min_samples``, ``budget``, ``curve_step``, ``run`` and ``task``
        (see the module docstring).

    Raises
    ------
    ValueError
        For an unknown profile or override, or sizes out of range.
    """
    sizes = _check_sizes(resolve_sizes(SIZES, profile, overrides))
    _check_count("seed", seed, 0)
    if sizes["runs_per_chunk"] > sizes["runs_per_task"]:
        raise ValueError(
            f"runs_per_chunk must be at most runs_per_task={sizes['runs_per_task']}; "
            f"got {sizes['runs_per_chunk']}"
        )
    runner = SweepRunner(progress=progress) if runner is None else runner
    library = four_corner_library(slip=sizes["slip"], **LIBRARY)
    num_tasks = library.num_tasks
    num_runs = num_tasks * sizes["runs_per_task"]
    targets = np.arange(num_runs) % num_tasks
    steps = curve_steps(sizes["num_steps"], sizes["num_curve_points"])
    sweep = Sweep(
        name="thresholds",
        chunk_fn=partial(_task_chunk, sizes=sizes),
        num_replications=sizes["runs_per_task"],
        chunk_size=sizes["runs_per_chunk"],
        seed=seed,
        settings=tuple(range(num_tasks)),
        setting_dim="task",
        config=sizes,
    )
    # Run j = r * 14 + task is replication r of setting task.
    per_run = runner(sweep).stack(run=("replication", "task"))

    def values(name):
        da = per_run[name]
        return da.transpose(*(d for d in _GRID if d in da.dims), "run", ...).values

    in_library, held_out = ({k: values(f"{case}_{k}") for k in _METRIC_DIMS} for case in _CASES)

    first = np.nan_to_num(held_out["first_flag"], nan=np.inf)
    detected_final = held_out["ever_at"][..., -1]
    by_task = np.stack(
        [detected_final[..., targets == task].mean(-1) for task in range(num_tasks)], axis=-1
    )
    grid, run_axis = _GRID, len(_GRID)
    data_vars = {
        "false_novelty_rate": (grid + ("budget",), in_library["flagged_at"].mean(run_axis)),
        "false_novelty_ever": (grid + ("budget",), in_library["ever_at"].mean(run_axis)),
        "false_novelty_curve": (grid + ("curve_step",), in_library["curve"].mean(run_axis)),
        "first_false_novelty": (grid + ("run",), in_library["first_flag"]),
        "detection_rate": (grid + ("budget",), held_out["flagged_at"].mean(run_axis)),
        "detection_ever": (grid + ("budget",), held_out["ever_at"].mean(run_axis)),
        "detection_curve": (grid + ("curve_step",), held_out["curve"].mean(run_axis)),
        "first_detection": (grid + ("run",), held_out["first_flag"]),
        "settled_detection": (grid + ("run",), held_out["settled_flag"]),
        "median_detection_delay": (grid, np.median(first, axis=run_axis)),
        "detection_ever_by_task": (grid + ("task",), by_task),
        "target": (("run",), targets),
    }
    coords = {
        "reward_key": list(REWARD_KEYS),
        "novelty_test": list(NOVELTY_TESTS),
        "confidence": list(CONFIDENCES),
        "min_samples": list(MIN_SAMPLES),
        "budget": sizes["budgets"],
        "curve_step": steps,
        "run": np.arange(num_runs),
        "task": list(library.names),
    }
    ds = xr.Dataset(data_vars, coords=coords)
    default = ds.sel(**PAPER_DEFAULT).isel(budget=-1)
    no_floor = ds.sel(confidence=PAPER_DEFAULT["confidence"], min_samples=1).isel(budget=-1)
    loosest = ds.sel(confidence=min(CONFIDENCES), min_samples=min(MIN_SAMPLES)).isel(budget=-1)
    data_vars["claim_holds"] = (
        ("claim", "reward_key", "novelty_test"),
        np.stack(
            [
                (default.detection_ever > default.false_novelty_ever).values,
                (default.detection_ever >= DETECTED_RATE).values,
            ]
        ),
    )
    coords["claim"] = list(CLAIMS)
    checks = {
        "flags_non_increasing_in_confidence": bool(
            np.all(in_library["monotone_in_confidence"])
            and np.all(held_out["monotone_in_confidence"])
        ),
        "flags_non_increasing_in_min_samples": bool(
            np.all(in_library["monotone_in_min_samples"])
            and np.all(held_out["monotone_in_min_samples"])
        ),
        "loosest_setting_flags_nearly_every_library_run": bool(
            np.all(loosest.false_novelty_ever.sel(reward_key="pair") >= LOOSEST_FLAG_RATE)
        ),
        # Transition-keyed, the wall and goal slip mixtures that fool the z-test are
        # constants or normals. Measured (mean over the grid at the last budget):
        # quick 0.31 against 0.53 pair-keyed, tiny 0.12 against 0.30.
        "transition_keys_flag_fewer_library_runs": bool(
            float(_mean_false_novelty(ds, "transition")) < float(_mean_false_novelty(ds, "pair"))
        ),
        "min_samples_7_lowers_false_novelty": bool(
            np.all(
                default.false_novelty_ever.sel(reward_key="pair")
                < no_floor.false_novelty_ever.sel(reward_key="pair")
            )
        ),
    }
    settings = dict(
        profile=profile,
        seed=seed,
        library=LIBRARY,
        paper_default=PAPER_DEFAULT,
        policy="random",
        target_prior="across_library_prior(tau='moment')",
        reward_keys=list(REWARD_KEYS),
        likelihood_min_samples=1,
        num_runs=num_runs,
        **sizes,
    )
    return make_result("thresholds", data_vars, checks, settings, coords)


def _heat_map(ax, values: np.ndarray, title: str, fmt: str):
    image = ax.imshow(values, origin="lower", aspect="auto", cmap="viridis")
    for (i, j), v in np.ndenumerate(values):
        # A median delay is inf when most runs are never flagged: no colour, so say so in black.
        label, color = (format(v, fmt), "w") if np.isfinite(v) else ("never", "k")
        ax.text(j, i, label, ha="center", va="center", color=color, fontsize="x-small")
    i0, j0 = (
        CONFIDENCES.index(PAPER_DEFAULT["confidence"]),
        MIN_SAMPLES.index(PAPER_DEFAULT["min_samples"]),
    )
    ax.add_patch(Rectangle((j0 - 0.5, i0 - 0.5), 1, 1, fill=False, edgecolor="red", linewidth=2))
    ax.set_xticks(range(len(MIN_SAMPLES)), MIN_SAMPLES)
    ax.set_yticks(range(len(CONFIDENCES)), CONFIDENCES)
    ax.set(xlabel="min_samples", ylabel="confidence", title=title)
    return image


def _plot_heat_maps(one: xr.Dataset, test: str) -> Figure:
    """One row of heat maps per keying, side by side in one figure."""
    budget = int(one.budget.values[-1])
    keys = [str(k) for k in one.reward_key.values]
    fig = Figure(figsize=(15, 4.2 * len(keys)), layout="constrained")
    axes = fig.subplots(len(keys), 3, squeeze=False)
    for row, reward_key in zip(axes, keys):
        keyed = one.sel(reward_key=reward_key)
        panels = (
            (keyed.false_novelty_ever.isel(budget=-1), f"false novelty by step {budget}", ".2f"),
            (keyed.detection_ever.isel(budget=-1), f"detection by step {budget}", ".2f"),
            (keyed.median_detection_delay, "median steps to first detection", ".0f"),
        )
        for ax, (values, title, fmt) in zip(row, panels):
            values = values.transpose("confidence", "min_samples").values
            fig.colorbar(_heat_map(ax, values, f"{reward_key}-keyed: {title}", fmt), ax=ax)
    fig.suptitle(f"Novelty test {test} (red: the paper's c = 0.95, m = 7)")
    return fig


def _plot_curves(one: xr.Dataset, test: str) -> Figure:
    """Rates over time; solid lines pair-keyed, dashed transition-keyed."""
    fig = Figure(figsize=(12, 7.5), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True, sharey=True)
    steps = one.curve_step.values
    styles = dict(zip(REWARD_KEYS, ("-", "--")))
    for row, (name, label) in enumerate(
        (("false_novelty_curve", "false novelty"), ("detection_curve", "detection"))
    ):
        for reward_key in one.reward_key.values:
            keyed, style = one[name].sel(reward_key=reward_key), styles[str(reward_key)]
            by_c = keyed.sel(min_samples=PAPER_DEFAULT["min_samples"])
            for i, c in enumerate(one.confidence.values):
                axes[row, 0].plot(
                    steps, by_c.sel(confidence=c).values, style, color=f"C{i}",
                    label=f"c = {c:g}, {reward_key}",
                )
            by_m = keyed.sel(confidence=PAPER_DEFAULT["confidence"])
            for i, m in enumerate(one.min_samples.values):
                axes[row, 1].plot(
                    steps, by_m.sel(min_samples=m).values, style, color=f"C{i}",
                    label=f"m = {m}, {reward_key}",
                )
        axes[row, 0].set(
            ylabel=f"{label} rate (flagged now)",
            title=f"{label}, m = {PAPER_DEFAULT['min_samples']}",
        )
        axes[row, 1].set(title=f"{label}, c = {PAPER_DEFAULT['confidence']}")
    for ax in axes.ravel():
        ax.set(xscale="log", ylim=(-0.02, 1.02))
        ax.legend(fontsize="x-small", ncol=2)
    for ax in axes[1]:
        ax.set_xlabel("world steps")
    fig.suptitle(f"Novelty test {test} over time (solid: pair-keyed, dashed: transition-keyed)")
    return fig


def plot(result: xr.Dataset) -> dict[str, Figure]:
    """Heat maps (defaults marked) and rates over time, per novelty test, from a (saved) result."""
    figures = {}
    for test in result.novelty_test.values:
        one = result.sel(novelty_test=test)
        figures[f"heat_maps_{test}"] = _plot_heat_maps(one, str(test))
        figures[f"over_time_{test}"] = _plot_curves(one, str(test))
    return figures


def describe(result: xr.Dataset) -> str:
    """A short paragraph of what the numbers show, per novelty test and keying."""
    settings = result_settings(result)
    budget = int(result.budget.values[-1])
    text = []
    for test in result.novelty_test.values:
        for reward_key in result.reward_key.values:
            one = result.sel(novelty_test=test, reward_key=reward_key).isel(budget=-1)
            d = one.sel(**PAPER_DEFAULT)
            loose = one.sel(confidence=min(CONFIDENCES), min_samples=min(MIN_SAMPLES))
            strict = one.sel(confidence=max(CONFIDENCES), min_samples=max(MIN_SAMPLES))
            holds = result.claim_holds.sel(novelty_test=test, reward_key=reward_key)
            verdict = (
                "The test discriminates at the defaults."
                if bool(holds.sel(claim="defaults_detect_more_than_they_falsely_flag"))
                else "At the defaults the test does not discriminate: held-out targets are flagged no "
                "more often than library targets."
            )
            text.append(
                f"{test}, {reward_key}-keyed, at slip {settings['slip']:g}, {settings['num_runs']} runs of "
                f"{budget} random steps: at the paper's c = 0.95, m = 7, {float(d.false_novelty_ever):.0%} "
                f"of library targets are flagged novel at least once ({float(d.false_novelty_rate):.0%} at "
                f"the end) and {float(d.detection_ever):.0%} of held-out targets are detected (median first "
                f"detection {float(d.median_detection_delay):.0f} steps). The loosest setting "
                f"(c = {min(CONFIDENCES)}, m = {min(MIN_SAMPLES)}) falsely flags "
                f"{float(loose.false_novelty_ever):.0%} and detects {float(loose.detection_ever):.0%}; "
                f"the strictest (c = {max(CONFIDENCES)}, m = {max(MIN_SAMPLES)}) detects "
                f"{float(strict.detection_ever):.0%}. {verdict}"
            )
    return "<p>" + "</p>\n<p>".join(text) + "</p>"
