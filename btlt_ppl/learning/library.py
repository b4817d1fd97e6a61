r"""The task library: thoroughly learned tasks of one MGMDP (SPEC sections 1, 4).

A library task is "thoroughly learned": many reward samples of every
state-action pair, turned into a normal-gamma posterior per pair, and a policy
(Q*-values from value iteration on the exact model). All tasks share the
world's states, actions and transition probabilities (the MGMDP property); they
differ only in their reward parameters.

File format (netCDF4 through h5netcdf, ``format = "btlt_ppl.TaskLibrary"``,
``format_version = 2``):

========================  =======================  ==================================
variable                  dims                     meaning
========================  =======================  ==================================
theta, tau, alpha, beta   task, state, action      normal-gamma posterior per pair
                          [, outcome]              (per transition key, see below)
q_values                  task, state, action      Q* of each task
counts                    task                     how often each task has been met
slip                      (scalar)                 the world's slip, shared by all tasks
goal_mean, goal_std       task, goal               each task's goal rewards
goal_active               task, goal               which goal cells pay in each task
========================  =======================  ==================================

Attributes hold the grid (``width``, ``height``, ``goals`` and ``absorbing`` as
JSON), the task ``names`` (JSON), ``samples_per_pair`` and ``reward_key``
(:mod:`btlt_ppl.envs.keys`: ``"pair"``, or ``"transition"``, whose posteriors gain
the ``outcome`` dimension of the canonical outcome :math:`k^*`; a file without
the attribute is pair-keyed) and ``checksum``, the SHA-256 of everything else
(:func:`content_checksum`), verified on load. Writes are atomic (a temporary
file in the same folder, fsynced, given the umask's mode, then
:func:`os.replace`).
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from btlt_ppl.envs.exact import reward_outcomes
from btlt_ppl.envs.grid import NUM_OUTCOMES, EnvParams, EnvState, GridWorld
from btlt_ppl.envs.keys import canonical_outcomes, check_reward_key, key_shape
from btlt_ppl.envs.suites import TaskSuite
from btlt_ppl.inference.checks import check_count, check_finite, check_positive
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats, merge_stats, posterior
from btlt_ppl.inference.priors import subjective_prior, task_frequency_log_prior
from btlt_ppl.learning.agents import value_iteration
from btlt_ppl.learning.files import atomic_write, content_checksum

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "READABLE_VERSIONS",
    "TaskLibrary",
    "build_library",
    "merge_outcomes",
    "sample_outcome_stats",
    "sample_pair_rewards",
    "sample_pair_stats",
]

FORMAT = "btlt_ppl.TaskLibrary"
#: Version 2 adds the ``checksum`` attribute (:func:`content_checksum`); version 1
#: files, which have none, are still read, with a warning.
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)

#: The subjective prior of every library pair before its samples: one
#: pseudo-reward at 0 for the mean and a weak gamma on the precision whose
#: E[S^2] = beta/(alpha-1) = 0.01 keeps deterministic pairs (walls, turns)
#: proper, with a reward sd of order 0.1/sqrt(n) after n samples. Under
#: transition keys every wall and turn key is deterministic, so this floor is
#: what their BTLT t-likelihood rests on (:mod:`btlt_ppl.envs.keys`).
DEFAULT_LIBRARY_PRIOR = {"theta": 0.0, "tau": 1.0, "alpha": 2.0, "beta": 0.01}


def _as_numpy(tree):
    return jax.tree.map(np.asarray, tree)


@dataclass(frozen=True, eq=False)
class TaskLibrary:
    """A library of learned tasks of one MGMDP.

    Parameters
    ----------
    world : GridWorld
        The shared static world.
    tasks : EnvParams
        The tasks' reward parameters, stacked with a leading task axis.
    posterior : NormalGamma
        Per-task, per-key normal-gamma posteriors, shape ``[n_tasks, S, A]``
        (``reward_key="pair"``) or ``[n_tasks, S, A, K]`` (``"transition"``).
    q_values : array
        Per-task Q-values, ``[n_tasks, S, A]``.
    names : tuple of str
        One name per task.
    counts : array
        How often each task has been met (for the task-frequency prior).
    samples_per_pair : int
        The reward samples per pair behind ``posterior`` (0 when unknown).
    reward_key : {"pair", "transition"}
        What the posteriors are conditioned on (:mod:`btlt_ppl.envs.keys`).
    """

    world: GridWorld
    tasks: EnvParams
    posterior: NormalGamma
    q_values: np.ndarray
    names: tuple[str, ...]
    counts: np.ndarray = field(default=None)
    samples_per_pair: int = 0
    reward_key: str = "pair"

    def __post_init__(self):
        if not isinstance(self.world, GridWorld):
            raise TypeError(f"world must be a GridWorld; got {type(self.world).__name__}")
        check_reward_key(self.reward_key)
        n = len(self.names)
        if n == 0:
            raise ValueError("a task library needs at least one task; got names=()")
        if len(set(self.names)) != n:
            raise ValueError(f"task names must be distinct; got {tuple(self.names)}")
        object.__setattr__(self, "samples_per_pair", check_count("samples_per_pair", self.samples_per_pair, 0))
        tasks = _as_numpy(self.tasks)
        if not isinstance(tasks, EnvParams):
            raise TypeError(f"tasks must be EnvParams; got {type(tasks).__name__}")
        post = NormalGamma(*(np.asarray(x) for x in self.posterior))
        q = np.asarray(self.q_values)
        shape = (n, self.world.num_states, self.world.num_actions)
        post_shape = (n, *key_shape(self.world, self.reward_key))
        for name, value in zip(("theta", "tau", "alpha", "beta"), post):
            if value.shape != post_shape:
                raise ValueError(
                    f"posterior.{name} must have shape [n_tasks, *key_shape] = {post_shape} "
                    f"for reward_key={self.reward_key!r}; got {value.shape}"
                )
        post.validate()
        if q.shape != shape:
            raise ValueError(f"q_values must have shape {shape}; got {q.shape}")
        check_finite("q_values", q)
        slip = np.asarray(tasks.slip)
        if slip.shape != (n,):
            raise ValueError(f"tasks.slip must have shape ({n},), one per task; got {slip.shape}")
        if not np.all(slip == slip[0]):
            raise ValueError(
                f"every task of a library must share one slip (the MGMDP property); got {np.unique(slip)}"
            )
        for name in ("goal_mean", "goal_std", "goal_active"):
            value = np.asarray(getattr(tasks, name))
            if value.shape != (n, self.world.num_goals):
                raise ValueError(
                    f"tasks.{name} must have shape (n_tasks, num_goals) = {(n, self.world.num_goals)}; "
                    f"got {value.shape}"
                )
        self.world.check_params(tasks)
        counts = np.zeros(n) if self.counts is None else np.asarray(self.counts, dtype=float)
        if counts.shape != (n,) or not np.all(np.isfinite(counts) & (counts >= 0)):
            raise ValueError(f"counts must be {n} non-negative numbers; got {counts!r}")
        object.__setattr__(self, "tasks", tasks)
        object.__setattr__(self, "posterior", post)
        object.__setattr__(self, "q_values", q)
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "names", tuple(str(x) for x in self.names))

    @property
    def num_tasks(self) -> int:
        return len(self.names)

    @property
    def slip(self) -> float:
        return float(self.tasks.slip[0])

    def task(self, i: int) -> EnvParams:
        """The reward parameters of task ``i``."""
        return jax.tree.map(lambda x: x[i], self.tasks)

    def log_prior(self, concentration: float = 1.0):
        """Task-frequency log prior (:func:`btlt_ppl.inference.priors.task_frequency_log_prior`)."""
        return task_frequency_log_prior(self.counts, concentration)

    def subset(self, indices) -> TaskLibrary:
        """The library restricted to ``indices`` (e.g. leave one task out).

        Raises
        ------
        TypeError
            When ``indices`` are not integers.
        ValueError
            When ``indices`` are empty, not 1-D, outside ``[-n, n)`` or repeated.
        """
        idx = np.asarray(indices)
        if idx.ndim != 1 or idx.size == 0:
            raise ValueError(f"indices must be a non-empty 1-D sequence of task indices; got {indices!r}")
        if not np.issubdtype(idx.dtype, np.integer):
            raise TypeError(f"indices must be integers; got dtype {idx.dtype}")
        if ((idx < -self.num_tasks) | (idx >= self.num_tasks)).any():
            raise ValueError(f"indices must lie in [-{self.num_tasks}, {self.num_tasks}); got {indices!r}")
        idx = idx % self.num_tasks
        if len(set(idx.tolist())) != idx.size:
            raise ValueError(f"indices must be distinct tasks; got {indices!r}")
        pick = lambda x: np.asarray(x)[idx]
        return TaskLibrary(
            world=self.world,
            tasks=jax.tree.map(pick, self.tasks),
            posterior=NormalGamma(*(pick(x) for x in self.posterior)),
            q_values=pick(self.q_values),
            names=tuple(self.names[i] for i in idx),
            counts=pick(self.counts),
            samples_per_pair=self.samples_per_pair,
            reward_key=self.reward_key,
        )

    def to_dataset(self) -> xr.Dataset:
        """The library as an :class:`xarray.Dataset` in the file format above."""
        dims3 = ("task", "state", "action")
        dims_post = dims3 + (("outcome",) if self.reward_key == "transition" else ())
        dims_goal = ("task", "goal")
        data = {
            name: (dims_post, value)
            for name, value in zip(("theta", "tau", "alpha", "beta"), self.posterior)
        }
        data["q_values"] = (dims3, self.q_values)
        data["counts"] = (("task",), self.counts)
        data["slip"] = ((), np.asarray(self.tasks.slip[0]))
        data["goal_mean"] = (dims_goal, np.asarray(self.tasks.goal_mean))
        data["goal_std"] = (dims_goal, np.asarray(self.tasks.goal_std))
        data["goal_active"] = (dims_goal, np.asarray(self.tasks.goal_active).astype(np.int8))
        attrs = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "width": self.world.width,
            "height": self.world.height,
            "goals": json.dumps([list(map(int, g)) for g in self.world.goals]),
            "absorbing": json.dumps([bool(a) for a in self.world.absorbing]),
            "names": json.dumps(list(self.names)),
            "samples_per_pair": int(self.samples_per_pair),
            "reward_key": self.reward_key,
        }
        return xr.Dataset(data, coords={"task": np.arange(self.num_tasks)}, attrs=attrs)

    def save(self, path) -> Path:
        """Write the library atomically to ``path`` (netCDF) with its :func:`content_checksum`; return the path.

        The file gets the umask's mode and is fsynced before it is renamed
        into place (:func:`~btlt_ppl.learning.files.atomic_write`).
        """
        ds = self.to_dataset()
        ds.attrs["checksum"] = content_checksum(ds)
        return atomic_write(path, lambda tmp: ds.to_netcdf(tmp, engine="h5netcdf"))

    @classmethod
    def load(cls, path) -> TaskLibrary:
        """Read a library written by :meth:`save`.

        Raises
        ------
        FileNotFoundError
            When ``path`` does not exist.
        ValueError
            When the file is truncated, corrupt, of another format or version,
            fails its checksum, or its contents are inconsistent or out of
            range (a slip outside [0, 1], a goal std <= 0, a non-finite
            Q-value: every check of the constructor).
        """
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no task library at {path}")
        try:
            with xr.open_dataset(path, engine="h5netcdf") as opened:
                ds = opened.load()
        except Exception as err:  # h5py/h5netcdf raise many types for a damaged file
            raise ValueError(f"{path} is not a readable btlt_ppl task library: {err}") from err
        if ds.attrs.get("format") != FORMAT:
            raise ValueError(
                f"{path} is not a btlt_ppl task library (format={ds.attrs.get('format')!r})"
            )
        try:
            version = int(ds.attrs.get("format_version", -1))
        except (TypeError, ValueError):
            version = -1
        if version not in READABLE_VERSIONS:
            raise ValueError(
                f"{path} has task-library format_version {ds.attrs.get('format_version')!r}; "
                f"this btlt_ppl reads versions {READABLE_VERSIONS}"
            )
        stored = ds.attrs.get("checksum")
        if version >= 2 and stored != content_checksum(ds):
            raise ValueError(
                f"{path} fails its content checksum (stored {stored!r}): the file was changed after it was saved"
            )
        if version == 1:
            warnings.warn(f"{path} is a version-1 task library without a checksum; its content is not verified",
                          UserWarning, stacklevel=2)
        try:
            world = GridWorld(
                width=int(ds.attrs["width"]),
                height=int(ds.attrs["height"]),
                goals=tuple(tuple(g) for g in json.loads(ds.attrs["goals"])),
                absorbing=tuple(json.loads(ds.attrs["absorbing"])),
            )
            n = ds.sizes["task"]
            tasks = EnvParams(
                slip=np.full(n, ds["slip"].values),
                goal_mean=ds["goal_mean"].values,
                goal_std=ds["goal_std"].values,
                goal_active=ds["goal_active"].values.astype(bool),
            )
            return cls(
                world=world,
                tasks=tasks,
                posterior=NormalGamma(*(ds[k].values for k in ("theta", "tau", "alpha", "beta"))),
                q_values=ds["q_values"].values,
                names=tuple(json.loads(ds.attrs["names"])),
                counts=ds["counts"].values,
                samples_per_pair=int(ds.attrs["samples_per_pair"]),
                reward_key=str(ds.attrs.get("reward_key", "pair")),
            )
        except (KeyError, TypeError, IndexError, json.JSONDecodeError) as err:
            raise ValueError(
                f"{path} is a damaged btlt_ppl task library: missing or bad {err}"
            ) from err

    def equals(self, other: TaskLibrary) -> bool:
        """Bit-for-bit equality of every array, name and setting."""
        return self.to_dataset().identical(other.to_dataset())


def merge_outcomes(stats: RewardStats, world: GridWorld, reward_key: str) -> RewardStats:
    r"""Merge per-outcome statistics ``[..., S, A, K]`` into the keys of ``reward_key``.

    ``"pair"`` merges all :math:`K` outcomes (``[..., S, A]``); ``"transition"``
    merges, into slot :math:`j`, the outcomes with :math:`k^* = j`
    (``[..., S, A, K]``; a slot that is no canonical outcome gets count 0).
    Chan's merge is exact, and merging with an empty set leaves statistics
    unchanged, so both keyings agree wherever each pair has one next state.
    """
    count, mean, m2 = stats
    if check_reward_key(reward_key) == "pair":
        merged = RewardStats(count[..., 0], mean[..., 0], m2[..., 0])
        for k in range(1, NUM_OUTCOMES):
            merged = merge_stats(merged, RewardStats(count[..., k], mean[..., k], m2[..., k]))
        return merged
    canon = jnp.asarray(canonical_outcomes(world))
    slots = []
    for j in range(NUM_OUTCOMES):
        # The first outcome of slot j is j itself (k* <= k), so start there.
        merged = None
        for k in range(j, NUM_OUTCOMES):
            mask = canon[..., k] == j
            part = RewardStats(
                jnp.where(mask, count[..., k], 0),
                jnp.where(mask, mean[..., k], 0),
                jnp.where(mask, m2[..., k], 0),
            )
            merged = part if merged is None else merge_stats(merged, part)
        slots.append(merged)
    return RewardStats(*(jnp.stack(x, axis=-1) for x in zip(*slots)))


def sample_pair_rewards(key, world: GridWorld, params: EnvParams, samples_per_pair: int):
    """Rewards of ``samples_per_pair`` steps from every state and action: ``[S, A, m]``.

    Each sample starts the world in state ``s`` (decoded to ``x, y, heading``)
    and takes action ``a`` once, so every pair is sampled equally often:
    the "thorough" learning of a library task.
    """
    states = jnp.arange(world.num_states)
    actions = jnp.arange(world.num_actions)

    def one(key, s, a):
        x, y, heading = world.decode(s)
        state = EnvState(x, y, heading, jnp.zeros((), bool), jnp.zeros((), jnp.int32))
        _, _, reward, _, _ = world.step(key, state, a, params)
        return reward

    keys = jax.random.split(key, (world.num_states, world.num_actions, samples_per_pair))
    per_sample = jax.vmap(one, in_axes=(0, None, None))
    per_action = jax.vmap(per_sample, in_axes=(0, None, 0))
    per_state = jax.vmap(per_action, in_axes=(0, 0, None))
    return per_state(keys, states, actions)


def sample_outcome_stats(
    key, world: GridWorld, params: EnvParams, samples_per_pair: int
) -> RewardStats:
    r"""Statistics of ``samples_per_pair`` rewards of every pair, per outcome: ``[S, A, K]``.

    With the pair's outcomes :math:`k = 1..K` of probability :math:`p_k` and
    reward :math:`\mathcal N(m_k, \sigma_k^2)`
    (:func:`~btlt_ppl.envs.exact.reward_outcomes`):

    .. math::

        (c_1..c_K) \sim \mathrm{Multinomial}(m, p), \quad
        \bar r_k \sim \mathcal N(m_k, \sigma_k^2 / c_k), \quad
        m_{2,k} \sim \sigma_k^2 \chi^2_{c_k - 1},

    independent given the counts (Cochran's theorem): the law of the
    statistics of the rewards of each outcome, drawn in ``O(K)`` per pair.
    """
    out = reward_outcomes(world, params)
    key_count, key_mean, key_m2 = jax.random.split(key, 3)
    dtype = out.reward_mean.dtype
    counts = jax.random.multinomial(key_count, samples_per_pair, out.prob).astype(dtype)
    safe = jnp.maximum(counts, 1)
    noise = jax.random.normal(key_mean, counts.shape, dtype)
    mean = out.reward_mean + out.reward_std * noise / jnp.sqrt(safe)
    chi2 = jax.random.chisquare(key_m2, jnp.maximum(counts - 1, 1), counts.shape, dtype)
    m2 = jnp.where(counts >= 2, out.reward_std**2 * chi2, 0.0)
    mean = jnp.where(counts > 0, mean, 0.0)
    return RewardStats(counts, mean, m2)


def sample_pair_stats(
    key, world: GridWorld, params: EnvParams, samples_per_pair: int, reward_key: str = "pair"
) -> RewardStats:
    r"""Statistics of ``samples_per_pair`` rewards of every pair, per reward key.

    :func:`sample_outcome_stats` merged by
    :func:`merge_outcomes`: over all outcomes for
    ``reward_key="pair"`` (``[S, A]``, exactly the law of :func:`reward_stats`
    of :func:`sample_pair_rewards`), over outcomes with one next state for
    ``"transition"`` (``[S, A, K]``). The same ``key`` gives the same draws
    under both keyings, so with slip 0 they agree exactly. This makes a
    thoroughly learned library (:math:`m = 10^4` or more) cheap.
    """
    check_reward_key(reward_key)
    return merge_outcomes(
        sample_outcome_stats(key, world, params, samples_per_pair), world, reward_key
    )


#: XLA's options for the learner's value iteration: XLA's default backend
#: optimisation level (3), whatever ``XLA_FLAGS`` ask for. Its sweeps run
#: 5 to 6 times slower at level 0 (a 14-task 10 x 10 library: 2.3 s against
#: 0.4 s), which the test suite's fast-compile level would pay at every
#: build, while the program itself compiles in about half a second at either level.
SOLVE_COMPILER_OPTIONS = {"xla_backend_optimization_level": 3}


@partial(jax.jit, static_argnames=("world", "samples_per_pair", "reward_key"))
def _learn_posteriors(keys, tasks, prior, world, samples_per_pair, reward_key):
    """Posteriors of every task; compiled once per world, size and keying."""

    def learn(args):
        key, params = args
        return posterior(prior, sample_pair_stats(key, world, params, samples_per_pair, reward_key))

    return jax.lax.map(learn, (keys, tasks))


@partial(jax.jit, static_argnames="world", compiler_options=SOLVE_COMPILER_OPTIONS)
def _solve_tasks(tasks, gamma, world):
    """Q* of every task (value iteration), at :data:`SOLVE_COMPILER_OPTIONS`; compiled once per world."""
    # lax.map, not vmap: one task's value iteration in memory at a time.
    return jax.lax.map(lambda params: value_iteration(world, params, gamma=gamma), tasks)


def build_library(
    tasks,
    world: GridWorld | None = None,
    samples_per_pair: int = 10_000,
    prior: NormalGamma | None = None,
    key=None,
    names=None,
    gamma: float = 0.95,
    reward_key: str = "pair",
) -> TaskLibrary:
    r"""Learn every task thoroughly: sampled posteriors per key and Q* per task.

    For task :math:`i` and pair :math:`(s, a)`, draw the statistics of
    ``samples_per_pair`` rewards from the world (:func:`sample_pair_stats`),
    keyed by ``reward_key``, and form the conjugate posterior under ``prior``
    per key; then solve the exact model by value iteration for Q*.

    Parameters
    ----------
    tasks : EnvParams or TaskSuite
        Stacked reward parameters, leading task axis, or a whole suite (whose
        world and names are then the defaults).
    world : GridWorld, optional
        The shared world (required with bare ``EnvParams``).
    samples_per_pair : int
        Rewards drawn per pair and task (>= 2).
    prior : NormalGamma, optional
        The prior of every pair; default :data:`DEFAULT_LIBRARY_PRIOR`.
    key : jax.random key
        Required; the samples are reproducible from it.
    names : sequence of str, optional
        Task names; default ``task_0, task_1, ...``.
    gamma : float
        Discount of value iteration.
    reward_key : {"pair", "transition"}
        Condition the statistics on :math:`(s, a)` (the paper's, default) or on
        :math:`(s, a, s')` (:mod:`btlt_ppl.envs.keys`). Keys that are never
        reached keep ``prior``, which stays a valid library posterior.
    """
    if key is None:
        raise ValueError("key is required: pass jax.random.key(seed)")
    if isinstance(tasks, TaskSuite):
        world = tasks.world if world is None else world
        names = tasks.names if names is None else names
        tasks = tasks.params
    if not isinstance(world, GridWorld):
        raise TypeError(f"world must be a GridWorld; got {type(world).__name__}")
    check_count("samples_per_pair", samples_per_pair, 2)
    check_positive("gamma", gamma)
    check_reward_key(reward_key)
    slip = np.asarray(tasks.slip)
    if slip.ndim != 1:
        raise ValueError(
            f"tasks must be stacked with a leading task axis; tasks.slip has shape {slip.shape}"
        )
    num_tasks = slip.shape[0]
    if not np.all(slip == slip[0]):
        raise ValueError(
            f"every task of a library must share one slip (the MGMDP property); got {np.unique(slip)}"
        )
    prior = subjective_prior(**DEFAULT_LIBRARY_PRIOR) if prior is None else prior.validate()
    names = tuple(names) if names is not None else tuple(f"task_{i}" for i in range(num_tasks))
    if len(names) != num_tasks:
        raise ValueError(f"names must have one entry per task ({num_tasks}); got {len(names)}")

    keys = jax.random.split(key, num_tasks)
    params = jax.tree.map(jnp.asarray, tasks)
    post = _learn_posteriors(keys, params, prior, world, int(samples_per_pair), reward_key)
    post = NormalGamma(*(np.asarray(x) for x in post))
    q = np.asarray(_solve_tasks(params, gamma, world))
    return TaskLibrary(
        world=world,
        tasks=tasks,
        posterior=post,
        q_values=q,
        names=names,
        counts=np.zeros(num_tasks),
        samples_per_pair=int(samples_per_pair),
        reward_key=reward_key,
    )
