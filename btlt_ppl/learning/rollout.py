r"""Localization episodes: the agent acts in the target task while localizing (SPEC section 5).

One world step per scan iteration: pick an action (random exploration, or
task switching: the greedy policy of the currently most probable library task
with :math:`\epsilon`-exploration), step the target world, and feed the reward of
the step's reward key (:mod:`btlt_ppl.envs.keys`: the visited pair, or the pair and
the observed next state) to the anytime :class:`~btlt_ppl.inference.Localizer`
(BTLT, Trivial Bayes, MSE and the novelty test at once). Absorbing goals end
an episode and the world restarts at a random start; localization counts world
steps across episodes and keeps its statistics.

Everything runs in one jitted :func:`jax.lax.scan`, vmapped over seeds.
:func:`replay` re-runs localizers over recorded (key, reward) sequences, which
lets the validation suites sweep localizer settings with ``vmap`` on one set
of random-exploration trajectories. Episodes record the ``pair`` and the
realised ``outcome``, so one trajectory replays under either keying:
``replay(localizer, key_index(world, reward_key, pair, outcome), reward)``.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from btlt_ppl.envs.grid import NUM_ACTIONS, EnvParams, GridWorld
from btlt_ppl.envs.keys import check_reward_key, key_index
from btlt_ppl.envs.suites import TaskSuite
from btlt_ppl.inference import Localizer, LocalizerState
from btlt_ppl.inference.checks import check_count, check_in_open_interval, check_positive
from btlt_ppl.inference.localizer import METHODS
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats
from btlt_ppl.inference.novelty import check_correction
from btlt_ppl.inference.priors import across_library_prior
from btlt_ppl.learning.active import (
    ACTIVE_POLICIES,
    SEED_AXIS,
    ActiveModel,
    act,
    build_active_model,
    init_plan,
)
from btlt_ppl.learning.agents import greedy_action, random_action
from btlt_ppl.learning.library import TaskLibrary

__all__ = [
    "POLICIES",
    "RECORDS",
    "FinalRecord",
    "StepRecord",
    "localization_scan",
    "make_localizer",
    "NOVELTY_FIELDS",
    "NoveltyReplay",
    "default_workers",
    "replay",
    "replay_novelty",
    "replay_state",
    "run_localization",
]

POLICIES = ("random", "task_switching") + ACTIVE_POLICIES
#: What a rollout records: every step, every ``record_every``-th step, or the end only.
RECORDS = ("full", "thinned", "final")


class StepRecord(NamedTuple):
    """What one world step records (each field gains leading seed/step axes).

    ``pair`` is the flat :math:`sA + a` of the step and ``outcome`` its
    realised outcome :math:`k` (0 intended, 1 and 2 slipped); in a
    :func:`replay`, which knows neither, ``pair`` is the key fed to the
    localizer and ``outcome`` is -1.
    """

    pair: jnp.ndarray
    outcome: jnp.ndarray
    reward: jnp.ndarray
    done: jnp.ndarray
    probs_btlt: jnp.ndarray
    probs_trivial: jnp.ndarray
    probs_generative: jnp.ndarray
    mse_best: jnp.ndarray
    novel: jnp.ndarray


class FinalRecord(NamedTuple):
    """What ``record="final"`` keeps: the last step's record and when each method's answer settled.

    ``settle_step`` is ``[4]``, in the order of ``METHODS`` (BTLT, Trivial
    Bayes, generative, MSE): the first step (1-based) from which the
    method's most probable task (MSE's argmin) equals its final one, so it
    equals ``validation.kit.settle_step(best == target)`` wherever the final
    answer is the target.
    """

    final: StepRecord
    settle_step: jnp.ndarray


def _check_methods(methods) -> tuple:
    """``methods`` as a tuple in :data:`METHODS` order; ValueError unless a non-empty subset of it."""
    methods = (methods,) if isinstance(methods, str) else tuple(methods)
    if not methods or not set(methods) <= set(METHODS):
        raise ValueError(f"methods must be a non-empty subset of {METHODS}; got {methods!r}")
    return tuple(m for m in METHODS if m in methods)


def _best_tasks(localizer: Localizer, state: LocalizerState, methods=METHODS):
    """Each method's best task, in :data:`METHODS` order; -1 for a method not in ``methods``."""
    return jnp.stack(
        [localizer.best_task(state, m) if m in methods else jnp.asarray(-1) for m in METHODS]
    ).astype(jnp.int32)


def _check_record(record, record_every, num_steps) -> None:
    """Raise unless ``record`` is one of :data:`RECORDS` and ``record_every`` divides ``num_steps``.

    Raises
    ------
    ValueError
        On an unknown ``record``, or for ``"thinned"`` a ``record_every`` that
        is not an integer in ``[1, num_steps]`` dividing ``num_steps``.
    """
    if record not in RECORDS:
        raise ValueError(f"record must be one of {RECORDS}; got {record!r}")
    if record == "thinned" and (
        isinstance(record_every, bool)
        or not isinstance(record_every, (int, np.integer))
        or not 1 <= record_every <= num_steps
        or num_steps % record_every
    ):
        raise ValueError(
            f"record_every must be an integer in [1, {num_steps}] that divides num_steps={num_steps}; "
            f"got {record_every!r}"
        )


def make_localizer(
    library: TaskLibrary,
    target_prior: NormalGamma | None = None,
    prior_tau="moment",
    log_prior=None,
    min_samples: int = 1,
    confidence: float = 0.95,
    novelty_min_samples: int = 7,
    statistic: str = "sample_mean",
) -> Localizer:
    r"""The :class:`Localizer` of ``library``, with the across-library target prior by default.

    ``prior_tau`` is the pseudo-count :math:`\tau_0` of
    :func:`~btlt_ppl.inference.priors.across_library_prior`, used when ``target_prior``
    is not given. ``statistic`` is what BTLT and the novelty test score
    (:mod:`btlt_ppl.inference`): the target's sample mean by default, its
    posterior mean under the target prior for the paper's literal reading.
    """
    post = NormalGamma(*(jnp.asarray(x) for x in library.posterior))
    if target_prior is None:
        target_prior = across_library_prior(post, tau=prior_tau)
    return Localizer.build(
        post,
        target_prior,
        log_prior=log_prior,
        min_samples=min_samples,
        confidence=confidence,
        novelty_min_samples=novelty_min_samples,
        statistic=statistic,
    )


def _record(localizer: Localizer, state: LocalizerState, pair, outcome, reward, done, methods=METHODS) -> StepRecord:
    zeros = jnp.zeros(localizer.num_tasks, state.log_lik_btlt.dtype)

    def post(method):
        return localizer.posterior(state, method) if method in methods else zeros

    return StepRecord(
        pair=pair,
        outcome=outcome,
        reward=reward,
        done=done,
        probs_btlt=post("btlt"),
        probs_trivial=post("trivial_bayes"),
        probs_generative=post("generative"),
        mse_best=localizer.best_task(state, "mse") if "mse" in methods else jnp.int32(-1),
        novel=localizer.is_novel(state),
    )


def localization_scan(
    key,
    world: GridWorld,
    params: EnvParams,
    localizer: Localizer,
    q_values,
    num_steps: int,
    policy: str = "random",
    epsilon=0.1,
    reward_key: str = "pair",
    record: str = "full",
    record_every: int = 1,
    active: ActiveModel | None = None,
    axis_name=None,
    methods=METHODS,
) -> StepRecord | FinalRecord:
    """One agent, ``num_steps`` world steps in the target task ``params``; pure and jittable.

    ``policy="random"`` draws actions uniformly; ``"task_switching"`` acts
    greedily on ``q_values[g]`` with :math:`g` the current BTLT argmax, and a
    uniform action with probability ``epsilon``; the information-directed
    policies of :mod:`btlt_ppl.learning.active` act on ``active`` and the
    generative posterior (``axis_name``: the name of a ``vmap`` over seeds
    around this scan, if any; :func:`~btlt_ppl.learning.active.act`). ``reward_key`` must be the
    keying of ``localizer``'s library. Keys per step:
    ``key_reset`` for the first start, then per step
    ``key_action, key_step = split(key_t)``.

    ``record`` (:data:`RECORDS`, static) chooses what is kept: ``"full"`` a
    :class:`StepRecord` per step; ``"thinned"`` one for every
    ``record_every``-th step (steps ``k, 2k, ...``, each with that step's
    pair, reward and posteriors); ``"final"`` a :class:`FinalRecord`. The
    world, the keys and the localizer's state are the same in all three, so
    the recorded steps agree bit for bit.

    ``methods`` (static, a subset of :data:`~btlt_ppl.inference.localizer.METHODS`)
    are the methods whose posteriors and settle steps are recorded; the
    others' fields are zeros (a best task or settle step of -1 and 1). XLA
    then drops their running sums from the loop, so ``("btlt",)`` steps
    fastest; the statistics, the novelty test and whatever the policy acts
    on are always computed, and a recorded method's numbers do not depend on
    which others are recorded.

    Raises
    ------
    ValueError
        On a bad ``record`` or ``record_every`` (:func:`_check_record`), or
        ``methods`` that are not a non-empty subset of ``METHODS``.
    """
    _check_record(record, record_every, num_steps)
    methods = _check_methods(methods)
    key_reset, key_steps = jax.random.split(key)
    obs, env_state = world.reset(key_reset, params)

    def step(carry, key_t):
        obs, env_state, loc_state, plan_state = carry
        key_action, key_step = jax.random.split(key_t)
        if policy == "random":
            action = random_action(key_action)
        elif policy == "task_switching":
            g = localizer.best_task(loc_state, "btlt")
            action = greedy_action(q_values[g], obs, key_action, epsilon)
        else:
            probs = localizer.posterior(loc_state, "generative")
            action, plan_state = act(key_action, active, plan_state, obs, probs, policy, axis_name)
        next_obs, env_state, reward, done, info = world.step_auto_reset(
            key_step, env_state, action, params
        )
        pair = obs * NUM_ACTIONS + action
        outcome = info["outcome"]
        loc_state = localizer.update(loc_state, key_index(world, reward_key, pair, outcome), reward)
        return (next_obs, env_state, loc_state, plan_state), (pair, outcome, reward, done)

    def recorded_step(carry, key_t):
        carry, (pair, outcome, reward, done) = step(carry, key_t)
        return carry, _record(localizer, carry[2], pair, outcome, reward, done, methods)

    keys = jax.random.split(key_steps, num_steps)
    loc_state = localizer.init()
    plan_state = ()
    if policy in ACTIVE_POLICIES:
        plan_state = init_plan(active, localizer.posterior(loc_state, "generative"), policy)
    carry = (obs, env_state, loc_state, plan_state)
    if record == "full":
        return jax.lax.scan(recorded_step, carry, keys)[1]
    if record == "thinned":

        def block(carry, block_keys):
            carry, _ = jax.lax.scan(lambda c, k: (step(c, k)[0], None), carry, block_keys[:-1])
            return recorded_step(carry, block_keys[-1])

        blocks = keys.reshape(num_steps // record_every, record_every, *keys.shape[1:])
        return jax.lax.scan(block, carry, blocks)[1]

    def settling_step(carry_settle, xs):
        carry, best, since = carry_settle
        key_t, t = xs
        carry, _ = step(carry, key_t)
        new_best = _best_tasks(localizer, carry[2], methods)
        since = jnp.where(new_best == best, since, t)
        return (carry, new_best, since), None

    best = jnp.full(len(METHODS), -1, jnp.int32)
    since = jnp.ones(len(METHODS), jnp.int32)
    steps = jnp.arange(1, num_steps + 1, dtype=jnp.int32)
    (carry, best, since), _ = jax.lax.scan(settling_step, (carry, best, since), (keys[:-1], steps[:-1]))
    # The last step is taken apart so that its record is the full one.
    carry, final = recorded_step(carry, keys[-1])
    since = jnp.where(_best_tasks(localizer, carry[2], methods) == best, since, num_steps)
    return FinalRecord(final=final, settle_step=since)


@partial(
    jax.jit, static_argnames=("world", "num_steps", "policy", "reward_key", "record", "record_every", "methods")
)
def _batched_scan(
    keys, world, params, localizer, q_values, num_steps, policy, epsilon, reward_key, record, record_every, active,
    methods=METHODS,
):
    run = partial(
        localization_scan,
        methods=methods,
        world=world,
        num_steps=num_steps,
        policy=policy,
        reward_key=reward_key,
        record=record,
        record_every=record_every,
    )

    def one(key):
        return run(
            key, params=params, localizer=localizer, q_values=q_values, epsilon=epsilon, active=active, axis_name=SEED_AXIS
        )

    return jax.vmap(one, axis_name=SEED_AXIS)(keys)


def default_workers(policy: str = "random") -> int:
    """The default ``workers`` of :func:`run_localization`: the CPU cores on the CPU backend for ``policy`` "random" or "task_switching", else 1."""
    if jax.default_backend() != "cpu" or policy in ACTIVE_POLICIES:
        return 1
    # The cores this process may run on (a container's share), not the machine's.
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, cores or 1)


def _in_chunks(keys, workers: int, static: dict, dynamic: dict):
    """:func:`_batched_scan` of ``keys`` as ``workers`` equal chunks of the seed axis on as many threads, joined as NumPy arrays.

    The last chunk is padded with copies of the last key (their results are
    dropped), so that every chunk has one shape and one compiled program. The
    first chunk is dispatched here, which compiles the program (or finds it in
    ``jit``'s cache) before the threads dispatch the others.
    """
    num_seeds = keys.shape[0]
    run = partial(_batched_scan, **static, **dynamic)
    if workers <= 1:
        return jax.tree.map(np.asarray, run(keys))
    size = -(-num_seeds // workers)
    chunks = [keys[index] for index in np.minimum(np.arange(size * workers), num_seeds - 1).reshape(workers, size)]
    first = run(chunks[0])
    with ThreadPoolExecutor(workers - 1) as pool:
        rest = list(pool.map(lambda chunk: jax.block_until_ready(run(chunk)), chunks[1:]))
    return jax.tree.map(lambda *x: np.concatenate([np.asarray(y) for y in x])[:num_seeds], first, *rest)


def replay(localizer: Localizer, pairs, rewards) -> StepRecord:
    """Feed recorded keys ``pairs`` and ``rewards`` (``[steps]``) to ``localizer``; vmap it freely.

    ``pairs`` are the localizer's flat keys: the recorded pairs for a
    pair-keyed library, :func:`~btlt_ppl.envs.keys.key_index` of the recorded
    pairs and outcomes for a transition-keyed one. Jitted; concrete arguments
    are checked before tracing (under a caller's ``vmap`` or ``jit`` they are
    tracers: check them first with :meth:`Localizer.check_inputs`).

    Raises
    ------
    TypeError
        When ``localizer`` is not a :class:`Localizer` or ``pairs`` are not integers.
    ValueError
        When a concrete key lies outside ``[0, P)``, a reward is not finite, or
        the two shapes differ.
    """
    if not isinstance(localizer, Localizer):
        raise TypeError(f"localizer must be a Localizer; got {type(localizer).__name__}")
    localizer.check_inputs(pairs, rewards)
    return _replay(localizer, pairs, rewards)


@jax.jit
def _replay(localizer: Localizer, pairs, rewards) -> StepRecord:

    def body(state, xs):
        pair, reward = xs
        state = localizer.update(state, pair, reward)
        no_outcome = jnp.full((), -1, jnp.int32)
        return state, _record(localizer, state, pair, no_outcome, reward, jnp.zeros((), bool))

    _, records = jax.lax.scan(body, localizer.init(), (pairs, rewards))
    return records


def replay_state(localizer: Localizer, pairs, rewards) -> LocalizerState:
    """The localizer's state after the recorded keys ``pairs`` and ``rewards`` ``[steps]``: :func:`replay` without its records.

    Raises
    ------
    TypeError, ValueError
        As :func:`replay`, for concrete ``pairs`` and ``rewards``.
    """
    if not isinstance(localizer, Localizer):
        raise TypeError(f"localizer must be a Localizer; got {type(localizer).__name__}")
    localizer.check_inputs(pairs, rewards)

    def body(state, xs):
        return localizer.update(state, *xs), None

    return jax.lax.scan(body, localizer.init(), (pairs, rewards))[0]


#: The :class:`Localizer` fields that set its running novelty test, which
#: :func:`replay_novelty` varies (with the static ``correction``).
NOVELTY_FIELDS = ("critical_value", "novelty_min_samples", "pair_level")


class NoveltyReplay(NamedTuple):
    """What :func:`replay_novelty` returns.

    Parameters
    ----------
    flags : tuple of bool arrays
        One ``[settings, steps]`` array per group of settings, in their order.
    prob_novel : array
        ``[steps]`` :meth:`Localizer.prob_novel` after each step (it does not
        depend on the novelty test).
    num_exceed : tuple of int arrays
        One ``[settings, n_tasks]`` array per group: each setting's
        :attr:`LocalizerState.num_exceed` after the last step.
    """

    flags: tuple
    prob_novel: jnp.ndarray
    num_exceed: tuple


def replay_novelty(localizer: Localizer, keys, rewards, settings) -> NoveltyReplay:
    r"""The running novelty flags of many test settings over one replay, at the cost of about one update per step.

    ``flags[g][k, t]`` equals ``replay(localizer.replace(**settings[g]_k), keys,
    rewards).novel[t]`` bit for bit: BTLT's most probable task :math:`g_t` does
    not depend on the novelty test, so one :meth:`Localizer.update` per step
    serves every setting, and each setting keeps its own integer count
    :math:`e_k \leftarrow e_k + r_k(\mathrm{new}) - r_k(\mathrm{old})` of the
    updated key's :meth:`Localizer.rejections`, flagging :math:`e_k[g_t] > 0`.
    The key's contrast is computed once per step for all settings of a group.

    Parameters
    ----------
    localizer : Localizer
    keys : int array
        ``[steps]`` flat keys, as for :func:`replay`.
    rewards : float array
        ``[steps]`` rewards.
    settings : sequence of mappings
        Groups of settings. Each maps names of :data:`NOVELTY_FIELDS` to
        arrays that broadcast to one ``[K]`` axis (setting :math:`k` takes
        entry :math:`k` of each), and may name a ``"correction"`` (static; the
        localizer's own by default).

    Raises
    ------
    TypeError
        When ``localizer`` is not a :class:`Localizer`.
    ValueError
        On a concrete key or reward that :func:`replay` refuses, a group that
        names a field outside :data:`NOVELTY_FIELDS` and ``"correction"`` or
        none of them, fields that do not broadcast to one axis, or an unknown
        ``correction``.
    """
    if not isinstance(localizer, Localizer):
        raise TypeError(f"localizer must be a Localizer; got {type(localizer).__name__}")
    localizer.check_inputs(keys, rewards)
    fields, corrections = [], []
    for i, group in enumerate(settings):
        group = dict(group)
        correction = group.pop("correction", localizer.correction)
        check_correction(correction)
        unknown = sorted(set(group) - set(NOVELTY_FIELDS))
        if unknown or not group:
            raise ValueError(
                f"settings[{i}] must vary some of {NOVELTY_FIELDS} (and may name 'correction'); got {sorted(group)}"
            )
        try:
            arrays = jnp.broadcast_arrays(*(jnp.asarray(v) for v in group.values()))
        except ValueError as err:
            raise ValueError(f"settings[{i}]'s fields must broadcast to one shape: {err}") from None
        if arrays[0].ndim != 1:
            raise ValueError(f"settings[{i}]'s fields must broadcast to one [K] axis; got shape {arrays[0].shape}")
        fields.append(dict(zip(group, arrays)))
        corrections.append(correction)
    return _replay_novelty(localizer, keys, rewards, fields, tuple(corrections))


@partial(jax.jit, static_argnames="corrections")
def _replay_novelty(localizer: Localizer, keys, rewards, fields, corrections) -> NoveltyReplay:

    def deltas(key, old, new):
        out = []
        for correction, group in zip(corrections, fields):
            def one(values, correction=correction):
                setting = localizer.replace(correction=correction, **values)
                return setting.rejections(key, new) - setting.rejections(key, old)

            out.append(jax.vmap(one)(group))
        return out

    def body(carry, xs):
        state, counts = carry
        key, reward = xs
        old = RewardStats(*(x[key] for x in state.stats))
        state = localizer.update(state, key, reward)
        new = RewardStats(*(x[key] for x in state.stats))
        counts = [c + d for c, d in zip(counts, deltas(key, old, new))]
        best = localizer.best_task(state)
        return (state, counts), (tuple(c[:, best] > 0 for c in counts), localizer.prob_novel(state))

    counts = [jnp.zeros((len(next(iter(g.values()))), localizer.num_tasks), jnp.int32) for g in fields]
    (_, counts), (flags, prob_novel) = jax.lax.scan(body, (localizer.init(), counts), (keys, rewards))
    return NoveltyReplay(tuple(f.T for f in flags), prob_novel, tuple(counts))


def _target_params(library: TaskLibrary, world: GridWorld, target):
    if isinstance(target, (int, np.integer)) and not isinstance(target, bool):
        if not 0 <= target < library.num_tasks:
            raise ValueError(
                f"target must be a task index in [0, {library.num_tasks}) or EnvParams; got {target}"
            )
        return library.task(int(target)), int(target)
    if isinstance(target, TaskSuite):
        if target.world != world:
            raise ValueError(
                f"target comes from a {target.world.width} x {target.world.height} world with goals "
                f"{target.world.goals}, not the library's {world.width} x {world.height} world with goals {world.goals}"
            )
        if target.num_tasks != 1:
            raise ValueError(f"a TaskSuite target must hold one task; got {target.num_tasks}")
        target = target.task(0)
    if isinstance(target, EnvParams):
        world.check_params(target, batched=False)
        slip = np.asarray(target.slip)
        if float(slip) != library.slip:
            raise ValueError(
                f"target slip {float(slip)} differs from the library's {library.slip}: not an MGMDP"
            )
        return jax.tree.map(jnp.asarray, target), -1
    raise TypeError(f"target must be a task index (int), EnvParams or a one-task TaskSuite; got {type(target).__name__}")


def run_localization(
    library: TaskLibrary,
    world: GridWorld | None,
    target,
    num_steps: int,
    num_seeds: int,
    policy: str = "random",
    methods=METHODS,
    key=None,
    *,
    epsilon: float = 0.1,
    target_prior: NormalGamma | None = None,
    prior_tau="moment",
    log_prior=None,
    min_samples: int = 1,
    confidence: float = 0.95,
    novelty_min_samples: int = 7,
    statistic: str = "sample_mean",
    reward_key: str | None = None,
    record: str = "full",
    record_every: int = 1,
    info_lambda: float = 1.0,
    replan_tv: float = 0.1,
    replan_every: int = 100,
    workers: int | None = None,
) -> xr.Dataset:
    """Localize ``target`` from ``num_seeds`` independent agents of ``num_steps`` world steps.

    Parameters
    ----------
    library : TaskLibrary
        The learned tasks.
    world : GridWorld or None
        The shared world; ``None`` takes ``library.world``.
    target : int, EnvParams or TaskSuite
        A library index, or a task not in the library (same world and slip);
        a one-task :class:`~btlt_ppl.envs.suites.TaskSuite` carries its world,
        which must be the library's (bare EnvParams are checked against the
        world's goal count only).
    num_steps, num_seeds : int
        Sizes.
    policy : {"random", "task_switching", "info_greedy", "info_planned", "info_reward", "oracle"}
        How the agent acts while localizing (:mod:`btlt_ppl.learning.active`;
        ``"oracle"`` needs a library ``target``). Seeds are vmapped.
    methods : sequence of {"btlt", "trivial_bayes", "generative", "mse"}
        Which methods to compute and keep in the dataset. The others are not
        computed (:func:`localization_scan`): ``("btlt",)`` is the cheapest
        rollout, and a method's numbers are the same whichever others run
        beside it.
    key : jax.random key
        Required. Seed ``j`` uses ``jax.random.split(key, num_seeds)[j]``.
    epsilon : float
        Exploration rate of task switching.
    target_prior, prior_tau, log_prior, min_samples, confidence, novelty_min_samples, statistic
        Localizer settings (:func:`make_localizer`).
    reward_key : {"pair", "transition"}, optional
        What the statistics are conditioned on (:mod:`btlt_ppl.envs.keys`); it must
        be the library's (build it with
        :func:`~btlt_ppl.learning.library.build_library`'s ``reward_key``), which is
        also the default.
    record : {"full", "thinned", "final"}
        What is kept (:func:`localization_scan`): every step, every
        ``record_every``-th step, or the last step and the settle steps.
    record_every : int
        The thinning of ``record="thinned"``; it must divide ``num_steps``.
    info_lambda, replan_tv, replan_every
        Settings of the information-directed policies
        (:func:`~btlt_ppl.learning.active.build_active_model`).
    workers : int, optional
        Split the seeds into this many equal chunks, run at once on as many
        threads (XLA releases the GIL, and one rollout of small per-step ops
        keeps about one core busy). Default (:func:`default_workers`): the
        number of CPU cores when JAX computes on the CPU and the policy is
        ``"random"`` or ``"task_switching"``; 1 on an accelerator and for the
        information-directed policies, whose planning already spreads over the
        cores (two chunks at once made the active suite 4 times slower).
        Every seed computes alone, so the results are the same for every
        ``workers``.

    Returns
    -------
    xarray.Dataset
        Dims ``seed``, ``step``, ``task``: ``btlt``, ``trivial_bayes`` and
        ``generative`` (P(T_i) after each step; ``generative`` is the exact
        posterior of the generative task-identity model,
        :func:`~btlt_ppl.inference.generative_log_likelihood`), ``mse_best`` (MSE's argmin), ``reward``,
        ``pair`` (:math:`sA + a`), ``outcome`` (the realised outcome :math:`k`),
        ``done`` (an absorbing goal was entered), ``novel`` (the BTLT novelty
        flag), with the settings in ``attrs`` (``target_index`` is -1 for a
        task outside the library; ``reward_key``). With ``record="thinned"``
        ``step`` holds ``record_every, 2 record_every, ...``; with
        ``record="final"`` there is no ``step`` dim, the variables are those
        of the last step, and ``settle_step_<method>`` (``seed``) is the first
        step from which that method's answer equals its final one
        (:class:`FinalRecord`).
    """
    if key is None:
        raise ValueError("key is required: pass jax.random.key(seed)")
    world = library.world if world is None else world
    if world != library.world:
        raise ValueError(
            "world differs from the library's world: tasks of one library share one world"
        )
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}; got {policy!r}")
    methods = _check_methods(methods)
    num_steps = check_count("num_steps", num_steps)
    num_seeds = check_count("num_seeds", num_seeds)
    check_in_open_interval("epsilon", epsilon, -1e-300, 1.0)
    if not isinstance(prior_tau, str):
        check_positive("prior_tau", prior_tau)
    reward_key = library.reward_key if reward_key is None else check_reward_key(reward_key)
    if reward_key != library.reward_key:
        raise ValueError(
            f"reward_key={reward_key!r} differs from the library's {library.reward_key!r}: "
            f"build the library with build_library(..., reward_key={reward_key!r})"
        )
    _check_record(record, record_every, int(num_steps))
    params, target_index = _target_params(library, world, target)
    if policy == "oracle" and target_index < 0:
        raise ValueError("policy='oracle' needs a library target (an index): it knows the task")
    active = None
    if policy in ACTIVE_POLICIES:
        active = build_active_model(
            library, target_index, info_lambda=info_lambda, replan_tv=replan_tv, replan_every=replan_every
        )
    localizer = make_localizer(
        library, target_prior, prior_tau, log_prior, min_samples, confidence, novelty_min_samples, statistic
    )
    workers = default_workers(policy) if workers is None else check_count("workers", workers)
    keys = jax.random.split(key, int(num_seeds))
    static = dict(
        world=world,
        num_steps=int(num_steps),
        policy=policy,
        reward_key=reward_key,
        record=record,
        record_every=int(record_every) if record == "thinned" else 1,
        methods=methods,
    )
    dynamic = dict(
        params=params, localizer=localizer, q_values=jnp.asarray(library.q_values), epsilon=epsilon, active=active
    )
    rec = _in_chunks(keys, min(int(workers), int(num_seeds)), static, dynamic)
    settle = {}
    if record == "final":
        settle = {
            f"settle_step_{method}": (("seed",), rec.settle_step[:, i])
            for i, method in enumerate(METHODS)
            if method in methods
        }
        rec = rec.final
    dims2 = ("seed",) if record == "final" else ("seed", "step")
    data = {
        "reward": (dims2, rec.reward),
        "pair": (dims2, rec.pair),
        "outcome": (dims2, rec.outcome),
        "done": (dims2, rec.done),
        "novel": (dims2, rec.novel),
    }
    if "btlt" in methods:
        data["btlt"] = (dims2 + ("task",), rec.probs_btlt)
    if "trivial_bayes" in methods:
        data["trivial_bayes"] = (dims2 + ("task",), rec.probs_trivial)
    if "generative" in methods:
        data["generative"] = (dims2 + ("task",), rec.probs_generative)
    if "mse" in methods:
        data["mse_best"] = (dims2, rec.mse_best)
    data.update(settle)
    coords = {"seed": np.arange(num_seeds), "task": list(library.names)}
    if record == "full":
        coords["step"] = np.arange(1, num_steps + 1)
    elif record == "thinned":
        coords["step"] = np.arange(record_every, num_steps + 1, record_every)
    attrs = {
        "policy": policy,
        "target_index": target_index,
        "slip": library.slip,
        "epsilon": float(epsilon),
        "prior_tau": str(prior_tau),
        "min_samples": int(min_samples),
        "confidence": float(confidence),
        "novelty_min_samples": int(novelty_min_samples),
        "statistic": statistic,
        "reward_key": reward_key,
        "record": record,
    }
    if record == "thinned":
        attrs["record_every"] = int(record_every)
    if active is not None:
        attrs.update(info_lambda=float(info_lambda), replan_tv=float(replan_tv), replan_every=int(replan_every))
    return xr.Dataset(data, coords=coords, attrs=attrs)
