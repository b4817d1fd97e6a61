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

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from btlt_ppl.envs.grid import NUM_ACTIONS, EnvParams, GridWorld
from btlt_ppl.envs.keys import check_reward_key, key_index
from btlt_ppl.inference import Localizer, LocalizerState
from btlt_ppl.inference.checks import check_in_open_interval, check_positive
from btlt_ppl.inference.normal_gamma import NormalGamma
from btlt_ppl.inference.priors import across_library_prior
from btlt_ppl.learning.active import (
    ACTIVE_POLICIES,
    PLANNED_POLICIES,
    ActiveModel,
    act,
    build_active_model,
    init_plan,
)
from btlt_ppl.learning.agents import greedy_action, random_action
from btlt_ppl.learning.library import TaskLibrary

__all__ = [
    "POLICIES",
    "StepRecord",
    "localization_scan",
    "make_localizer",
    "replay",
    "run_localization",
]

POLICIES = ("random", "task_switching") + ACTIVE_POLICIES
METHODS = ("btlt", "trivial_bayes", "generative", "mse")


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
    """The :class:`Localizer` of ``library``, with the across-library target prior by default.

    ``prior_tau`` is the pseudo-count :math:`\\tau_0` of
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


def _record(localizer: Localizer, state: LocalizerState, pair, outcome, reward, done) -> StepRecord:
    return StepRecord(
        pair=pair,
        outcome=outcome,
        reward=reward,
        done=done,
        probs_btlt=localizer.posterior(state, "btlt"),
        probs_trivial=localizer.posterior(state, "trivial_bayes"),
        probs_generative=localizer.posterior(state, "generative"),
        mse_best=localizer.best_task(state, "mse"),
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
    active: ActiveModel | None = None,
) -> StepRecord:
    """One agent, ``num_steps`` world steps in the target task ``params``; pure and jittable.

    ``policy="random"`` draws actions uniformly; ``"task_switching"`` acts
    greedily on ``q_values[g]`` with :math:`g` the current BTLT argmax, and a
    uniform action with probability ``epsilon``; the information-directed
    policies of :mod:`btlt_ppl.learning.active` act on ``active`` and the
    generative posterior. ``reward_key`` must be the
    keying of ``localizer``'s library. Keys per step:
    ``key_reset`` for the first start, then per step
    ``key_action, key_step = split(key_t)``.
    """
    key_reset, key_steps = jax.random.split(key)
    obs, env_state = world.reset(key_reset, params)

    def body(carry, key_t):
        obs, env_state, loc_state, plan_state = carry
        key_action, key_step = jax.random.split(key_t)
        if policy == "random":
            action = random_action(key_action)
        elif policy == "task_switching":
            g = localizer.best_task(loc_state, "btlt")
            action = greedy_action(q_values[g], obs, key_action, epsilon)
        else:
            probs = localizer.posterior(loc_state, "generative")
            action, plan_state = act(key_action, active, plan_state, obs, probs, policy)
        next_obs, env_state, reward, done, info = world.step_auto_reset(
            key_step, env_state, action, params
        )
        pair = obs * NUM_ACTIONS + action
        outcome = info["outcome"]
        loc_state = localizer.update(loc_state, key_index(world, reward_key, pair, outcome), reward)
        return (next_obs, env_state, loc_state, plan_state), _record(
            localizer, loc_state, pair, outcome, reward, done
        )

    loc_state = localizer.init()
    plan_state = ()
    if policy in ACTIVE_POLICIES:
        plan_state = init_plan(active, localizer.posterior(loc_state, "generative"), policy)
    keys = jax.random.split(key_steps, num_steps)
    _, records = jax.lax.scan(body, (obs, env_state, loc_state, plan_state), keys)
    return records


@partial(jax.jit, static_argnames=("world", "num_steps", "policy", "reward_key"))
def _batched_scan(keys, world, params, localizer, q_values, num_steps, policy, epsilon, reward_key, active):
    run = partial(
        localization_scan, world=world, num_steps=num_steps, policy=policy, reward_key=reward_key
    )

    def one(key):
        return run(key, params=params, localizer=localizer, q_values=q_values, epsilon=epsilon, active=active)

    # A planned policy replans under lax.cond, which vmap would turn into running both branches every step.
    return jax.lax.map(one, keys) if policy in PLANNED_POLICIES else jax.vmap(one)(keys)


@jax.jit
def replay(localizer: Localizer, pairs, rewards) -> StepRecord:
    """Feed recorded keys ``pairs`` and ``rewards`` (``[steps]``) to ``localizer``; vmap it freely.

    ``pairs`` are the localizer's flat keys: the recorded pairs for a
    pair-keyed library, :func:`~btlt_ppl.envs.keys.key_index` of the recorded
    pairs and outcomes for a transition-keyed one.
    """

    def body(state, xs):
        pair, reward = xs
        state = localizer.update(state, pair, reward)
        no_outcome = jnp.full((), -1, jnp.int32)
        return state, _record(localizer, state, pair, no_outcome, reward, jnp.zeros((), bool))

    _, records = jax.lax.scan(body, localizer.init(), (pairs, rewards))
    return records


def _target_params(library: TaskLibrary, world: GridWorld, target):
    if isinstance(target, (int, np.integer)) and not isinstance(target, bool):
        if not 0 <= target < library.num_tasks:
            raise ValueError(
                f"target must be a task index in [0, {library.num_tasks}) or EnvParams; got {target}"
            )
        return library.task(int(target)), int(target)
    if isinstance(target, EnvParams):
        slip = np.asarray(target.slip)
        if slip.shape != () or np.asarray(target.goal_mean).shape != (world.num_goals,):
            raise ValueError(
                f"target EnvParams must be one task of this world: scalar slip and {world.num_goals} goals; "
                f"got slip shape {slip.shape}, goal_mean shape {np.asarray(target.goal_mean).shape}"
            )
        if float(slip) != library.slip:
            raise ValueError(
                f"target slip {float(slip)} differs from the library's {library.slip}: not an MGMDP"
            )
        return jax.tree.map(jnp.asarray, target), -1
    raise TypeError(f"target must be a task index (int) or EnvParams; got {type(target).__name__}")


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
    info_lambda: float = 1.0,
    replan_tv: float = 0.1,
    replan_every: int = 100,
) -> xr.Dataset:
    """Localize ``target`` from ``num_seeds`` independent agents of ``num_steps`` world steps.

    Parameters
    ----------
    library : TaskLibrary
        The learned tasks.
    world : GridWorld or None
        The shared world; ``None`` takes ``library.world``.
    target : int or EnvParams
        A library index, or a task not in the library (same world and slip).
    num_steps, num_seeds : int
        Sizes.
    policy : {"random", "task_switching", "info_greedy", "info_planned", "info_reward", "oracle"}
        How the agent acts while localizing (:mod:`btlt_ppl.learning.active`;
        ``"oracle"`` needs a library ``target``). Seeds are vmapped, and
        mapped one after another for the planned policies.
    methods : sequence of {"btlt", "trivial_bayes", "generative", "mse"}
        Which results to keep in the dataset (all are computed: they share
        one pass).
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
    info_lambda, replan_tv, replan_every
        Settings of the information-directed policies
        (:func:`~btlt_ppl.learning.active.build_active_model`).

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
        task outside the library; ``reward_key``).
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
    methods = tuple(methods)
    unknown = set(methods) - set(METHODS)
    if unknown or not methods:
        raise ValueError(f"methods must be a non-empty subset of {METHODS}; got {methods!r}")
    for name, value in (("num_steps", num_steps), ("num_seeds", num_seeds)):
        if isinstance(value, bool) or int(value) != value or value < 1:
            raise ValueError(f"{name} must be an integer >= 1; got {value!r}")
    check_in_open_interval("epsilon", epsilon, -1e-300, 1.0)
    if not isinstance(prior_tau, str):
        check_positive("prior_tau", prior_tau)
    reward_key = library.reward_key if reward_key is None else check_reward_key(reward_key)
    if reward_key != library.reward_key:
        raise ValueError(
            f"reward_key={reward_key!r} differs from the library's {library.reward_key!r}: "
            f"build the library with build_library(..., reward_key={reward_key!r})"
        )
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
    keys = jax.random.split(key, int(num_seeds))
    rec = _batched_scan(
        keys,
        world,
        params,
        localizer,
        jnp.asarray(library.q_values),
        int(num_steps),
        policy,
        epsilon,
        reward_key,
        active,
    )
    rec = jax.tree.map(np.asarray, rec)
    dims2 = ("seed", "step")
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
    coords = {
        "seed": np.arange(num_seeds),
        "step": np.arange(1, num_steps + 1),
        "task": list(library.names),
    }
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
    }
    if active is not None:
        attrs.update(info_lambda=float(info_lambda), replan_tv=float(replan_tv), replan_every=int(replan_every))
    return xr.Dataset(data, coords=coords, attrs=attrs)
