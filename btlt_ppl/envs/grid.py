r"""The paper's complex grid world as a pure JAX environment (SPEC section 4).

A ``width x height`` grid; the agent stands on a cell ``(x, y)`` facing one of
eight headings 45 degrees apart. Heading 0 is north (+y) and headings go
clockwise: 1 NE (+x, +y), 2 E (+x), 3 SE, 4 S (-y), 5 SW, 6 W (-x), 7 NW.

Actions: ``TURN_LEFT`` (heading - 1), ``TURN_RIGHT`` (heading + 1), both
deterministic and free; ``FORWARD`` and ``BACKWARD`` move to the neighbouring
cell in (or against) the heading. A move *slips* with probability ``slip``: its
displacement is rotated by -45 degrees (counter-clockwise, outcome 1) or +45
degrees (clockwise, outcome 2), each with probability ``slip / 2``:

.. math::

    P(\text{outcome}) = \begin{cases}
        1 - \mathrm{slip} & \text{intended (0)} \\
        \mathrm{slip}/2   & \text{counter-clockwise (1)} \\
        \mathrm{slip}/2   & \text{clockwise (2)}
    \end{cases}

The reward of a step is

.. math::

    r = -3\,[\text{wall}] - 1\,[\text{backward}]
        + [\text{goal } g \text{ entered}]\; \mathcal N(\mu_g, \sigma_g^2),

where a wall hit (destination off the grid) leaves the agent in place, and a
goal is entered when a move succeeds and lands on an active goal cell. Entering
an absorbing goal ends the episode.

The module follows gymnax: :class:`GridWorld` is the static, hashable
configuration (what fixes array shapes), :class:`EnvParams` the numbers that can
be ``vmap``-ped (slip, goal means and standard deviations, which goals are
active) and :class:`EnvState` the dynamic state. ``reset`` and ``step`` are pure
and jittable. The geometry of one outcome lives in :meth:`GridWorld.outcome`,
which both the sampler here and the exact model (:mod:`btlt_ppl.envs.exact`)
use.

References
----------
J. Carroll and K. Seppi, "A Bayesian Technique for Task Localization in
Multiple Goal Markov Decision Processes", ICMLA 2004, section 4 and figure 2.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from btlt_ppl.inference.checks import check_count, check_finite, check_positive, concrete

__all__ = [
    "BACKWARD",
    "BACKWARD_REWARD",
    "FORWARD",
    "NUM_ACTIONS",
    "NUM_HEADINGS",
    "NUM_OUTCOMES",
    "TURN_LEFT",
    "TURN_RIGHT",
    "WALL_REWARD",
    "EnvParams",
    "EnvState",
    "GridWorld",
]

TURN_LEFT = 0
TURN_RIGHT = 1
FORWARD = 2
BACKWARD = 3
NUM_ACTIONS = 4
NUM_HEADINGS = 8
#: Outcomes of one action: intended, slipped counter-clockwise, slipped clockwise.
NUM_OUTCOMES = 3
WALL_REWARD = -3.0
BACKWARD_REWARD = -1.0

# Displacement of heading h: north (+y) first, then clockwise in 45 degree steps.
_DX = np.array([0, 1, 1, 1, 0, -1, -1, -1], np.int32)
_DY = np.array([1, 1, 0, -1, -1, -1, 0, 1], np.int32)
# Rotation of the displacement direction, in headings, for outcomes 0, 1, 2.
_OUTCOME_ROTATION = np.array([0, -1, 1], np.int32)


class EnvParams(NamedTuple):
    r"""Numeric parameters of one task; every field may carry leading batch axes.

    Parameters
    ----------
    slip : array
        Probability in [0, 1] that a move slips 45 degrees (half each way).
    goal_mean : array [G]
        :math:`\mu_g`, the mean reward of entering goal ``g``.
    goal_std : array [G]
        :math:`\sigma_g > 0`, its standard deviation.
    goal_active : bool array [G]
        Where False the goal cell is an ordinary cell. One static
        :class:`GridWorld` whose goals are the union of a suite's goal cells
        then serves every task of the suite, so tasks can be ``vmap``-ped.
    """

    slip: jnp.ndarray
    goal_mean: jnp.ndarray
    goal_std: jnp.ndarray
    goal_active: jnp.ndarray


class EnvState(NamedTuple):
    """Dynamic state (int32 position, heading and step count; bool episode end)."""

    x: jnp.ndarray
    y: jnp.ndarray
    heading: jnp.ndarray
    done: jnp.ndarray
    time: jnp.ndarray


class Outcome(NamedTuple):
    """Deterministic result of one (state, action, outcome) triple.

    ``goal_hit`` is a [G] mask of the goal entered (at most one True).
    """

    x: jnp.ndarray
    y: jnp.ndarray
    heading: jnp.ndarray
    hit_wall: jnp.ndarray
    is_backward: jnp.ndarray
    goal_hit: jnp.ndarray


@dataclasses.dataclass(frozen=True)
class GridWorld:
    """Static configuration of the grid world (hashable: usable as a jit static argument).

    Parameters
    ----------
    width, height : int
        Grid size, each at least 2. ``x`` lies in ``[0, width)``, ``y`` in
        ``[0, height)``.
    goals : tuple of (x, y), optional
        Goal cells, on the grid and distinct. Default: the four corners.
    absorbing : bool or tuple of bool
        Whether entering each goal ends the episode (one flag for all goals,
        or one per goal).

    Raises
    ------
    ValueError
        When the grid is smaller than 2 x 2, a goal is off the grid or
        duplicated, the goals cover every cell (no start cell would remain), or
        ``absorbing`` has the wrong length.
    """

    width: int = 10
    height: int = 10
    goals: tuple | None = None
    absorbing: bool | tuple = True

    def __post_init__(self):
        for name in ("width", "height"):
            object.__setattr__(self, name, check_count(name, getattr(self, name), 2))
        goals = self.goals
        if goals is None:
            goals = (
                (0, 0),
                (self.width - 1, 0),
                (0, self.height - 1),
                (self.width - 1, self.height - 1),
            )
        goals = tuple((int(gx), int(gy)) for gx, gy in goals)
        for i, (gx, gy) in enumerate(goals):
            if not (0 <= gx < self.width and 0 <= gy < self.height):
                raise ValueError(
                    f"goals[{i}] = {(gx, gy)} is off the grid: "
                    f"need 0 <= x < {self.width}, 0 <= y < {self.height}"
                )
        if len(set(goals)) != len(goals):
            duplicated = next(g for g in goals if goals.count(g) > 1)
            raise ValueError(f"goals must be distinct cells; {duplicated} appears more than once")
        if len(goals) >= self.width * self.height:
            raise ValueError(
                f"goals cover all {self.width * self.height} cells; "
                "at least one start cell must remain"
            )
        absorbing = self.absorbing
        if isinstance(absorbing, (bool, np.bool_)):
            absorbing = (bool(absorbing),) * len(goals)
        absorbing = tuple(bool(a) for a in absorbing)
        if len(absorbing) != len(goals):
            raise ValueError(
                f"absorbing must be a bool or have one flag per goal ({len(goals)}); "
                f"got {len(absorbing)}"
            )
        object.__setattr__(self, "goals", goals)
        object.__setattr__(self, "absorbing", absorbing)

    @property
    def num_cells(self) -> int:
        """``width * height``."""
        return self.width * self.height

    @property
    def num_states(self) -> int:
        """``width * height * 8``."""
        return self.num_cells * NUM_HEADINGS

    @property
    def num_actions(self) -> int:
        """4."""
        return NUM_ACTIONS

    @property
    def num_goals(self) -> int:
        """The number of goal cells ``G``."""
        return len(self.goals)

    def encode(self, x, y, heading):
        """State index ``s = (y * width + x) * 8 + heading``."""
        return (y * self.width + x) * NUM_HEADINGS + heading

    def decode(self, s):
        """Inverse of :meth:`encode`: ``(x, y, heading)``."""
        cell, heading = s // NUM_HEADINGS, s % NUM_HEADINGS
        return cell % self.width, cell // self.width, heading

    def default_params(self) -> EnvParams:
        """Slip 1 % (the paper's figure 3), every goal active with mean 10 and std 1."""
        return self.make_params(0.01, 10.0, 1.0)

    def make_params(self, slip, goal_mean, goal_std, goal_active=None) -> EnvParams:
        """Validated :class:`EnvParams` for this world.

        Parameters
        ----------
        slip : float
            In [0, 1].
        goal_mean, goal_std : float or array [G]
            A scalar is broadcast to every goal; ``goal_std > 0``.
        goal_active : bool array [G], optional
            Default: every goal active.

        Raises
        ------
        ValueError
            When ``slip`` is outside [0, 1], a goal std is not positive, a goal
            mean is not finite or a length differs from ``num_goals``.
        """
        slip_value = np.asarray(slip)
        if slip_value.shape != () or not (np.isfinite(slip_value) and 0 <= slip_value <= 1):
            raise ValueError(f"slip must be a scalar in [0, 1]; got {slip!r}")
        dtype = jnp.result_type(float)
        goal_active = np.ones(self.num_goals, bool) if goal_active is None else goal_active
        fields = {}
        for name, value in (
            ("goal_mean", goal_mean),
            ("goal_std", goal_std),
            ("goal_active", goal_active),
        ):
            value = np.asarray(value)
            if value.ndim == 0:
                value = np.broadcast_to(value, (self.num_goals,))
            if value.shape != (self.num_goals,):
                raise ValueError(
                    f"{name} must be a scalar or have shape ({self.num_goals},); got {value.shape}"
                )
            fields[name] = value
        if not np.all(np.isfinite(fields["goal_mean"])):
            raise ValueError(f"goal_mean must be finite; got {goal_mean!r}")
        if self.num_goals:
            check_positive("goal_std", fields["goal_std"])
        return EnvParams(
            slip=jnp.asarray(slip_value, dtype),
            goal_mean=jnp.asarray(fields["goal_mean"], dtype),
            goal_std=jnp.asarray(fields["goal_std"], dtype),
            goal_active=jnp.asarray(fields["goal_active"], bool),
        )

    def check_params(self, params: EnvParams, *, batched: bool = True) -> EnvParams:
        """``params`` unchanged, or an error naming the first field that is not a task of this world.

        Every field may carry leading batch axes (when ``batched``); goal
        fields end in ``[G]``. Tracers are not checked.

        Raises
        ------
        TypeError
            When ``params`` is not :class:`EnvParams` or ``goal_active`` is not boolean.
        ValueError
            When ``slip`` is outside [0, 1], a goal mean is not finite, a goal
            std is not finite and > 0, a goal field does not end in
            ``[num_goals]``, or (not ``batched``) a field has batch axes.
        """
        if not isinstance(params, EnvParams):
            raise TypeError(f"params must be EnvParams; got {type(params).__name__}")
        slip = concrete(params.slip)
        if slip is not None:
            if slip.dtype.kind not in "iuf":
                raise TypeError(f"slip must be a real number; got dtype {slip.dtype}")
            bad = ~(np.isfinite(slip) & (slip >= 0) & (slip <= 1))
            if bad.any():
                raise ValueError(f"slip must lie in [0, 1]; got {slip[bad].flat[0]!r}")
            if not batched and slip.ndim != 0:
                raise ValueError(f"slip must be a scalar for one task; got shape {slip.shape}")
        for name in ("goal_mean", "goal_std", "goal_active"):
            value = getattr(params, name)
            shape = np.shape(value)
            if shape[-1:] != (self.num_goals,) or (not batched and len(shape) != 1):
                raise ValueError(
                    f"{name} must have shape ({self.num_goals},) (one entry per goal of this "
                    f"{self.width} x {self.height} world){' after batch axes' if batched else ''}; got {shape}"
                )
        active = concrete(params.goal_active)
        if active is not None and active.dtype != np.bool_:
            raise TypeError(f"goal_active must be boolean; got dtype {active.dtype}")
        check_finite("goal_mean", params.goal_mean)
        if self.num_goals:
            check_positive("goal_std", params.goal_std)
        return params

    @partial(jax.jit, static_argnums=0)
    def outcome(self, x, y, heading, action, outcome, params: EnvParams) -> Outcome:
        """Where ``action`` leads from ``(x, y, heading)`` when ``outcome`` (0, 1, 2) happens.

        A turn ignores ``outcome``. A move rotates its displacement direction
        by ``-45, 0, +45`` degrees for outcomes ``1, 0, 2``; off the grid it
        stays and flags the wall. The result is deterministic: the sampler and
        the exact model share it.
        """
        is_move = action >= FORWARD
        is_backward = action == BACKWARD
        turn = jnp.where(action == TURN_LEFT, -1, jnp.where(action == TURN_RIGHT, 1, 0))
        new_heading = (heading + turn) % NUM_HEADINGS
        direction = (
            heading + 4 * is_backward + jnp.asarray(_OUTCOME_ROTATION)[outcome]
        ) % NUM_HEADINGS
        tx = x + jnp.where(is_move, jnp.asarray(_DX)[direction], 0)
        ty = y + jnp.where(is_move, jnp.asarray(_DY)[direction], 0)
        hit_wall = (tx < 0) | (tx >= self.width) | (ty < 0) | (ty >= self.height)
        nx = jnp.where(hit_wall, x, tx)
        ny = jnp.where(hit_wall, y, ty)
        goal_x = np.array([g[0] for g in self.goals], np.int32)
        goal_y = np.array([g[1] for g in self.goals], np.int32)
        moved = is_move & ~hit_wall
        goal_hit = (
            (goal_x == nx[..., None])
            & (goal_y == ny[..., None])
            & params.goal_active
            & moved[..., None]
        )
        return Outcome(nx, ny, new_heading, hit_wall, is_backward, goal_hit)

    def reset(self, key, params: EnvParams):
        """Start on a uniformly random non-goal cell and heading.

        Active goal cells are excluded; inactive ones are ordinary cells.

        Returns
        -------
        obs : int32
            The state index.
        state : EnvState
        """
        active = jnp.broadcast_to(params.goal_active, (self.num_goals,))
        num_free = self.num_cells - jnp.sum(active)
        # Each random draw is materialised once (optimization_barrier): XLA would
        # otherwise copy its Threefry hash into every fusion that reads it, and
        # a rollout step computed the start's draw once per state field.
        rank = jax.lax.optimization_barrier(jax.random.randint(key, (), 0, num_free * NUM_HEADINGS))
        cell, heading = rank // NUM_HEADINGS, rank % NUM_HEADINGS
        # The rank-th free cell: walk the excluded cells in increasing order and
        # skip each one at or below the running index (one draw, no G-long logits).
        order = sorted(
            range(self.num_goals), key=lambda g: self.goals[g][1] * self.width + self.goals[g][0]
        )
        for g in order:
            gx, gy = self.goals[g]
            cell = cell + (active[g] & (gy * self.width + gx <= cell))
        state = EnvState(
            x=(cell % self.width).astype(jnp.int32),
            y=(cell // self.width).astype(jnp.int32),
            heading=heading.astype(jnp.int32),
            done=jnp.zeros((), bool),
            time=jnp.zeros((), jnp.int32),
        )
        return self.encode(state.x, state.y, state.heading), state

    def step(self, key, state: EnvState, action, params: EnvParams):
        """One step of the world.

        The dynamics do not look at ``state.done``: after an absorbing goal the
        caller resets (or uses :meth:`step_auto_reset`).

        Returns
        -------
        obs : int32
        state : EnvState
        reward : float
        done : bool
            True when an absorbing goal was entered.
        info : dict
            ``slipped`` (bool), ``slip_direction`` (-1 counter-clockwise, 0,
            +1 clockwise), ``outcome`` (0 intended, 1 ccw, 2 cw), ``hit_wall``,
            ``goal`` (index entered or -1), ``next_state`` and ``prob`` (the
            probability of the realised outcome).

        Raises
        ------
        ValueError
            When a concrete ``action`` is not in {0, 1, 2, 3}.
        """
        value = concrete(action)
        if value is not None and not np.all((value >= 0) & (value < NUM_ACTIONS)):
            raise ValueError(f"action must be in [0, {NUM_ACTIONS}); got {action!r}")
        key_slip, key_goal = jax.random.split(key)
        slip = params.slip
        # The draws are materialised once, as in reset().
        u = jax.lax.optimization_barrier(jax.random.uniform(key_slip, dtype=slip.dtype))
        is_move = action >= FORWARD
        outcome = jnp.where(
            is_move, jnp.where(u < slip / 2, 1, jnp.where(u < slip, 2, 0)), 0
        ).astype(jnp.int32)
        result = self.outcome(state.x, state.y, state.heading, action, outcome, params)
        noise = jax.lax.optimization_barrier(jax.random.normal(key_goal, dtype=params.goal_mean.dtype))
        goal_draw = params.goal_mean + params.goal_std * noise
        reward = (
            WALL_REWARD * result.hit_wall
            + BACKWARD_REWARD * result.is_backward
            + jnp.sum(jnp.where(result.goal_hit, goal_draw, 0.0))
        ).astype(params.goal_mean.dtype)
        entered = jnp.any(result.goal_hit)
        done = jnp.any(result.goal_hit & jnp.asarray(self.absorbing, bool))
        next_state = EnvState(
            result.x.astype(jnp.int32),
            result.y.astype(jnp.int32),
            result.heading.astype(jnp.int32),
            done,
            state.time + 1,
        )
        obs = self.encode(next_state.x, next_state.y, next_state.heading)
        prob = jnp.where(is_move, jnp.where(outcome == 0, 1 - slip, slip / 2), 1.0)
        info = {
            "slipped": outcome != 0,
            "slip_direction": jnp.where(outcome == 1, -1, jnp.where(outcome == 2, 1, 0)).astype(
                jnp.int32
            ),
            "outcome": outcome,
            "hit_wall": result.hit_wall,
            "goal": jnp.where(entered, jnp.argmax(result.goal_hit), -1).astype(jnp.int32),
            "next_state": obs,
            "prob": prob.astype(slip.dtype),
        }
        return obs, next_state, reward, done, info

    def step_auto_reset(self, key, state: EnvState, action, params: EnvParams):
        """:meth:`step`, then a fresh :meth:`reset` wherever the episode ended.

        Returned ``obs`` and ``state`` are the reset ones after an absorbing
        goal; ``reward``, ``done`` and ``info`` (including ``info["next_state"]``,
        the goal state reached) describe the step itself. Keys:
        ``key_step, key_reset = jax.random.split(key)``.
        """
        key_step, key_reset = jax.random.split(key)
        obs, next_state, reward, done, info = self.step(key_step, state, action, params)
        reset_obs, reset_state = self.reset(key_reset, params)
        next_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, next_state)
        return jnp.where(done, reset_obs, obs), next_state, reward, done, info
