"""A Gymnasium edge over the pure JAX grid world.

:class:`GridWorldEnv` runs :meth:`GridWorld.reset` and :meth:`GridWorld.step`
(jitted) and converts their results to Python scalars; it adds no dynamics of
its own, so its trajectories are those of the JAX environment.

Seeds and keys. ``reset(seed=s)`` sets the environment's key to
``jax.random.key(s)``; a reset without a seed keeps the current key (a fresh
environment draws its first one from Gymnasium's ``np_random``). Every
``reset`` and every ``step`` then consumes one split,
``key, subkey = jax.random.split(key)``, and passes ``subkey`` to the JAX call,
so that

.. code-block:: python

    key = jax.random.key(s)
    key, k = jax.random.split(key); obs, state = world.reset(k, params)
    key, k = jax.random.split(key); obs, state, r, done, info = world.step(k, state, a, params)

reproduces ``env.reset(seed=s)`` followed by ``env.step(a)``. A reset with
``options={"state": (x, y, heading)}`` still consumes its split, so placing the
agent does not shift the stream of later steps.

Configuration. As Gymnasium's own environments do (FrozenLake's
``is_slippery``, ``map_name``), the task is set by ``make`` keyword arguments:
``slip``, ``goal_mean``, ``goal_std``, ``width``, ``height`` and ``absorbing``
build a :class:`GridWorld` with its four corner goals and its
:class:`EnvParams`; ``suite=`` and ``task=`` pick task ``task`` of a seeded
suite (:func:`task_config`); ``reward_key`` selects the reported key. Objects
built by hand (``world=``, ``params=``) are still accepted.

Vectorised. ``gymnasium.make_vec("btlt/GridWorld-v0", num_envs=n)`` returns
:class:`GridWorldVectorEnv`, which runs ``jax.vmap`` of the same
:meth:`GridWorld.reset` and :meth:`GridWorld.step` over ``n`` keys (one jitted
call per step, no Python loop over environments). Environment ``i`` reseeded
with ``seed`` uses ``jax.random.key(seed + i)``, as Gymnasium's
``SyncVectorEnv`` seeds its copies, and consumes its splits as the single
environment does, so its trajectory is that of ``env.reset(seed=seed + i)``
with the same actions. It auto-resets in Gymnasium's next-step mode: the step
after an episode ends resets that environment, ignores its action and returns
reward 0.

Gymnasium 1.x loads no plugin entry points: :func:`register_envs` runs when
:mod:`btlt_ppl.envs` is imported, and ``gymnasium.make("btlt_ppl.envs:btlt/GridWorld-v0")``
imports it on demand.
"""

from __future__ import annotations

from typing import ClassVar

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from btlt_ppl.envs.grid import NUM_ACTIONS, NUM_HEADINGS, EnvParams, EnvState, GridWorld
from btlt_ppl.envs.keys import check_reward_key, key_index
from btlt_ppl.envs.suites import four_corner_suite, single_goal_suite

__all__ = ["ENV_ID", "SUITES", "GridWorldEnv", "GridWorldVectorEnv", "register_envs", "task_config"]

ENV_ID = "btlt/GridWorld-v0"

#: Seeded task suites that ``suite=`` names (:mod:`btlt_ppl.envs.suites`).
SUITES = {"four_corner": four_corner_suite, "single_goal": single_goal_suite}

#: Episode length of the registered id (its ``TimeLimit``, and the vector env's truncation).
MAX_EPISODE_STEPS = 1000


def _check_flag(name: str, value) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False; got {value!r}")
    return bool(value)


def _check_int(name: str, value, low: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}; got {value!r}")
    return int(value)


def task_config(
    world: GridWorld | None = None,
    params: EnvParams | None = None,
    *,
    slip=None,
    goal_mean=None,
    goal_std=None,
    width=None,
    height=None,
    absorbing=None,
    suite: str | None = None,
    task=None,
    suite_seed=0,
    num_tasks=14,
) -> tuple[GridWorld, EnvParams]:
    r"""The ``(GridWorld, EnvParams)`` that ``make`` keyword arguments describe.

    Three ways, which do not mix: objects built by hand (``world``,
    ``params``); a world with four corner goals from ``width``, ``height``,
    ``absorbing`` and its task from ``slip``, ``goal_mean``, ``goal_std``
    (defaults 10 x 10, absorbing, slip 0.01, every goal mean 10 and std 1, the
    defaults of :meth:`GridWorld.default_params`); or task ``task`` of the
    suite ``SUITES[suite](num_tasks, slip, suite_seed, width, height)``, whose
    goal means and standard deviations are drawn
    :math:`\mu_{ig} \sim \mathcal U(1, 10)`, :math:`\sigma_{ig} \sim \mathcal U(0.5, 3)`
    (:func:`~btlt_ppl.envs.suites.four_corner_suite`).

    Parameters
    ----------
    world, params : GridWorld, EnvParams, optional
        Hand-built configuration.
    slip : float, optional
        In [0, 1].
    goal_mean, goal_std : float or sequence of float, optional
        One value for every goal, or one per goal; ``goal_std > 0``.
    width, height : int, optional
        Grid size, at least 2.
    absorbing : bool, optional
        Whether entering a goal ends the episode.
    suite : {"four_corner", "single_goal"}, optional
        A seeded task suite.
    task : int, optional
        Index into the suite, in ``[0, num_tasks)``; required with ``suite``.
    suite_seed : int
        The suite's seed, >= 0.
    num_tasks : int
        Tasks in the suite, >= 1.

    Raises
    ------
    ValueError
        For a value outside the ranges above, an unknown ``suite``, ``task``
        without ``suite`` or with an index outside the suite, or arguments
        from two of the three ways.
    TypeError
        When ``absorbing`` is not a bool or ``world``/``params`` have the wrong type.
    """
    if world is not None and not isinstance(world, GridWorld):
        raise TypeError(f"world must be a GridWorld; got {type(world).__name__}")
    if params is not None and not isinstance(params, EnvParams):
        raise TypeError(f"params must be EnvParams; got {type(params).__name__}")
    shape_args = {"width": width, "height": height, "absorbing": absorbing}
    task_args = {"goal_mean": goal_mean, "goal_std": goal_std}
    if suite is None:
        if task is not None:
            raise ValueError(f"task={task!r} needs suite=, one of {tuple(SUITES)}")
        given = [k for k, v in (shape_args | task_args | {"slip": slip}).items() if v is not None]
        if world is not None and any(shape_args[k] is not None for k in shape_args):
            raise ValueError(f"give world= or {[k for k in shape_args if shape_args[k] is not None]}, not both")
        if params is not None and given and any(k in given for k in ("slip", *task_args)):
            raise ValueError("give params= or slip=/goal_mean=/goal_std=, not both")
        if world is None:
            world = GridWorld(
                10 if width is None else width,
                10 if height is None else height,
                absorbing=True if absorbing is None else _check_flag("absorbing", absorbing),
            )
        if params is None:
            params = world.make_params(
                0.01 if slip is None else slip,
                10.0 if goal_mean is None else goal_mean,
                1.0 if goal_std is None else goal_std,
            )
        return world, params
    if suite not in SUITES:
        raise ValueError(f"suite must be one of {tuple(SUITES)}; got {suite!r}")
    clashing = [k for k, v in (task_args | {"absorbing": absorbing, "world": world, "params": params}).items() if v is not None]
    if clashing:
        raise ValueError(f"suite={suite!r} fixes {clashing}; give them without suite= or drop them")
    num_tasks = _check_int("num_tasks", num_tasks, 1)
    if task is None:
        raise ValueError(f"suite={suite!r} needs task=, an integer in [0, {num_tasks})")
    if isinstance(task, (bool, np.bool_)) or not isinstance(task, (int, np.integer)) or not 0 <= task < num_tasks:
        raise ValueError(f"task must be an integer in [0, {num_tasks}) (num_tasks={num_tasks}); got {task!r}")
    tasks = SUITES[suite](
        num_tasks,
        0.01 if slip is None else slip,
        _check_int("suite_seed", suite_seed, 0),
        10 if width is None else width,
        10 if height is None else height,
    )
    return tasks.world, tasks.task(int(task))

# Heading arrows for the text rendering, north first, clockwise.
_ARROWS = "↑↗→↘↓↙←↖"
_CELL_PIXELS = 16
_COLOURS = {
    "floor": (235, 235, 235),
    "goal": (60, 170, 75),
    "inactive_goal": (190, 220, 195),
    "agent": (40, 70, 200),
    "nose": (250, 200, 40),
}


class GridWorldEnv(gymnasium.Env):
    """Gymnasium environment of the paper's complex grid world.

    Parameters
    ----------
    world : GridWorld, optional
        Static configuration; default ``GridWorld()`` (10 x 10, four corner goals).
    params : EnvParams, optional
        Task parameters; default ``world.default_params()``.
    render_mode : {None, "ansi", "rgb_array"}
    reward_key : {"pair", "transition"}
        Which flat reward key ``info["reward_key"]`` reports
        (:func:`btlt_ppl.envs.keys.key_index`): ``s * A + a``, or the transition
        key ``(s * A + a) * K + k*`` of the observed next state.
    **task
        ``slip``, ``goal_mean``, ``goal_std``, ``width``, ``height``,
        ``absorbing``, ``suite``, ``task``, ``suite_seed``, ``num_tasks``:
        the configuration of :func:`task_config`, which validates them.

    Notes
    -----
    ``observation_space`` is ``Discrete(world.num_states)`` with the state index
    ``(y * width + x) * 8 + heading``; :meth:`decode` inverts it. ``step``
    returns ``terminated`` when an absorbing goal is entered and never
    truncates (the registered id adds a time limit). Its ``info`` carries the
    realised outcome: ``slipped``, ``slip_direction``, ``outcome``,
    ``hit_wall``, ``goal``, ``next_state`` and ``prob``, and the step's
    ``reward_key``.
    """

    metadata: ClassVar[dict] = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        world: GridWorld | None = None,
        params: EnvParams | None = None,
        render_mode=None,
        reward_key: str = "pair",
        **task,
    ):
        self.reward_key = check_reward_key(reward_key)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None, 'ansi' or 'rgb_array'; got {render_mode!r}"
            )
        self.world, self.params = task_config(world, params, **task)
        self.params = self.world.check_params(self.params, batched=False)
        self.render_mode = render_mode
        self.observation_space = spaces.Discrete(self.world.num_states)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self._reset_fn = jax.jit(self.world.reset)
        self._step_fn = jax.jit(self.world.step)
        self._key = None
        self._state = None

    def decode(self, obs) -> tuple[int, int, int]:
        """``(x, y, heading)`` of a state index."""
        return tuple(int(v) for v in self.world.decode(int(obs)))

    def _next_key(self):
        self._key, key = jax.random.split(self._key)
        return key

    def _placed_state(self, placed) -> EnvState:
        try:
            x, y, heading = (int(v) for v in placed)
        except (TypeError, ValueError):
            raise ValueError(
                f"options['state'] must be (x, y, heading) integers; got {placed!r}"
            ) from None
        world = self.world
        if not (0 <= x < world.width and 0 <= y < world.height and 0 <= heading < NUM_HEADINGS):
            raise ValueError(
                f"options['state'] = {placed!r} is off the grid: need 0 <= x < {world.width}, "
                f"0 <= y < {world.height}, 0 <= heading < {NUM_HEADINGS}"
            )
        active = np.asarray(self.params.goal_active)
        for g, cell in enumerate(world.goals):
            if cell == (x, y) and active[g] and world.absorbing[g]:
                raise ValueError(
                    f"options['state'] = {placed!r} is on absorbing goal {g}, a terminal cell"
                )
        return EnvState(*(np.int32(v) for v in (x, y, heading)), np.bool_(False), np.int32(0))

    def reset(self, *, seed=None, options=None):
        """Start an episode; ``options={"state": (x, y, heading)}`` places the agent.

        ``options={"params": p}`` switches the task to the ``EnvParams`` ``p``
        (of the same world) from this episode on; with ``"keep_state": True``
        as well the agent stays where it is, so the task changes mid-run
        without warning to a learner that sees only the rewards.

        Raises
        ------
        ValueError
            When the placed state is off the grid, has a heading outside
            [0, 8) or lies on an active absorbing goal, or ``keep_state`` is
            asked for before the first reset.
        TypeError
            When ``options["params"]`` is not an ``EnvParams``.
        """
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.key(seed)
        elif self._key is None:
            self._key = jax.random.key(int(self.np_random.integers(2**63 - 1)))
        key = self._next_key()
        options = options or {}
        if "params" in options:
            if not isinstance(options["params"], EnvParams):
                raise TypeError(f"options['params'] must be an EnvParams; got {type(options['params']).__name__}")
            self.params = options["params"]
        if options.get("keep_state"):
            if self._state is None:
                raise ValueError("options['keep_state'] needs an earlier reset: there is no state to keep")
            state = self._state
        elif "state" in options:
            state = self._placed_state(options["state"])
        else:
            _, state = self._reset_fn(key, self.params)
        self._state = state
        obs = int(self.world.encode(int(state.x), int(state.y), int(state.heading)))
        return obs, {}

    def step(self, action):
        """Advance one world step.

        Raises
        ------
        ValueError
            When ``action`` is not in ``{0, 1, 2, 3}``.
        """
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an integer in [0, {NUM_ACTIONS}); got {action!r}")
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        previous = self.world.encode(int(self._state.x), int(self._state.y), int(self._state.heading))
        obs, state, reward, done, info = self._step_fn(
            self._next_key(), self._state, int(action), self.params
        )
        self._state = state
        info = {name: np.asarray(value).item() for name, value in jax.device_get(info).items()}
        pair = previous * NUM_ACTIONS + int(action)
        info["reward_key"] = int(key_index(self.world, self.reward_key, pair, info["outcome"]))
        return int(obs), float(reward), bool(done), False, info

    def render(self):
        """A text grid (``"ansi"``, north up) or an RGB image (``"rgb_array"``)."""
        if self.render_mode is None or self._state is None:
            return None
        world, state = self.world, self._state
        x, y, heading = int(state.x), int(state.y), int(state.heading)
        active = np.asarray(self.params.goal_active)
        goal_at = {cell: bool(active[g]) for g, cell in enumerate(world.goals)}
        if self.render_mode == "ansi":
            rows = []
            for row in reversed(range(world.height)):
                line = []
                for col in range(world.width):
                    if (col, row) == (x, y):
                        line.append(_ARROWS[heading])
                    elif (col, row) in goal_at:
                        line.append("G" if goal_at[(col, row)] else "g")
                    else:
                        line.append(".")
                rows.append("".join(line))
            return "\n".join(rows) + "\n"
        n = _CELL_PIXELS
        image = np.empty((world.height * n, world.width * n, 3), np.uint8)
        image[:] = _COLOURS["floor"]

        def paint(col, row, colour, y0=0, y1=n, x0=0, x1=n):
            top = (world.height - 1 - row) * n
            image[top + y0 : top + y1, col * n + x0 : col * n + x1] = colour

        for (col, row), is_active in goal_at.items():
            paint(col, row, _COLOURS["goal" if is_active else "inactive_goal"])
        paint(x, y, _COLOURS["agent"], 2, n - 2, 2, n - 2)
        # A nose one third of the way toward the heading shows where "forward" goes.
        dx, dy = np.sin(np.pi * heading / 4), np.cos(np.pi * heading / 4)
        cx, cy = int(n / 2 + dx * n / 3), int(n / 2 - dy * n / 3)
        paint(x, y, _COLOURS["nose"], cy - 2, cy + 2, cx - 2, cx + 2)
        return image


class GridWorldVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`GridWorldEnv` stepped by one ``jax.vmap`` (module docstring).

    Parameters
    ----------
    num_envs : int
        Number of environments, >= 1.
    max_episode_steps : int
        Steps after which an episode is truncated, >= 1.
    reward_key : {"pair", "transition"}
        As for :class:`GridWorldEnv`; ``info["reward_key"]`` is an array.
    **task
        The configuration of :func:`task_config` (``world``, ``params``,
        ``slip``, ``suite``, ``task``, ...), shared by every copy.

    Raises
    ------
    ValueError
        For ``num_envs`` or ``max_episode_steps`` below 1, and as :func:`task_config`.
    """

    metadata: ClassVar[dict] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        reward_key: str = "pair",
        render_mode=None,
        **task,
    ):
        if render_mode is not None:
            raise ValueError(f"render_mode must be None for the vector env; got {render_mode!r}")
        self.num_envs = _check_int("num_envs", num_envs, 1)
        self.max_episode_steps = _check_int("max_episode_steps", max_episode_steps, 1)
        self.reward_key = check_reward_key(reward_key)
        self.render_mode = None
        self.world, self.params = task_config(**task)
        self.single_observation_space = spaces.Discrete(self.world.num_states)
        self.single_action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        world, params = self.world, self.params

        def split(keys):
            both = jax.vmap(jax.random.split)(keys)
            return both[:, 0], both[:, 1]

        def reset_all(keys):
            keys, subkeys = split(keys)
            obs, state = jax.vmap(world.reset, in_axes=(0, None))(subkeys, params)
            return keys, obs, state

        def step_all(keys, state, actions, needs_reset):
            keys, subkeys = split(keys)

            def one(key, state, action, fresh):
                stepped = world.step(key, state, action, params)
                obs0, state0 = world.reset(key, params)
                outcome = jnp.where(fresh, 0, stepped[4]["outcome"])
                pair = world.encode(state.x, state.y, state.heading) * NUM_ACTIONS + action
                reward_key = key_index(world, self.reward_key, pair, outcome)
                info = stepped[4] | {"reward_key": reward_key}
                pick = lambda a, b: jnp.where(fresh, a, b)
                return (
                    pick(obs0, stepped[0]),
                    jax.tree.map(pick, state0, stepped[1]),
                    pick(jnp.zeros_like(stepped[2]), stepped[2]),
                    pick(False, stepped[3]),
                    info,
                )

            return (keys, *jax.vmap(one)(subkeys, state, actions, needs_reset))

        self._reset_fn = jax.jit(reset_all)
        self._step_fn = jax.jit(step_all)
        self._keys = None
        self._state = None
        self._needs_reset = np.zeros(self.num_envs, bool)

    def reset(self, *, seed=None, options=None):
        """Reset every environment; environment ``i`` gets ``jax.random.key(seed + i)``.

        Raises
        ------
        ValueError
            When ``seed`` is not None or an integer >= 0, or ``options`` is given.
        """
        super().reset(seed=seed)
        if options:
            raise ValueError(f"options are not supported by the vector env; got {options!r}")
        if seed is not None:
            seed = _check_int("seed", seed, 0)
            self._keys = jax.vmap(jax.random.key)(jnp.arange(self.num_envs) + seed)
        elif self._keys is None:
            start = int(self.np_random.integers(2**62))
            self._keys = jax.vmap(jax.random.key)(jnp.arange(self.num_envs) + start)
        self._keys, obs, self._state = self._reset_fn(self._keys)
        self._needs_reset = np.zeros(self.num_envs, bool)
        return np.asarray(obs, np.int64), {}

    def step(self, actions):
        """Step every environment; those whose episode ended at the last step reset instead.

        Raises
        ------
        ValueError
            When ``actions`` is not ``num_envs`` integers in ``{0, 1, 2, 3}``.
        RuntimeError
            When called before :meth:`reset`.
        """
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"actions must be {self.num_envs} integers; got {actions!r}")
        if not np.all((actions >= 0) & (actions < NUM_ACTIONS)):
            raise ValueError(f"actions must lie in [0, {NUM_ACTIONS}); got {actions!r}")
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        needs_reset = self._needs_reset
        self._keys, obs, self._state, reward, terminated, info = self._step_fn(
            self._keys, self._state, jnp.asarray(actions, jnp.int32), jnp.asarray(needs_reset)
        )
        terminated = np.asarray(terminated)
        truncated = (np.asarray(self._state.time) >= self.max_episode_steps) & ~terminated & ~needs_reset
        self._needs_reset = terminated | truncated
        info = {name: np.asarray(value) for name, value in jax.device_get(info).items()}
        return np.asarray(obs, np.int64), np.asarray(reward, np.float64), terminated, truncated, info


def register_envs() -> None:
    """Register ``btlt/GridWorld-v0`` (1,000-step time limit, a vector entry point) with Gymnasium, once."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID,
            entry_point="btlt_ppl.envs.gym_env:GridWorldEnv",
            vector_entry_point="btlt_ppl.envs.gym_env:GridWorldVectorEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
        )
