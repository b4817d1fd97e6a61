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

Gymnasium 1.x loads no plugin entry points: :func:`register_envs` runs when
:mod:`btlt_ppl.envs` is imported, and ``gymnasium.make("btlt_ppl.envs:btlt/GridWorld-v0")``
imports it on demand.
"""

from __future__ import annotations

from typing import ClassVar

import gymnasium
import jax
import numpy as np
from gymnasium import spaces

from btlt_ppl.envs.grid import NUM_ACTIONS, NUM_HEADINGS, EnvParams, EnvState, GridWorld
from btlt_ppl.envs.keys import check_reward_key, key_index

__all__ = ["ENV_ID", "GridWorldEnv", "register_envs"]

ENV_ID = "btlt/GridWorld-v0"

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
    ):
        self.reward_key = check_reward_key(reward_key)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None, 'ansi' or 'rgb_array'; got {render_mode!r}"
            )
        self.world = GridWorld() if world is None else world
        if not isinstance(self.world, GridWorld):
            raise TypeError(f"world must be a GridWorld; got {type(self.world).__name__}")
        self.params = self.world.default_params() if params is None else self.world.check_params(params, batched=False)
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


def register_envs() -> None:
    """Register ``btlt/GridWorld-v0`` (1,000-step time limit) with Gymnasium, once."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(
            id=ENV_ID, entry_point="btlt_ppl.envs.gym_env:GridWorldEnv", max_episode_steps=1000
        )
