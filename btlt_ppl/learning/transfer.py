r"""Automatic transfer to a novel task from its most similar library task (SPEC section 7).

The paper's future work: once BTLT has decided that the target is not in the
library, start learning it from the library task it resembles most instead
of from scratch. Three steps, each a pure function:

1. **Localize** (:func:`localize`): random exploration of the target for a
   few hundred steps through the anytime :class:`~btlt_ppl.inference.Localizer`.
2. **Choose the source** (:func:`choose_source`): when the Bayesian novelty
   posterior says novel, :math:`P(T_{n+1} \mid \mathrm{data}) > 1/2` (the
   Bayes decision under 0-1 loss), the source is the library task nearest to
   the partly learned target in the BTLT distance
   (:func:`~btlt_ppl.inference.similarity.task_distance`, weighted per pair by
   :func:`~btlt_ppl.inference.similarity.informativeness`); otherwise it is BTLT's most
   probable task, whose policy is then simply reused.
3. **Learn** (:func:`q_learning_from`): epsilon-greedy Q-learning whose
   Q-table starts at the source's :math:`Q^*` (:func:`~btlt_ppl.learning.agents.q_learning`
   with ``q_init``).

:func:`localize_and_transfer` runs all three in one jitted call, vmapped over
seeds; the localization steps are part of the reward trace, so a comparison
with learning from scratch charges transfer for the time it spent deciding.
Starting from a dissimilar task's :math:`Q^*` can be worse than from zeros
(negative transfer): its greedy policy heads for the wrong goal until the
Q-values there are unlearned.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from btlt_ppl.envs.grid import EnvParams, GridWorld
from btlt_ppl.envs.keys import key_index
from btlt_ppl.inference import Localizer, LocalizerState
from btlt_ppl.inference.checks import check_count, check_real
from btlt_ppl.inference.normal_gamma import NormalGamma
from btlt_ppl.inference.similarity import target_distances
from btlt_ppl.learning.agents import QLearningResult, q_learning
from btlt_ppl.learning.library import TaskLibrary
from btlt_ppl.learning.rollout import localization_scan, make_localizer, replay_state

__all__ = [
    "NOVEL_THRESHOLD",
    "TransferChoice",
    "TransferRun",
    "choose_source",
    "localize_and_transfer",
    "q_learning_from",
]

#: The target counts as novel when :math:`P(T_{n+1} \mid \mathrm{data})`
#: exceeds this: the Bayes decision under 0-1 loss.
NOVEL_THRESHOLD = 0.5


class TransferChoice(NamedTuple):
    r"""Which library task a target's learning starts from.

    Parameters
    ----------
    source : int array
        The chosen library task.
    is_novel : bool array
        :math:`P(T_{n+1} \mid \mathrm{data}) >` :data:`NOVEL_THRESHOLD`.
    prob_novel : array
        :math:`P(T_{n+1} \mid \mathrm{data})`.
    best_task : int array
        BTLT's most probable library task.
    distance : array
        ``[n_tasks]`` :func:`target_distances`.
    """

    source: jnp.ndarray
    is_novel: jnp.ndarray
    prob_novel: jnp.ndarray
    best_task: jnp.ndarray
    distance: jnp.ndarray


class TransferRun(NamedTuple):
    """:func:`localize_and_transfer` per seed: the choice and the reward of every step ``[seeds, steps]``.

    The first ``num_localize_steps`` rewards are the random exploration's,
    the rest Q-learning's from the source; ``q`` holds the final Q-tables.
    """

    choice: TransferChoice
    reward: jnp.ndarray
    q: jnp.ndarray


def _flat(library: NormalGamma, num_pairs: int) -> NormalGamma:
    num_tasks = np.broadcast_shapes(*(np.shape(x) for x in library))[0]
    shape = (num_tasks, num_pairs)
    return NormalGamma(*(jnp.broadcast_to(jnp.reshape(x, (num_tasks, -1)), shape) for x in library))


def choose_source(localizer: Localizer, state: LocalizerState, library: NormalGamma) -> TransferChoice:
    r"""The library task to start learning from: the nearest if the target is novel, else BTLT's argmax.

    Novel means :math:`P(T_{n+1} \mid \mathrm{data}) >` :data:`NOVEL_THRESHOLD`
    (:meth:`~btlt_ppl.inference.Localizer.prob_novel`); nearest is
    :math:`\arg\min_i D(k, i)` of :func:`target_distances`. Pure and jittable.

    Parameters
    ----------
    localizer : Localizer
        The localizer of ``library``.
    state : LocalizerState
        The target's state after localizing.
    library : NormalGamma
        The library's posteriors, ``[n_tasks, *key_shape]`` (flattened here
        in the localizer's pair order).
    """
    distance = target_distances(_flat(library, localizer.num_pairs), localizer.target_prior, state.stats)
    prob_novel = localizer.prob_novel(state)
    is_novel = prob_novel > NOVEL_THRESHOLD
    best = localizer.best_task(state)
    return TransferChoice(
        source=jnp.where(is_novel, jnp.argmin(distance), best),
        is_novel=is_novel,
        prob_novel=prob_novel,
        best_task=best,
        distance=distance,
    )


def q_learning_from(key, world: GridWorld, params: EnvParams, q_init, num_steps: int, **kwargs) -> QLearningResult:
    """:func:`~btlt_ppl.learning.agents.q_learning` of one seed per row of ``q_init`` ``[k, S, A]``, vmapped.

    Row ``j`` uses ``jax.random.split(key, k)[j]`` and starts from
    ``q_init[j]``, so scratch (zeros) and transferred starts share their keys
    when stacked together. ``params`` may carry a leading ``[k]`` axis too (one
    target per row); ``kwargs`` go to ``q_learning`` (``epsilon``,
    ``learning_rate``, ``gamma``). Returns fields with a leading ``[k]`` axis.

    Raises
    ------
    ValueError
        When ``q_init`` is not ``[k, S, A]`` or ``params`` has a batch axis of
        another length.
    """
    q_init = jnp.asarray(q_init)
    shape = (world.num_states, world.num_actions)
    if q_init.ndim != 3 or q_init.shape[1:] != shape:
        raise ValueError(f"q_init must have shape [k, {shape[0]}, {shape[1]}]; got {q_init.shape}")
    batched = np.ndim(params.slip) == 1
    if batched and np.shape(params.slip)[0] != q_init.shape[0]:
        raise ValueError(
            f"params has {np.shape(params.slip)[0]} tasks but q_init has {q_init.shape[0]} rows"
        )
    keys = jax.random.split(key, q_init.shape[0])

    def one(key, p, q):
        out = q_learning(key, world, p, num_steps, 1, q_init=q, **kwargs)
        return jax.tree.map(lambda x: x[0], out)

    return jax.vmap(one, in_axes=(0, 0 if batched else None, 0))(keys, params, q_init)


# Q-learning checks its rates in Python, so they are static here (one compile per setting).
@partial(
    jax.jit,
    static_argnames=(
        "world", "reward_key", "num_localize_steps", "num_learn_steps", "epsilon", "learning_rate", "gamma"
    ),
)
def _localize_and_transfer(
    keys, world, reward_key, params, localizer, library, q_values, num_localize_steps, num_learn_steps,
    epsilon, learning_rate, gamma,
):
    def one(key):
        key_localize, key_learn = jax.random.split(key)
        rec = localization_scan(key_localize, world, params, localizer, q_values, num_localize_steps, "random")
        state = replay_state(localizer, key_index(world, reward_key, rec.pair, rec.outcome), rec.reward)
        choice = choose_source(localizer, state, library)
        learned = q_learning(
            key_learn, world, params, num_learn_steps, 1, epsilon, learning_rate, gamma, q_values[choice.source]
        )
        return TransferRun(choice, jnp.concatenate([rec.reward, learned.reward[0]]), learned.q[0])

    return jax.vmap(one)(keys)


def localize_and_transfer(
    key,
    library: TaskLibrary,
    params: EnvParams,
    num_localize_steps: int,
    num_learn_steps: int,
    num_seeds: int,
    *,
    epsilon=0.1,
    learning_rate=0.1,
    gamma=0.95,
    localizer: Localizer | None = None,
) -> TransferRun:
    r"""Localize the target by random exploration, choose a source, and Q-learn from its :math:`Q^*`.

    Seed ``j`` uses ``jax.random.split(key, num_seeds)[j]``, split into the
    localization's key and Q-learning's. Reward ``t`` of a seed is the
    world step ``t``'s, localization included.

    Parameters
    ----------
    key : PRNG key
    library : TaskLibrary
        The thoroughly learned tasks and their :math:`Q^*`.
    params : EnvParams
        One target task of ``library.world`` (same slip).
    num_localize_steps, num_learn_steps, num_seeds : int
        Sizes, each >= 1.
    epsilon, learning_rate, gamma : float
        Q-learning's (:func:`~btlt_ppl.learning.agents.q_learning`).
    localizer : Localizer, optional
        Default :func:`~btlt_ppl.learning.rollout.make_localizer` of ``library``.

    Returns
    -------
    TransferRun
        With a leading ``[num_seeds]`` axis.

    Raises
    ------
    ValueError
        On a count < 1, a probability outside [0, 1], ``gamma`` outside
        [0, 1), or a target of another slip.
    """
    for name, value in (
        ("num_localize_steps", num_localize_steps),
        ("num_learn_steps", num_learn_steps),
        ("num_seeds", num_seeds),
    ):
        check_count(name, value)
    for name, value in (("epsilon", epsilon), ("learning_rate", learning_rate)):
        if not 0 <= check_real(name, value) <= 1:
            raise ValueError(f"{name} must lie in [0, 1]; got {value!r}")
    if not 0 <= check_real("gamma", gamma) < 1:
        raise ValueError(f"gamma must lie in [0, 1); got {gamma!r}")
    library.world.check_params(params, batched=False)
    if float(np.asarray(params.slip)) != library.slip:
        raise ValueError(f"target slip {float(np.asarray(params.slip))} differs from the library's {library.slip}")
    localizer = make_localizer(library) if localizer is None else localizer
    post = NormalGamma(*(jnp.asarray(x) for x in library.posterior))
    return _localize_and_transfer(
        jax.random.split(key, num_seeds),
        library.world,
        library.reward_key,
        jax.tree.map(jnp.asarray, params),
        localizer,
        post,
        jnp.asarray(library.q_values),
        int(num_localize_steps),
        int(num_learn_steps),
        float(epsilon),
        float(learning_rate),
        float(gamma),
    )


def __getattr__(name):
    # ``localize`` was :func:`~btlt_ppl.learning.rollout.replay_state` under another name.
    if name == "localize":
        import warnings

        warnings.warn(
            "btlt_ppl.learning.transfer.localize is deprecated; use btlt_ppl.learning.rollout.replay_state",
            DeprecationWarning,
            stacklevel=2,
        )
        return replay_state
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
