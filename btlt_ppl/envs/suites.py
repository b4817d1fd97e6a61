r"""Task suites of the paper (SPEC section 4): seeded families of grid-world tasks.

A suite is one static :class:`~btlt_ppl.envs.grid.GridWorld` and the task
parameters stacked along a leading task axis, so every task can be ``vmap``-ped
through the same jitted code. Its tasks form a multiple-goal MDP (MGMDP): they
share states, actions and transitions and differ only in their rewards
(:func:`check_mgmdp`).

- :func:`four_corner_suite`: goals in the four corners; tasks differ in each
  goal's mean and standard deviation (the paper's figure 2).
- :func:`single_goal_suite`: one goal per task at a random cell.
- :func:`two_goal_suite`: the paper's pathological case, a library-like near
  goal plus a far goal in a corner.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from btlt_ppl.envs.grid import EnvParams, GridWorld
from btlt_ppl.inference.checks import check_count

__all__ = [
    "DEFAULT_MEAN_RANGE",
    "DEFAULT_STD_RANGE",
    "TaskSuite",
    "check_mgmdp",
    "four_corner_suite",
    "single_goal_suite",
    "stack_tasks",
    "two_goal_suite",
]

#: Goal means are drawn uniformly from this range: positive (worth reaching,
#: above the -3 of a wall) and wide enough that tasks differ by several goal
#: standard deviations, yet overlapping so that one reward rarely identifies a task.
DEFAULT_MEAN_RANGE = (1.0, 10.0)
#: Goal standard deviations are drawn uniformly from this range: from a nearly
#: deterministic goal to one whose single rewards overlap most other tasks'.
DEFAULT_STD_RANGE = (0.5, 3.0)


@dataclasses.dataclass(frozen=True)
class TaskSuite:
    """Tasks of one MGMDP.

    Parameters
    ----------
    world : GridWorld
        The static configuration every task shares.
    params : EnvParams
        Each field with a leading task axis (``slip`` ``[n]``, goal fields ``[n, G]``).
    names : tuple of str
        One name per task.
    """

    world: GridWorld
    params: EnvParams
    names: tuple

    @property
    def num_tasks(self) -> int:
        """The number of tasks ``n``."""
        return len(self.names)

    def task(self, i: int) -> EnvParams:
        """The parameters of task ``i``."""
        if not -self.num_tasks <= i < self.num_tasks:
            raise IndexError(
                f"task index must lie in [{-self.num_tasks}, {self.num_tasks}); got {i}"
            )
        return jax.tree.map(lambda v: v[i], self.params)


def check_mgmdp(suite: TaskSuite) -> TaskSuite:
    r"""Check the MGMDP property :math:`P_i(s' \mid s, a) = P_j(s' \mid s, a)` and return ``suite``.

    In this world the transitions depend on the grid (shared by construction)
    and on ``slip`` only, so the tasks must share one slip value. An absorbing
    goal also ends episodes, which is a transition to a terminal state: every
    absorbing goal must be active in all tasks or in none.

    Raises
    ------
    ValueError
        When the tasks' slips differ, an absorbing goal is active in some
        tasks only, the shapes disagree with the world, or the names do not
        match the number of tasks.
    """
    world, params = suite.world, suite.params
    slip = np.asarray(params.slip)
    if slip.ndim != 1:
        raise ValueError(f"suite params.slip must have shape (num_tasks,); got {slip.shape}")
    n = slip.shape[0]
    if len(suite.names) != n:
        raise ValueError(f"suite has {n} tasks but {len(suite.names)} names")
    for name in ("goal_mean", "goal_std", "goal_active"):
        shape = np.shape(getattr(params, name))
        if shape != (n, world.num_goals):
            raise ValueError(
                f"suite params.{name} must have shape {(n, world.num_goals)}; got {shape}"
            )
    if n and not np.all(slip == slip[0]):
        raise ValueError(
            f"MGMDP property violated: tasks must share one slip; got {sorted(set(slip.tolist()))}"
        )
    active = np.asarray(params.goal_active)
    for g, absorbing in enumerate(world.absorbing):
        if absorbing and n and not (active[:, g].all() or not active[:, g].any()):
            raise ValueError(
                f"MGMDP property violated: absorbing goal {g} at {world.goals[g]} is active in "
                "some tasks only, so episodes end at different cells"
            )
    return suite


def stack_tasks(world: GridWorld, tasks, names=None) -> TaskSuite:
    """A checked :class:`TaskSuite` from a sequence of unbatched :class:`EnvParams` of ``world``.

    Raises
    ------
    ValueError
        When ``tasks`` is empty or the stacked suite fails :func:`check_mgmdp`.
    """
    tasks = list(tasks)
    if not tasks:
        raise ValueError("tasks must hold at least one EnvParams")
    names = tuple(f"task_{i:02d}" for i in range(len(tasks))) if names is None else tuple(names)
    params = jax.tree.map(lambda *v: jnp.stack(v), *tasks)
    return check_mgmdp(TaskSuite(world, params, names))


def _as_key(key):
    return jax.random.key(key) if isinstance(key, (int, np.integer)) else key


def _check_ranges(mean_range, std_range):
    low, high = mean_range
    if not (np.isfinite(low) and np.isfinite(high) and low <= high):
        raise ValueError(f"mean_range must be finite with low <= high; got {mean_range!r}")
    low, high = std_range
    if not (np.isfinite(high) and 0 < low <= high):
        raise ValueError(f"std_range must satisfy 0 < low <= high; got {std_range!r}")


def _draw_goals(key, shape, mean_range, std_range):
    key_mean, key_std = jax.random.split(key)
    dtype = jnp.result_type(float)
    mean = jax.random.uniform(key_mean, shape, dtype, *mean_range)
    std = jax.random.uniform(key_std, shape, dtype, *std_range)
    return np.asarray(mean), np.asarray(std)


def _check_num_tasks(num_tasks):
    check_count("num_tasks", num_tasks)


def four_corner_suite(
    num_tasks: int = 14,
    slip=0.01,
    key=0,
    width: int = 10,
    height: int = 10,
    mean_range=DEFAULT_MEAN_RANGE,
    std_range=DEFAULT_STD_RANGE,
) -> TaskSuite:
    r"""Four absorbing goals in the corners; tasks differ in each goal's reward law.

    .. math::

        \mu_{ig} \sim \mathcal U(\text{mean\_range}), \qquad
        \sigma_{ig} \sim \mathcal U(\text{std\_range}),

    independently per task :math:`i` and corner :math:`g` (corners ordered
    (0, 0), (W-1, 0), (0, H-1), (W-1, H-1)). The defaults, 14 tasks at 1 %
    slip, are the paper's figure 3.

    Parameters
    ----------
    num_tasks : int
        Number of tasks, at least 1.
    slip : float
        The one slip probability of every task, in [0, 1].
    key : PRNG key or int
        Seed; the same key gives the same suite.
    width, height : int
        Grid size.
    mean_range, std_range : (float, float)
        Uniform ranges of the goals' means and standard deviations (module
        constants ``DEFAULT_MEAN_RANGE`` and ``DEFAULT_STD_RANGE``).

    Raises
    ------
    ValueError
        When an argument is outside the range stated above.
    """
    _check_num_tasks(num_tasks)
    _check_ranges(mean_range, std_range)
    world = GridWorld(width, height, absorbing=True)
    mean, std = _draw_goals(_as_key(key), (num_tasks, world.num_goals), mean_range, std_range)
    tasks = [world.make_params(slip, mean[i], std[i]) for i in range(num_tasks)]
    return stack_tasks(world, tasks, [f"four_corner_{i:02d}" for i in range(num_tasks)])


def single_goal_suite(
    num_tasks: int = 14,
    slip=0.01,
    key=0,
    width: int = 10,
    height: int = 10,
    mean_range=DEFAULT_MEAN_RANGE,
    std_range=DEFAULT_STD_RANGE,
) -> TaskSuite:
    r"""One goal per task, at distinct random cells; goals are non-absorbing.

    The world's goals are the union of the tasks' cells and task ``i`` activates
    only its own (``goal_active`` one-hot), so one static world serves all
    tasks. The goals are *not* absorbing: an absorbing goal at a cell that is
    ordinary in another task would end episodes at different cells, making the
    transitions differ and breaking the MGMDP property (SPEC section 4). A
    non-absorbing goal pays on every entry, so an agent may collect it
    repeatedly by stepping out and back in. Only the start distribution
    (non-goal cells) differs between tasks; it is not part of
    :math:`P(s' \mid s, a)`.

    Parameters
    ----------
    num_tasks : int
        Number of tasks, at least 1.
    slip : float
        The one slip probability of every task, in [0, 1].
    key : PRNG key or int
        Seed of the cells and the goals' means and stds (drawn as in
        :func:`four_corner_suite`).
    width, height : int
        Grid size.
    mean_range, std_range : (float, float)
        Uniform ranges of the goals' means and standard deviations (module
        constants ``DEFAULT_MEAN_RANGE`` and ``DEFAULT_STD_RANGE``).

    Raises
    ------
    ValueError
        When there are more tasks than cells less one (a start must remain).
    """
    _check_num_tasks(num_tasks)
    _check_ranges(mean_range, std_range)
    if num_tasks >= width * height:
        raise ValueError(
            f"num_tasks must be < width * height = {width * height} (distinct goal cells)"
        )
    key_cells, key_goals = jax.random.split(_as_key(key))
    cells = np.asarray(jax.random.choice(key_cells, width * height, (num_tasks,), replace=False))
    world = GridWorld(
        width,
        height,
        goals=tuple((int(c % width), int(c // width)) for c in cells),
        absorbing=False,
    )
    mean, std = _draw_goals(key_goals, (num_tasks,), mean_range, std_range)
    tasks = [
        world.make_params(slip, mean[i], std[i], goal_active=np.arange(num_tasks) == i)
        for i in range(num_tasks)
    ]
    return stack_tasks(world, tasks, [f"single_goal_{i:02d}" for i in range(num_tasks)])


def two_goal_suite(base: TaskSuite, task: int, far_mean=10.0, far_std=1.0) -> TaskSuite:
    """The paper's pathological case: the tasks of ``base`` and a target with an extra far goal.

    The target is library task ``task`` plus a non-absorbing goal
    ``Normal(far_mean, far_std^2)`` in the free corner farthest (Chebyshev
    distance) from the task's active goals. The world gains that goal cell;
    ``base``'s tasks keep it inactive and come first, the target is last. BTLT
    can then match the base task until the far goal is sampled (SPEC section 5).
    The far goal is non-absorbing so that the transitions stay those of the
    base tasks (the MGMDP property).

    Raises
    ------
    ValueError
        When every corner is already a goal cell of ``base``.
    """
    world = base.world
    corners = [
        (0, 0),
        (world.width - 1, 0),
        (0, world.height - 1),
        (world.width - 1, world.height - 1),
    ]
    params = base.task(task)
    active_cells = [cell for g, cell in enumerate(world.goals) if bool(params.goal_active[g])]
    free = [c for c in corners if c not in world.goals]
    if not free:
        raise ValueError("every corner is already a goal cell; no far goal can be added")
    far = max(
        free,
        key=lambda c: min(max(abs(c[0] - gx), abs(c[1] - gy)) for gx, gy in active_cells or [c]),
    )
    extended = GridWorld(
        world.width, world.height, goals=world.goals + (far,), absorbing=world.absorbing + (False,)
    )

    def extend(p, active):
        return extended.make_params(
            p.slip,
            np.append(p.goal_mean, far_mean),
            np.append(p.goal_std, far_std),
            np.append(p.goal_active, active),
        )

    tasks = [extend(base.task(i), False) for i in range(base.num_tasks)] + [extend(params, True)]
    return stack_tasks(extended, tasks, base.names + (f"{base.names[task]}_far_goal",))
