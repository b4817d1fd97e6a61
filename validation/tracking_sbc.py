r"""Simulation-based calibration of the tracking filter (the tracking suite's node ``sbc``).

Data are simulated from the tracking model itself
(:func:`~btlt_ppl.models.tracking.sample_tracking`, a small random library);
posterior task paths are drawn by forward filtering, backward sampling
(:func:`~btlt_ppl.inference.tracking_offline.sample_paths`). The ranks of the
number of switches, the first switch, the steps in the novel task and the task
at four steps must be uniform (:func:`~btlt_ppl.testing.sbc_uniformity_test`,
family-wise ``SBC_ALPHA`` over the quantities), and two negative controls must
fail: a filter with :math:`4h`, and one without the novel task.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from btlt_ppl.inference.normal_gamma import NormalGamma
from btlt_ppl.inference.tracking import Tracker, forward
from btlt_ppl.inference.tracking_offline import sample_paths, switch_points
from btlt_ppl.models.tracking import sample_tracking
from btlt_ppl.testing import sbc_uniformity_test
from btlt_ppl.validation.results import make_result

__all__ = ["SBC_ALPHA", "SBC_BINS", "SBC_QUANTITIES", "SBC_SWITCH_PROB", "sbc_node"]

SBC_QUANTITIES = ("num_switches", "first_switch", "steps_novel", "task_q1", "task_mid", "task_q3", "task_last")
#: Family-wise false-alarm rate of each SBC test (Bonferroni over its quantities).
SBC_ALPHA = 1e-3
SBC_BINS = 8
#: The simulated chain's h: a few switches and a novel run or so per simulated path.
SBC_SWITCH_PROB = 0.05

_SBC_TAG = 18


def _sbc_quantities(paths, num_tasks: int):
    steps = paths.shape[-1]
    switched = switch_points(paths)
    first = jnp.where(switched.any(-1), jnp.argmax(switched, -1), steps)
    at = paths[..., jnp.asarray([steps // 4, steps // 2, 3 * steps // 4, steps - 1])]
    return jnp.concatenate([jnp.stack([switched.sum(-1), first, (paths == num_tasks).sum(-1)], -1), at], -1)


def _sbc_library(key, num_tasks=3, num_keys=4):
    """A small random library of moderately learned tasks, for simulation-based calibration."""
    k1, k2, k3, k4 = jax.random.split(key, 4)
    shape = (num_tasks, num_keys)
    return NormalGamma(
        jax.random.normal(k1, shape),
        jax.random.uniform(k2, shape, minval=5.0, maxval=20.0),
        jax.random.uniform(k3, shape, minval=5.0, maxval=20.0),
        jax.random.uniform(k4, shape, minval=2.0, maxval=10.0),
    )


def _sbc_ranks(key, tracker: Tracker, library: NormalGamma, model: Tracker, num_steps: int, num_draws: int):
    """Ranks ``[quantity]`` of one simulation of ``model`` (with ``library``) among ``tracker``'s posterior path draws."""
    key_keys, key_sim, key_draws, key_ties = jax.random.split(key, 4)
    keys = jax.random.randint(key_keys, (num_steps,), 0, model.num_keys)
    sim = sample_tracking(key_sim, library, model.novel_prior, keys, model.switch_prob, model.log_init)
    _, record = forward(tracker, keys, sim.reward)
    draws = sample_paths(key_draws, tracker, record, num_draws)
    truth, drawn = _sbc_quantities(sim.task, model.num_tasks), _sbc_quantities(draws, model.num_tasks)
    ties = jnp.sum(drawn == truth, 0)
    return jnp.sum(drawn < truth, 0) + jax.random.randint(key_ties, truth.shape, 0, ties + 1)


@partial(jax.jit, static_argnames=("num_steps", "num_draws"))
def _sbc_batch(keys, tracker: Tracker, library: NormalGamma, model: Tracker, num_steps: int, num_draws: int):
    """:func:`_sbc_ranks` of every simulation key, one compiled program per tracker structure."""
    return jax.vmap(lambda k: _sbc_ranks(k, tracker, library, model, num_steps, num_draws))(keys)


def sbc_node(sizes: dict, seed: int):
    """The ``tracking/sbc`` node: SBC of the exact filter and its two negative controls.

    Parameters
    ----------
    sizes : dict
        ``sbc_sims`` simulations of ``sbc_steps`` steps, ``sbc_draws`` posterior paths each.
    seed : int
        Seeds the library, the simulations and the draws.

    Returns
    -------
    xarray.Dataset
        A labelled result: ``rank[case, simulation, quantity]``,
        ``p_value[case, quantity]``, ``passed[case]``, and the checks that the
        exact filter passes and both controls fail.
    """
    key = jax.random.fold_in(jax.random.key(seed), _SBC_TAG)
    library = _sbc_library(jax.random.fold_in(key, 0))
    h, steps = SBC_SWITCH_PROB, sizes["sbc_steps"]
    exact = Tracker.build(library, h, num_runs=steps)
    cases = {
        "exact": exact,
        "h_times_4": exact.replace(switch_prob=jnp.asarray(4 * h, exact.switch_prob.dtype)),
        "no_novel_task": Tracker.build(library, h, num_runs=0),
    }
    sim_keys = jax.random.split(jax.random.fold_in(key, 1), sizes["sbc_sims"])
    ranks, p_values, passed = [], [], []
    for tracker in cases.values():
        r = np.asarray(_sbc_batch(sim_keys, tracker, library, exact, steps, sizes["sbc_draws"]))
        test = sbc_uniformity_test({q: r[:, i] for i, q in enumerate(SBC_QUANTITIES)}, sizes["sbc_draws"],
                                   num_bins=SBC_BINS, alpha=SBC_ALPHA)
        ranks.append(r)
        p_values.append(test.pvalue)
        passed.append(test.passed)
    data_vars = {
        "rank": (("case", "simulation", "quantity"), np.stack(ranks)),
        "p_value": (("case", "quantity"), np.stack(p_values)),
        "passed": (("case",), np.array(passed)),
    }
    coords = {"case": list(cases), "simulation": np.arange(sizes["sbc_sims"]), "quantity": list(SBC_QUANTITIES)}
    checks = {
        "sbc_ranks_uniform_for_the_exact_filter": bool(passed[0]),
        "sbc_fails_for_a_filter_with_4h": not passed[1],
        "sbc_fails_for_a_filter_without_the_novel_task": not passed[2],
    }
    settings = {"switch_prob": h, "num_draws": sizes["sbc_draws"], "num_bins": SBC_BINS, "alpha": SBC_ALPHA}
    return make_result("tracking/sbc", data_vars, checks, settings, coords=coords)
