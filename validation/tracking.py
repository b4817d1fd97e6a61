r"""Tasks that change without warning: the tracking filter against restarted localizers and hindsight changepoints.

**Grid world** (node ``grid``; four-corner suite, transition keys, at each
slip of ``slips``). The target switches at unknown times: at each world step
it leaves its task with probability :math:`h` (``true_switch_probs``), for a
novel task with probability ``novel_share`` (a fresh draw of the suite, a new
one at every entry; from a novel task it goes to a library task), else for a
uniformly drawn other library task. The agent's behaviour does not depend on
any method, so that every method sees the same rewards: at each episode start
it picks a library task at random and follows that task's greedy policy with
:math:`\epsilon = 0.1` (goals are absorbing, so it reaches a corner every few
dozen steps). Methods, each labelling every step with a task or "novel":

- ``filter``: :class:`~btlt_ppl.inference.tracking.Tracker` at the true :math:`h`
  (argmax of the filtered posterior over the :math:`n + 1` tasks);
- ``filter_ml_h``: the filter at the :math:`h` of ``switch_prob_grid`` with
  the largest marginal likelihood of the run (chosen with hindsight);
- ``filter_mixed_h``: online, the filtered posteriors of the grid averaged
  with weights :math:`p(h \mid r_{1:t})` (uniform prior on the grid);
- ``filter_pair_keys``: the filter at the true :math:`h` on pair-keyed
  statistics of the same steps, where slip makes the rewards mixtures that the
  Student-t predictive does not model;
- ``window_W``: the paper's localizer (BTLT with the Bayesian novel task,
  argmax of :meth:`~btlt_ppl.inference.localizer.Localizer.novelty_posterior`) restarted
  every :math:`W` steps (``windows``);
- ``novelty_restart``: the same localizer restarted whenever its novelty test
  fires (the paper's per-key z-test, :math:`c = 0.95`, 7 samples);
- ``pelt_hindsight``: offline, PELT (Killick, Fearnhead and Eckley 2012;
  :func:`pelt_breakpoints`, the breakpoints of ``ruptures.Pelt`` bit for bit)
  on the whole run's per-step log predictive of every task (the filter's own
  emissions, minus their maximum, clipped at -10), an :math:`\ell_2`
  mean-shift cost, then each segment labelled by its exact posterior (library
  predictives and the novel task's normal-gamma marginal likelihood); its
  penalty is the best of ``pelt_penalties`` by step accuracy, chosen with the
  truth (an oracle: the most favourable reading of the baseline).

Per method: ``detection_rate`` (switches whose new task is labelled before the
next switch), ``median_delay`` (steps from a switch to that label),
``false_switches_per_10k`` (label changes that are not such a detection, per
10,000 steps), ``segment_end_accuracy`` (the label just before the next
switch is the task switched to) and ``step_accuracy``. The filter's metrics
over ``switch_prob_grid`` are the same against its :math:`h`; the
maximum-likelihood :math:`h` per run shows how well :math:`h` is recovered.

**Simulation-based calibration** (node ``sbc``): data simulated from the
tracking model itself (:func:`~btlt_ppl.models.tracking.sample_tracking`, a
small random library), posterior task paths drawn by forward filtering,
backward sampling (:func:`~btlt_ppl.inference.tracking_offline.sample_paths`); the ranks
of the number of switches, the first switch, the steps in the novel task and
the task at four steps are uniform (:func:`~btlt_ppl.testing.sbc_uniformity_test`),
and two negative controls fail: a filter with :math:`4h`, and one without the
novel task (:mod:`btlt_ppl.validation.tracking_sbc`).
"""

from __future__ import annotations

import json
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from btlt_ppl.envs.grid import NUM_ACTIONS
from btlt_ppl.envs.keys import key_index
from btlt_ppl.envs.suites import four_corner_suite
from btlt_ppl.inference.normal_gamma import (
    NormalGamma,
    RewardStats,
    empty_stats,
    log_marginal_likelihood,
    log_predictive_density,
)
from btlt_ppl.inference.tracking import Tracker
from btlt_ppl.learning.agents import greedy_action
from btlt_ppl.learning.rollout import make_localizer
from btlt_ppl.validation.libraries import LIBRARY_SIZES, four_corner_library
from btlt_ppl.validation.results import make_result, result_settings
from btlt_ppl.validation.sizes import check_count, resolve_sizes
from btlt_ppl.validation.tracking_sbc import SBC_BINS, sbc_node

__all__ = [
    "METRICS", "NOVEL_POOL", "NUM_RUNS", "SIZES", "TITLE", "describe", "pelt_breakpoints", "plot", "run", "switch_schedule",
    "switching_rollout",
]

TITLE = "Tasks that change without warning: the tracking filter against restarted localizers and hindsight changepoints"

METRICS = ("detection_rate", "median_delay", "false_switches_per_10k", "segment_end_accuracy", "step_accuracy")
EPSILON = 0.1
#: Novel runs the filter keeps (TrackerInfo.log_pruned measures what is dropped). The entry
#: time of a novel visit stays uncertain for as long as the agent meets only rewards that
#: every task shares (walls), so many runs are nearly equally probable; keeping too few
#: drops the one that entered at the switch, and the filter then misses the novel task for
#: the rest of the visit. In float64 (seed 0, slip 0.01, h = 1e-3), the share of steps
#: labelled as by the largest filter, lowest run: quick (against 1,024 runs) 32 runs 0.946,
#: 128 0.995, 256 1.0; paper (12 runs of 20,000 steps, against 2,048) 32 0.951, 128 0.975,
#: 256 0.995, 512 0.9998. Over the whole of each profile (seed 0, against 1,024 runs), lowest
#: run: quick (18 runs) 256 and 512 runs 1.0; paper (108 runs) 256 runs 0.981 (slip 0.2,
#: h = 1e-3, a novel visit the filter takes about 1,750 steps to see), 512 runs 0.99905 (README,
#: "Bounded runs").
NUM_RUNS = 512
#: The filter with this many runs stands in for the exact one, to measure what keeping NUM_RUNS
#: costs: in the measurements above 1,024 runs label every step as 2,048 do, and their log
#: evidences differ by at most 1e-4 nats (128 runs, the reference before, by up to 7.5); in
#: the paper run where 256 runs fall to 0.981, by 0.003 nats, every step alike.
REFERENCE_RUNS = 1024
#: Runs filtered in one vmapped call (:func:`_runs_filter_labels`); 4 keeps a paper cell's
#: filters to about 3.3 GB (float64, 6 h, 9,600 keys, 512 runs), 12 at once needed 10 GB.
RUN_CHUNK = 4
NOVEL_POOL = 8
CLIP = 10.0
#: "Most runs" for the recovered h: a rate estimated from the 5-50 switches of
#: a run has a Poisson error of 15-45 %, and missed short segments bias it
#: down, so a run may land one grid step (a factor of about 3) off.
ML_H_SHARE = 0.75
#: The filter with NUM_RUNS runs labels at least this share of steps as the REFERENCE_RUNS one does.
REFERENCE_AGREEMENT = 0.99

SIZES = {
    "tiny": {
        "slips": [0.1], "num_tasks": 4, "width": 5, "height": 5, "samples_per_pair": 500,
        "runs": 2, "num_steps": 1000, "true_switch_probs": [3e-3], "novel_share": 0.25,
        "switch_prob_grid": [1e-3, 3e-3, 1e-2], "windows": [100], "pelt_penalties": [30.0],
        "sbc_sims": 100, "sbc_steps": 20, "sbc_draws": 15,
    },
    "quick": {
        "slips": [0.01, 0.1, 0.2], "num_tasks": 14, "width": 10, "height": 10, "samples_per_pair": 10_000,
        "runs": 3, "num_steps": 5000, "true_switch_probs": [1e-3, 3e-3], "novel_share": 0.25,
        "switch_prob_grid": [1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2], "windows": [250, 1000],
        "pelt_penalties": [30.0, 100.0], "sbc_sims": 300, "sbc_steps": 50, "sbc_draws": 31,
    },
    "paper": {
        "slips": [0.01, 0.1, 0.2], "num_tasks": 14, "width": 10, "height": 10, "samples_per_pair": 10_000,
        "runs": 12, "num_steps": 20_000, "true_switch_probs": [3e-4, 1e-3, 3e-3], "novel_share": 0.25,
        "switch_prob_grid": [1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 3e-2], "windows": [250, 1000],
        "pelt_penalties": [10.0, 30.0, 100.0], "sbc_sims": 1000, "sbc_steps": 80, "sbc_draws": 31,
    },
}

_KEY_TAG = 16
_NOVEL_TAG = 17


# --------------------------------------------------------------------------- the world


def switch_schedule(key, h, novel_share, num_tasks: int, num_steps: int):
    """``(label, params_index)`` ``[T]``: a random task path (``n`` = novel) and which task parameters each step uses.

    At each step the target leaves its task with probability ``h``: from a
    library task for the novel task with probability ``novel_share``, else for
    a uniformly drawn other library task; from the novel task for a uniformly
    drawn library task. The novel runs cycle through ``NOVEL_POOL`` parameter
    sets, indexed after the library's ``num_tasks``.
    """
    key_first, key_moves = jax.random.split(key)

    def move(carry, k):
        state, runs = carry
        key_switch, key_novel, key_other = jax.random.split(k, 3)
        other = jax.random.randint(key_other, (), 0, num_tasks - 1, jnp.int32)
        other = jnp.where(state == num_tasks, jax.random.randint(key_other, (), 0, num_tasks, jnp.int32),
                          other + (other >= state))
        to_novel = (state != num_tasks) & (jax.random.uniform(key_novel) < novel_share)
        new = jnp.where(jax.random.uniform(key_switch) < h, jnp.where(to_novel, num_tasks, other), state)
        runs = runs + ((new == num_tasks) & (state != num_tasks))
        return (new, runs), (new, runs)

    first = jax.random.randint(key_first, (), 0, num_tasks, jnp.int32)
    _, (label, runs) = jax.lax.scan(move, (first, jnp.int32(0)), jax.random.split(key_moves, num_steps - 1))
    label, runs = jnp.append(first, label), jnp.append(jnp.int32(0), runs)
    return label, jnp.where(label == num_tasks, num_tasks + (runs - 1) % NOVEL_POOL, label)


@partial(jax.jit, static_argnames=("world",))
def switching_rollout(key, params, q_values, index, world):
    r"""One run in a target whose task parameters change per step: ``(pair, outcome, reward)`` ``[T]``.

    Step :math:`t` uses ``params[index[t]]`` (an :class:`~btlt_ppl.envs.grid.EnvParams`
    stack); the agent does not depend on any method, so every method sees the
    same rewards: at each episode start it picks a library task at random and
    follows its greedy policy (``q_values`` ``[n_tasks, S, A]``) with
    :math:`\epsilon` = ``EPSILON``.
    """
    num_tasks = q_values.shape[0]
    key_reset, key_follow, key_steps = jax.random.split(key, 3)
    obs, env_state = world.reset(key_reset, jax.tree.map(lambda x: x[index[0]], params))

    def body(carry, xs):
        obs, env_state, follow = carry
        k, i = xs
        key_action, key_step, key_next = jax.random.split(k, 3)
        action = greedy_action(q_values[follow], obs, key_action, EPSILON)
        target = jax.tree.map(lambda x: x[i], params)
        next_obs, env_state, reward, done, info = world.step_auto_reset(key_step, env_state, action, target)
        follow = jnp.where(done, jax.random.randint(key_next, (), 0, num_tasks, jnp.int32), follow)
        return (next_obs, env_state, follow), (obs * NUM_ACTIONS + action, info["outcome"], reward)

    follow = jax.random.randint(key_follow, (), 0, num_tasks, jnp.int32)
    _, out = jax.lax.scan(body, (obs, env_state, follow), (jax.random.split(key_steps, index.shape[0]), index))
    return out


@partial(jax.jit, static_argnames=("world", "num_steps"))
def _rollout(key, params, q_values, h, novel_share, world, num_steps: int):
    """One run: ``(label, pair, outcome, reward)`` ``[T]`` of the library-policy agent in the switching target."""
    key_schedule, key_run = jax.random.split(key)
    label, index = switch_schedule(key_schedule, h, novel_share, q_values.shape[0], num_steps)
    return (label, *switching_rollout(key_run, params, q_values, index, world))


# --------------------------------------------------------------------------- methods


@jax.jit
def _filter_labels(tracker: Tracker, keys, rewards, grid):
    """Labels ``[grid + 1, T]`` (each grid :math:`h`, then the online mixture), log evidences ``[grid]``, pruned mass."""
    trackers = tracker.replace(switch_prob=grid)
    axes = jax.tree.map(lambda _: None, tracker).replace(switch_prob=0)
    init = jax.vmap(lambda t: t.init(), in_axes=(axes,))(trackers)

    def body(states, xs):
        states, info = jax.vmap(lambda t, s: t.step(s, *xs), in_axes=(axes, 0))(trackers, states)
        probs = jax.vmap(lambda t, s: t.posterior(s), in_axes=(axes, 0))(trackers, states)
        weights = jax.nn.softmax(states.log_evidence)
        labels = jnp.append(jnp.argmax(probs, -1), jnp.argmax(weights @ probs)).astype(jnp.int8)
        return states, (labels, jnp.exp(info.log_pruned))

    states, (labels, pruned) = jax.lax.scan(body, init, (keys, rewards))
    return labels.T, states.log_evidence, pruned.max(0)


def _runs_filter_labels(tracker: Tracker, keys, rewards, grid):
    """:func:`_filter_labels` of every run ``[runs, T]``, vmapped over ``RUN_CHUNK`` runs at a time.

    A filter's state holds ``[keys, num_runs]`` statistics for each run and
    :math:`h`, so the paper profile's 12 runs x 6 h at 512 runs held about
    10 GB at once; in chunks the outputs are the same bit for bit and as fast.
    """
    parts = [jax.vmap(_filter_labels, (None, 0, 0, None))(tracker, keys[i:i + RUN_CHUNK], rewards[i:i + RUN_CHUNK], grid)
             for i in range(0, len(keys), RUN_CHUNK)]
    return jax.tree.map(lambda *x: jnp.concatenate(x), *parts)


@jax.jit
def _localizer_labels(localizer, keys, rewards, window):
    """Labels ``[T]`` of the localizer restarted every ``window`` steps, or (``window = 0``) when its novelty test fires.

    A restart costs ``O(n_tasks)``, not ``O(P)``: it resets the running sums
    and starts a new epoch, and a key's statistics are reset at its first
    reward of the epoch (``Localizer.update`` reads and writes only the
    rewarded key's statistics, the posterior only the sums). Resetting the
    whole state at every step, as a select of ``init()`` over it, moved all
    ``P`` statistics of every run at every step.
    """
    fresh = localizer.init()
    sums = fresh._replace(stats=None)
    empty = empty_stats(dtype=fresh.stats.mean.dtype)  # a key's statistics at its first reward of an epoch

    def restarted(state, now):
        reset = jax.tree.map(lambda a, b: jnp.where(now, a, b), sums, state._replace(stats=None))
        return reset._replace(stats=state.stats)

    def body(carry, xs):
        state, epoch, key_epoch = carry
        t, k, r = xs
        now = (window > 0) & (t % jnp.maximum(window, 1) == 0)
        state, epoch = restarted(state, now), epoch + now
        # The barriers order the key's reads before the writes, as in Localizer.update (with
        # `epoch` through the first, so that its write waits for the read): else XLA copies the
        # [P] buffers at every step to keep the old values alive.
        written, rows, epoch = jax.lax.optimization_barrier(
            (key_epoch[k], RewardStats(*(x[k] for x in state.stats)), epoch))
        stale = written != epoch
        stats = RewardStats(*(x.at[k].set(jnp.where(stale, e, v)) for x, v, e in zip(state.stats, rows, empty)))
        stats, key_epoch = jax.lax.optimization_barrier((stats, key_epoch.at[k].set(epoch)))
        state = localizer.update(state._replace(stats=stats), k, r)
        label = jnp.argmax(localizer.novelty_posterior(state)).astype(jnp.int8)
        fired = (window == 0) & localizer.is_novel(state)
        return (restarted(state, fired), epoch + fired, key_epoch), label

    init = (fresh, jnp.zeros((), jnp.int32), jnp.zeros(localizer.num_pairs, jnp.int32))
    return jax.lax.scan(body, init, (jnp.arange(keys.shape[0]), keys, rewards))[1]


@jax.jit
def _emissions(tracker: Tracker, keys, rewards):
    """``[T, n + 1]`` log predictive of each reward under every library task and a fresh novel run."""
    t = tracker.tables
    lib = t.log_norm[keys] - t.power[keys] * jnp.log1p((rewards[:, None] - t.loc[keys]) ** 2 * t.inv_spread[keys])
    novel = log_predictive_density(NormalGamma(*(x[keys] for x in tracker.novel_prior)), rewards)
    return jnp.concatenate([lib, novel[:, None]], axis=1)


#: The hindsight PELT's minimum segment length and grid of candidate ends (steps).
PELT_MIN_SIZE, PELT_JUMP = 10, 20


def pelt_breakpoints(signal, penalty: float, min_size: int = PELT_MIN_SIZE, jump: int = PELT_JUMP) -> list[int]:
    r"""PELT's optimal segmentation of ``signal`` ``[T, d]`` under an :math:`\ell_2` mean-shift cost: the segment ends.

    Minimises :math:`\sum_j [C(x_{\tau_{j-1}:\tau_j}) + \beta]` over
    segmentations, :math:`C(x_{a:b}) = \sum_d \sum_{t \in [a, b)} (x_{td} - \bar x_d)^2`
    from prefix sums, with the recursion and pruning of Killick, Fearnhead and
    Eckley (2012), :math:`F(b) = \min_{t \in R_b} F(t) + C(x_{t:b}) + \beta`,
    :math:`R_{b'} = \{t \in R_b : F(t) + C(x_{t:b}) + \beta \le F(b) + \beta\} \cup \{\cdot\}`,
    exactly as ``ruptures.Pelt(min_size, jump).predict(pen=penalty)`` runs it:
    ends on every ``jump``-th step (and ``T``), each new candidate start the
    last ``jump`` multiple ``min_size`` before the end, ties to the earliest
    candidate. Its costs are summed in the same order, so the breakpoints are
    ruptures' bit for bit (``tests/validation/test_tracking_suite.py``), one
    vectorised step per end where ruptures makes a Python call per candidate:
    10 times as fast in the quick profile's tracking suite (0.39 s against 3.9 s).

    Raises
    ------
    ValueError
        For a ``signal`` that is not 2-D with at least ``min_size`` steps, or
        ``min_size`` or ``jump`` not an integer >= 1.
    """
    signal = np.asarray(signal, float)
    min_size, jump = check_count("min_size", min_size), check_count("jump", jump)
    if signal.ndim != 2 or signal.shape[0] < max(min_size, 2):
        raise ValueError(f"signal must be 2-D with at least {max(min_size, 2)} steps; got shape {signal.shape}")
    num_steps = signal.shape[0]
    min_size = max(min_size, 2)  # ruptures' floor for its l2 cost
    zero = np.zeros((1, signal.shape[1]))
    total, total2 = (np.concatenate([zero, np.cumsum(x, 0)]) for x in (signal, signal**2))
    best = np.zeros(num_steps + 1)  # F(b), the optimal cost of x[0:b]
    start_of = np.zeros(num_steps + 1, np.int64)  # the last segment's start in that optimum
    candidates = np.empty(0, np.int64)
    for end in [k for k in range(0, num_steps, jump) if k >= min_size] + [num_steps]:
        candidates = np.append(candidates, (end - min_size) // jump * jump)
        s1 = total[end] - total[candidates]
        cost = (total2[end] - total2[candidates] - s1**2 / (end - candidates)[:, None]).sum(axis=1)
        value = best[candidates] + (cost + penalty)
        i = int(np.argmin(value))
        best[end], start_of[end] = value[i], candidates[i]
        candidates = candidates[value <= best[end] + penalty]
    ends, end = [], num_steps
    while end > 0:
        ends.append(end)
        end = int(start_of[end])
    return ends[::-1]


@jax.jit
def _novel_log_marginals(prior: NormalGamma, keys, stats: RewardStats):
    """:func:`log_marginal_likelihood` of the novel task at each (segment, key) cell with rewards: ``[C]``."""
    return log_marginal_likelihood(NormalGamma(*(x[keys] for x in prior)), stats)


def _segment_scores(tracker: Tracker, emissions, keys, rewards, ends):
    r"""Log evidence of each segment ``[start, end)`` of one run for every task: ``[S, n + 1]``, the novel task last.

    A library task's score is its predictives summed over the segment (the
    filter's emissions); the novel task's is its normal-gamma marginal
    likelihood, :math:`\sum_k \log p(r_{\kappa = k})` over the keys the
    segment visits (an unvisited key adds exactly 0). The statistics of every
    visited (segment, key) cell come from one ``bincount`` each, and their
    marginals from one call padded to a power of two cells, so that a few
    programs serve every run.
    """
    starts = np.concatenate([[0], ends[:-1]])
    segment = np.repeat(np.arange(len(ends)), ends - starts)
    cells, cell_of = np.unique(segment * tracker.num_keys + keys, return_inverse=True)
    count = np.bincount(cell_of).astype(float)
    mean = np.bincount(cell_of, rewards) / count
    m2 = np.bincount(cell_of, (rewards - mean[cell_of]) ** 2)
    pad = max(1024, 1 << (cells.size - 1).bit_length()) - cells.size
    stats = RewardStats(*(jnp.asarray(np.pad(x, (0, pad))) for x in (count, mean, m2)))
    cell_keys = jnp.asarray(np.pad(cells % tracker.num_keys, (0, pad)))
    values = np.asarray(_novel_log_marginals(tracker.novel_prior, cell_keys, stats))[: cells.size]
    novel = np.bincount(cells // tracker.num_keys, values, len(ends))
    # One sum per segment, as the labels were always summed: np.add.reduceat
    # over the segments rounds differently (2e-13 on a 20,000-step run).
    library = np.stack([emissions[a:b, :-1].sum(0) for a, b in zip(starts, ends)])
    return np.column_stack([library, novel])


def _pelt_labels(tracker: Tracker, emissions, keys, rewards, penalty):
    signal = np.maximum(emissions - emissions.max(1, keepdims=True), -CLIP)
    ends = np.asarray(pelt_breakpoints(signal, penalty))
    labels = np.argmax(_segment_scores(tracker, emissions, keys, rewards, ends) + np.asarray(tracker.log_init), axis=1)
    return np.repeat(labels.astype(np.int8), np.diff(np.concatenate([[0], ends])))


def _metrics(truth, labels):
    """The :data:`METRICS` of ``labels`` ``[runs, T]`` against the true path ``truth`` ``[runs, T]``."""
    delays, ends, detected, false, steps = [], [], 0, 0, truth.size
    num_switches = 0
    for path, est in zip(truth, labels):
        starts = np.flatnonzero(np.diff(path)) + 1
        bounds = np.concatenate([[0], starts, [len(path)]])
        detections = set()
        for s, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
            hit = np.flatnonzero(est[a:b] == path[a])
            if hit.size:
                detections.add(a + hit[0])
            if s > 0:
                num_switches += 1
                detected += bool(hit.size)
                delays += [hit[0]] if hit.size else []
                ends.append(est[b - 1] == path[a])
        changes = np.flatnonzero(np.diff(est)) + 1
        false += sum(int(t not in detections) for t in changes)
    return {
        "detection_rate": detected / max(num_switches, 1),
        "median_delay": float(np.median(delays)) if delays else np.nan,
        "false_switches_per_10k": 1e4 * false / steps,
        "segment_end_accuracy": float(np.mean(ends)) if ends else np.nan,
        "step_accuracy": float(np.mean(truth == labels)),
    }


# --------------------------------------------------------------------------- the grid world node


def _libraries(sizes, slip):
    lib_sizes = {k: sizes[k] for k in LIBRARY_SIZES if k != "slip"}
    return {k: four_corner_library(slip=slip, **lib_sizes, seed=0, reward_key=k) for k in ("transition", "pair")}


def _grid_node(sizes, seed):
    grid = jnp.asarray(sizes["switch_prob_grid"])
    method_names = ["filter", "filter_ml_h", "filter_mixed_h", "filter_pair_keys"]
    method_names += [f"window_{w}" for w in sizes["windows"]] + ["novelty_restart", "pelt_hindsight"]
    shape = (len(sizes["slips"]), len(sizes["true_switch_probs"]))
    metrics = np.full(shape + (len(method_names), len(METRICS)), np.nan)
    sweep = np.full(shape + (grid.size, len(METRICS)), np.nan)
    ml_h = np.full(shape + (sizes["runs"],), np.nan)
    log_ev = np.full(shape + (sizes["runs"], grid.size), np.nan)
    pruned = np.full(shape, np.nan)
    reference = np.full(shape + (sizes["runs"], 2), np.nan)
    penalty = np.full(shape, np.nan)
    key = jax.random.fold_in(jax.random.key(seed), _KEY_TAG)
    for i, slip in enumerate(sizes["slips"]):
        libs = _libraries(sizes, slip)
        lib = libs["transition"]
        pool = four_corner_suite(NOVEL_POOL, slip, key=jax.random.fold_in(key, _NOVEL_TAG),
                                 width=sizes["width"], height=sizes["height"])
        params = jax.tree.map(lambda a, b: jnp.concatenate([jnp.asarray(a), jnp.asarray(b)]), lib.tasks, pool.params)
        posteriors = {k: NormalGamma(*(jnp.asarray(x) for x in v.posterior)) for k, v in libs.items()}
        trackers = {k: Tracker.build(v, grid[0], num_runs=NUM_RUNS) for k, v in posteriors.items()}
        wide = Tracker.build(posteriors["transition"], grid[0], num_runs=REFERENCE_RUNS)
        localizer = make_localizer(lib)
        for j, h in enumerate(sizes["true_switch_probs"]):
            keys = jax.random.split(jax.random.fold_in(key, i * 1000 + j), sizes["runs"])
            run = jax.vmap(lambda k: _rollout(k, params, jnp.asarray(lib.q_values), h, sizes["novel_share"],
                                              lib.world, sizes["num_steps"]))
            truth, pair, outcome, reward = run(keys)
            keyed = {k: key_index(lib.world, k, pair, outcome) for k in libs}
            labels, ev, lost = _runs_filter_labels(trackers["transition"], keyed["transition"], reward, grid)
            at_h = trackers["pair"].replace(switch_prob=jnp.asarray(h))
            pair_labels = _runs_filter_labels(at_h, keyed["pair"], reward, jnp.asarray([h]))[0][:, 0]
            wide_labels, wide_ev, _ = _runs_filter_labels(wide, keyed["transition"], reward, jnp.asarray([h]))
            truth, labels, ev = np.asarray(truth), np.asarray(labels), np.asarray(ev)
            best = ev.argmax(1)
            ml_h[i, j], log_ev[i, j], pruned[i, j] = grid[best], ev, float(np.asarray(lost).max())
            true_slot = int(np.argmin(np.abs(np.log(np.asarray(grid) / h))))
            reference[i, j, :, 0] = np.abs(np.asarray(wide_ev)[:, 0] - ev[:, true_slot])
            reference[i, j, :, 1] = np.mean(np.asarray(wide_labels)[:, 0] == labels[:, true_slot], axis=-1)
            found = {
                "filter": labels[:, true_slot],
                "filter_ml_h": labels[np.arange(len(best)), best],
                "filter_mixed_h": labels[:, -1],
                "filter_pair_keys": np.asarray(pair_labels),
            }
            for w in sizes["windows"]:
                found[f"window_{w}"] = np.asarray(jax.vmap(_localizer_labels, (None, 0, 0, None))(
                    localizer, keyed["transition"], reward, w))
            found["novelty_restart"] = np.asarray(jax.vmap(_localizer_labels, (None, 0, 0, None))(
                localizer, keyed["transition"], reward, 0))
            emissions = np.asarray(jax.vmap(_emissions, (None, 0, 0))(trackers["transition"], keyed["transition"], reward))
            k_np, r_np = np.asarray(keyed["transition"]), np.asarray(reward)
            tries = [np.stack([_pelt_labels(trackers["transition"], e, k, r, pen)
                               for e, k, r in zip(emissions, k_np, r_np)]) for pen in sizes["pelt_penalties"]]
            accuracy = [np.mean(t == truth) for t in tries]
            found["pelt_hindsight"], penalty[i, j] = tries[int(np.argmax(accuracy))], sizes["pelt_penalties"][int(np.argmax(accuracy))]
            for m, name in enumerate(method_names):
                if name in found:
                    metrics[i, j, m] = list(_metrics(truth, found[name]).values())
            for g in range(grid.size):
                sweep[i, j, g] = list(_metrics(truth, labels[:, g]).values())
    dims = ("slip", "true_switch_prob")
    data_vars = {
        "metric_value": (dims + ("technique", "metric"), metrics),
        "sweep_value": (dims + ("switch_prob", "metric"), sweep),
        "ml_switch_prob": (dims + ("run",), ml_h),
        "log_evidence": (dims + ("run", "switch_prob"), log_ev),
        "max_pruned_mass": (dims, pruned),
        "reference_gap": (dims + ("run", "gap"), reference),
        "pelt_penalty": (dims, penalty),
    }
    coords = {"slip": sizes["slips"], "true_switch_prob": sizes["true_switch_probs"], "technique": method_names,
              "metric": list(METRICS), "switch_prob": np.asarray(grid), "run": np.arange(sizes["runs"]),
              "gap": ["abs_log_evidence", "label_agreement"]}
    ds = xr.Dataset(data_vars, coords=coords)
    value = ds.metric_value.sel(metric="step_accuracy")
    online = [m for m in method_names if m.startswith("window") or m == "novelty_restart"]
    # Grid steps between the recovered h and the grid point nearest the truth (the grid's ratios vary).
    log_grid = np.log(np.asarray(grid))
    nearest = np.abs(np.log(ds.true_switch_prob.values)[:, None] - log_grid).argmin(-1)
    found = np.abs(np.log(ds.ml_switch_prob.values)[..., None] - log_grid).argmin(-1)
    steps_off = np.abs(found - nearest[None, :, None])
    gap = ds.reference_gap
    checks = {
        "filter_more_accurate_than_every_restarted_localizer": bool(
            (value.sel(technique="filter") > value.sel(technique=online).max("technique")).all()),
        "transition_keys_more_accurate_than_pair_keys": bool(
            (value.sel(technique="filter") > value.sel(technique="filter_pair_keys")).all()),
        "ml_switch_prob_within_one_grid_step_in_most_runs": bool((steps_off <= 1).mean() >= ML_H_SHARE),
        f"{NUM_RUNS}_runs_agree_with_{REFERENCE_RUNS}": bool(
            (gap.sel(gap="label_agreement") >= REFERENCE_AGREEMENT).all()),
    }
    return make_result("tracking/grid", dict(ds.data_vars), checks, {}, coords=ds.coords)


# --------------------------------------------------------------------------- the suite


def _check_sizes(sizes: dict) -> dict:
    out = dict(sizes)
    out["slips"] = [float(x) for x in sizes["slips"]]
    if not out["slips"] or not all(0 <= x < 1 for x in out["slips"]):
        raise ValueError(f"slips must be a non-empty list in [0, 1); got {sizes['slips']!r}")
    for name in ("num_tasks", "width", "height", "runs", "sbc_draws"):
        out[name] = check_count(name, sizes[name])
    out["samples_per_pair"] = check_count("samples_per_pair", sizes["samples_per_pair"], 2)
    out["num_steps"] = check_count("num_steps", sizes["num_steps"], 2)
    out["sbc_steps"] = check_count("sbc_steps", sizes["sbc_steps"], 4)
    out["sbc_sims"] = check_count("sbc_sims", sizes["sbc_sims"], 2 * SBC_BINS)
    out["windows"] = [check_count("windows entry", w) for w in sizes["windows"]]
    grid = [float(x) for x in sizes["switch_prob_grid"]]
    if not grid or sorted(set(grid)) != grid or not all(0 < x < 0.5 for x in grid):
        raise ValueError(f"switch_prob_grid must be increasing values in (0, 0.5); got {sizes['switch_prob_grid']!r}")
    out["switch_prob_grid"] = grid
    true = [float(x) for x in sizes["true_switch_probs"]]
    if not true or not all(grid[0] <= x <= grid[-1] for x in true):
        raise ValueError(f"true_switch_probs must lie within switch_prob_grid's range; got {sizes['true_switch_probs']!r}")
    out["true_switch_probs"] = true
    out["novel_share"] = float(sizes["novel_share"])
    if not 0 <= out["novel_share"] <= 1:
        raise ValueError(f"novel_share must lie in [0, 1]; got {sizes['novel_share']!r}")
    out["pelt_penalties"] = [float(x) for x in sizes["pelt_penalties"]]
    if not out["pelt_penalties"] or min(out["pelt_penalties"]) <= 0:
        raise ValueError(f"pelt_penalties must be positive numbers; got {sizes['pelt_penalties']!r}")
    return out


def run(profile: str = "quick", seed: int = 0, progress: bool = True, **overrides) -> xr.DataTree:
    """Run the tracking suite (module docstring): the nodes ``grid`` and ``sbc``.

    Parameters
    ----------
    profile : {"tiny", "quick", "paper"}
    seed : int
        Keys derive from ``fold_in(key(seed), 16)`` (grid world) and ``18`` (SBC).
    progress : bool
        Unused: each node is a few jitted calls.
    **overrides
        Replace entries of ``SIZES[profile]``.

    Raises
    ------
    ValueError
        For an unknown profile or override, or sizes out of range.
    """
    sizes = _check_sizes(resolve_sizes(SIZES, profile, overrides))
    check_count("seed", seed, 0)
    settings = dict(profile=profile, seed=seed, policy="library_greedy", epsilon=EPSILON, num_runs=NUM_RUNS,
                    novel_pool=NOVEL_POOL, reward_key="transition", pelt=f"l2 mean shift, min_size={PELT_MIN_SIZE}, jump={PELT_JUMP}", **sizes)
    nodes = {}
    for name, node in (("grid", _grid_node(sizes, seed)), ("sbc", sbc_node(sizes, seed))):
        node.attrs["settings"] = json.dumps({**settings, **result_settings(node)}, sort_keys=True)
        nodes[name] = node
    return xr.DataTree.from_dict(nodes)


def plot(result: xr.DataTree) -> dict[str, Figure]:
    """Metrics per method and slip, the filter against its h, the recovered h, and the SBC ranks, from a (saved) result."""
    grid, sbc = result["grid"].to_dataset(), result["sbc"].to_dataset()
    methods = [str(m) for m in grid.technique.values]
    shown = ("median_delay", "false_switches_per_10k", "step_accuracy")
    compare = Figure(figsize=(15, 4.2 * grid.sizes["true_switch_prob"]), layout="constrained")
    rows = compare.subplots(grid.sizes["true_switch_prob"], len(shown), squeeze=False)
    width = 0.8 / len(methods)
    for row, h in zip(rows, grid.true_switch_prob.values):
        for ax, metric in zip(row, shown):
            for m, method in enumerate(methods):
                values = grid.metric_value.sel(true_switch_prob=h, technique=method, metric=metric).values
                ax.bar(np.arange(grid.sizes["slip"]) + m * width, values, width, label=method)
            ax.set(xticks=np.arange(grid.sizes["slip"]) + 0.4 - width / 2,
                   xticklabels=[f"slip {s:g}" for s in grid.slip.values],
                   title=f"{metric.replace('_', ' ')}, true h = {h:g}")
        row[0].legend(fontsize="small")
    against_h = Figure(figsize=(12, 4), layout="constrained")
    for ax, metric in zip(against_h.subplots(1, 3), shown):
        for s in grid.slip.values:
            for h in grid.true_switch_prob.values:
                ax.plot(grid.switch_prob, grid.sweep_value.sel(slip=s, true_switch_prob=h, metric=metric), "o-",
                        label=f"slip {s:g}, true h {h:g}")
                ax.axvline(h, color="grey", lw=0.5)
        ax.set(xscale="log", xlabel="the filter's h", title=metric.replace("_", " "))
    against_h.axes[0].legend(fontsize="small")
    recovery = Figure(figsize=(9, 4), layout="constrained")
    ax, hist = recovery.subplots(1, 2)
    for s in grid.slip.values:
        for h in grid.true_switch_prob.values:
            found = grid.ml_switch_prob.sel(slip=s, true_switch_prob=h).values
            ax.plot(np.full(found.shape, h) * np.exp(0.05 * np.arange(found.size)), found, "o", label=f"slip {s:g}")
    ax.plot(grid.switch_prob, grid.switch_prob, color="grey", lw=0.8)
    ax.set(xscale="log", yscale="log", xlabel="true h", ylabel="maximum-likelihood h", title="h recovered from the data")
    draws = int(result_settings(sbc)["num_draws"])
    for case in sbc.case.values:
        hist.hist(sbc["rank"].sel(case=case).values.ravel(), bins=SBC_BINS, range=(0, draws + 1),
                  histtype="step", label=str(case), density=True)
    hist.set(xlabel="rank among posterior draws (all quantities)", title="SBC of the task path")
    hist.legend(fontsize="small")
    return {"methods": compare, "against_h": against_h, "recovery_and_sbc": recovery}


def describe(result: xr.DataTree) -> str:
    """A short paragraph of what the numbers show."""
    grid, sbc = result["grid"].to_dataset(), result["sbc"].to_dataset()
    s = result_settings(grid)
    value = grid.metric_value
    parts = []
    for method in ("filter", "novelty_restart", f"window_{s['windows'][0]}", "pelt_hindsight", "filter_pair_keys"):
        one = value.sel(technique=method)
        parts.append(
            f"{method}: median delay {float(one.sel(metric='median_delay').median()):.0f} steps, "
            f"{float(one.sel(metric='false_switches_per_10k').median()):.1f} false switches per 10,000 steps, "
            f"step accuracy {float(one.sel(metric='step_accuracy').median()):.0%}"
        )
    ratio = np.exp(np.abs(np.log(grid.ml_switch_prob / grid.true_switch_prob)))
    return (
        f"<p>{s['runs']} runs of {s['num_steps']:,} steps per slip ({', '.join(f'{x:g}' for x in s['slips'])}) and "
        f"true switch probability ({', '.join(f'{x:g}' for x in s['true_switch_probs'])}); medians over the "
        "settings: " + "; ".join(parts) + ". "
        f"The maximum-likelihood h is within a factor 2 of the truth in {float((ratio <= 2).mean()):.0%} of runs, "
        f"within a factor 3.4 (one grid step) in {float((ratio <= 3.4).mean()):.0%}. Keeping {NUM_RUNS} novel runs "
        f"dropped at most {float(grid.max_pruned_mass.max()):.1e} of the posterior mass in one step; against "
        f"{REFERENCE_RUNS} runs it labels {float(grid.reference_gap.sel(gap='label_agreement').min()):.1%} of steps "
        f"alike at least, and its log evidence differs by at most "
        f"{float(grid.reference_gap.sel(gap='abs_log_evidence').max()):.2g} nats. SBC on the model's own "
        f"simulations: {', '.join(f'{c} {'uniform' if p else 'rejected'}' for c, p in zip(sbc.case.values, sbc.passed.values))} "
        "(the last two are negative controls that must be rejected).</p>"
    )
