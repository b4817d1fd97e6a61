"""The experiment kit the validation suites share: random exploration, target parameters, budgets, settle steps."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from btlt_ppl.envs.grid import NUM_ACTIONS, EnvParams
from btlt_ppl.learning.library import TaskLibrary
from btlt_ppl.learning.rollout import localization_scan
from btlt_ppl.validation.sizes import check_count

__all__ = ["censored_median", "check_budgets", "curve_steps", "explore", "settle_step", "target_params"]


def check_budgets(budgets, num_steps: int) -> list[int]:
    """``budgets`` as increasing step counts in ``[1, num_steps]``, or ``ValueError``."""
    budgets = [check_count("budgets entry", b) for b in budgets]
    if not budgets or sorted(set(budgets)) != budgets or budgets[-1] > num_steps:
        raise ValueError(
            f"budgets must be increasing step counts in [1, num_steps={num_steps}]; got {budgets!r}"
        )
    return budgets


def curve_steps(num_steps: int, num_points: int) -> np.ndarray:
    """About ``num_points`` distinct step numbers, log-spaced from 1 to ``num_steps``."""
    return np.unique(np.geomspace(1, num_steps, num_points).round().astype(int))


def target_params(library: TaskLibrary, targets) -> EnvParams:
    """The reward parameters of tasks ``targets``, stacked for :func:`explore`."""
    return jax.tree.map(lambda x: jnp.asarray(x)[np.asarray(targets)], library.tasks)


def explore(keys, params, localizer, world, num_steps: int):
    """Random exploration of target ``params[j]`` with key ``keys[j]``, vmapped over ``j``.

    A :class:`~btlt_ppl.learning.rollout.StepRecord` with leading ``[run, step]`` axes;
    pure, for use inside a caller's ``jit``. Random actions ignore Q-values.
    """
    no_q = jnp.zeros((1, world.num_states, NUM_ACTIONS))
    scan = partial(
        localization_scan, world=world, localizer=localizer, q_values=no_q, num_steps=num_steps
    )
    return jax.vmap(lambda key, p: scan(key, params=p))(keys, params)


def settle_step(ok):
    r"""First 1-based step from which ``ok`` holds to the end of the last axis.

    .. math:: \tau = 2 + \max\,\{t : \neg\,\mathrm{ok}_t\} \quad (t = 0, \dots, N - 1;\ \max \emptyset = -1)

    so a run that holds throughout settles at step 1, and one that fails at its
    last step gets :math:`N + 1`: a right-censored time (never NaN). Accepts
    NumPy or JAX booleans ``[..., N]``; returns integers ``[...]``.
    """
    ok = jnp.asarray(ok, bool)
    t = jnp.arange(ok.shape[-1])
    return jnp.max(jnp.where(ok, -1, t), axis=-1) + 2


def censored_median(steps, num_steps: int, axis=-1):
    r"""Median of settle steps along ``axis``, a censored step (``> num_steps``) counted as :math:`+\infty`.

    The median is therefore ``inf`` when more than half the runs never settled.
    """
    steps = np.asarray(steps, float)
    return np.median(np.where(steps > num_steps, np.inf, steps), axis=axis)
