r"""Exact-versus-MCMC check of the task-identity posterior (SPEC sections 3 and 6).

Three cases, each a labelled result over the dimension ``task``:

===================  =========================================  ==============================
case                 model and sampler                          exact answer
===================  =========================================  ==============================
``marginal_gibbs``   :func:`task_identity_model`,               ``task_posterior(btlt_log_likelihood)``
                     ``DiscreteHMCGibbs``; estimate: the mean
                     of the indicator :math:`[T = i]`
``joint_nuts``       :func:`task_identity_joint_enumerated_model`,  ``task_posterior(joint_log_likelihood)``
                     NUTS with the task summed out; estimate:
                     the mean of :math:`P(T = i \mid \mu)`
``joint_gibbs``      :func:`task_identity_joint_model`,         the same
                     ``DiscreteHMCGibbs`` (NUTS for :math:`\mu`)
===================  =========================================  ==============================

:math:`z = (\hat p_i - p_i)/\mathrm{MCSE}_i` with ArviZ's MCSE, ESS and R-hat
of the per-draw estimate. Where a task is never (or always) drawn, ArviZ's
MCSE is 0; the i.i.d. binomial error :math:`\sqrt{p_i(1 - p_i)/N}` at the exact
probability then stands in, a lower bound on any chain's error.

The scenario (:func:`scenario`): 4 tasks, 6 pairs, library means
:math:`0.4 i` plus :math:`\mathcal N(0, 0.2^2)` noise, :math:`E[S^2] \approx 1`,
and a target drawn from task 1 with 0-3 rewards per pair, so that every task
keeps a probability of a few per cent or more and every indicator mixes.

False alarms on a correct posterior: :math:`|z| \le 4` fails with probability
:math:`6.3\times10^{-5}` per task, so about 0.08 % for the 12 of a run.
"""

from __future__ import annotations

from typing import NamedTuple

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr
from btlt_ppl.models.task_identity import (
    joint_log_likelihood,
    sample_task_identity,
    task_identity_joint_enumerated_model,
    task_identity_joint_model,
    task_identity_model,
)
from btlt_ppl.validation._result import make_result

from btlt_ppl.localize import btlt_log_likelihood, task_posterior
from btlt_ppl.normal_gamma import NormalGamma, RewardStats, posterior, reward_stats
from btlt_ppl.priors import across_library_prior

__all__ = ["CASES", "Scenario", "scenario", "task_identity_conjugacy", "task_identity_suite"]

CASES = ("marginal_gibbs", "joint_nuts", "joint_gibbs")
NUM_TASKS, NUM_PAIRS, TRUE_TASK = 4, 6, 1
#: Rewards per pair of the target; the 0 exercises the masking of unvisited pairs.
COUNTS = np.array([0, 1, 2, 3, 2, 1])

Z_MAX = 4.0
R_HAT_MAX = 1.01
ESS_MIN = 400

_SAMPLE_DIMS = ("chain", "draw")


class Scenario(NamedTuple):
    r"""A library and a target's data, for both models.

    Parameters
    ----------
    library : NormalGamma
        ``[n_tasks, P]``.
    count : array
        ``[P]`` target counts.
    target_mean : array
        ``[P]`` :math:`E[M_k]` under the across-library prior (marginal model).
    sample_mean : array
        ``[P]`` raw sample means (joint model, visited pairs only there).
    obs_scale : array
        ``[P]`` :math:`\sigma_p = 1/\sqrt{n_p}`, the noise of a mean of unit-variance rewards.
    """

    library: NormalGamma
    count: np.ndarray
    target_mean: np.ndarray
    sample_mean: np.ndarray
    obs_scale: np.ndarray


def scenario(seed: int = 0) -> Scenario:
    """The suite's library and target data (module docstring), from ``seed``."""
    rng = np.random.default_rng(seed)
    shape = (NUM_TASKS, NUM_PAIRS)
    theta = 0.4 * np.arange(NUM_TASKS)[:, None] + rng.normal(0, 0.2, shape)
    library = NormalGamma(theta, np.full(shape, 100.0), np.full(shape, 50.0), np.full(shape, 50.0))
    rewards = [theta[TRUE_TASK, p] + rng.normal(0, 1, n) for p, n in enumerate(COUNTS)]
    stats = [reward_stats(r) if len(r) else None for r in rewards]
    count = COUNTS.astype(float)
    sample_mean = np.array([float(s.mean) if s is not None else 0.0 for s in stats])
    m2 = np.array([float(s.m2) if s is not None else 0.0 for s in stats])
    target = posterior(across_library_prior(library), RewardStats(count, sample_mean, m2))
    return Scenario(
        library, count, np.asarray(target.theta), sample_mean, 1 / np.sqrt(np.maximum(count, 1))
    )


def _case_inputs(case: str, data: Scenario, log_likelihood_fn):
    """``(model, sampler, model kwargs, exact probabilities, per-draw estimate fn)``."""
    if case == "marginal_gibbs":
        target = NormalGamma(data.target_mean, 1.0, 2.0, 1.0)
        exact = task_posterior(log_likelihood_fn(data.library, target, data.count))
        kwargs = {"library": data.library, "count": data.count, "target_mean": data.target_mean}
        return task_identity_model, "discrete_hmc_gibbs", kwargs, exact
    visited = data.count >= 1
    library = NormalGamma(
        *(np.broadcast_to(x, data.library.theta.shape)[:, visited] for x in data.library)
    )
    kwargs = {
        "library": library,
        "count": data.count[visited],
        "obs_scale": data.obs_scale[visited],
        "sample_mean": data.sample_mean[visited],
    }
    exact = task_posterior(joint_log_likelihood(**kwargs))
    if case == "joint_nuts":
        return task_identity_joint_enumerated_model, "nuts", kwargs, exact
    return task_identity_joint_model, "discrete_hmc_gibbs", kwargs, exact


def _per_draw_probabilities(samples: dict) -> np.ndarray:
    """``[chain, draw, task]``: the Rao-Blackwellised ``task_probs``, else the indicator of ``task``."""
    if "task_probs" in samples:
        return np.asarray(samples["task_probs"])
    return (np.asarray(samples["task"])[..., None] == np.arange(NUM_TASKS)).astype(float)


def task_identity_conjugacy(
    case: str = "marginal_gibbs",
    *,
    seed: int = 0,
    num_warmup: int = 500,
    num_samples: int = 2000,
    num_chains: int = 2,
    log_likelihood_fn=btlt_log_likelihood,
) -> xr.Dataset:
    """Compare MCMC on one task-identity model with its exact posterior.

    Parameters
    ----------
    case : str
        One of :data:`CASES`.
    seed : int
        Seeds the scenario and the MCMC key.
    num_warmup, num_samples, num_chains : int
        MCMC settings.
    log_likelihood_fn : callable
        ``(library, target, count) -> [n_tasks]``, the closed form under test
        in ``marginal_gibbs``; a wrong one must make the case fail.

    Returns
    -------
    xarray.Dataset
        A labelled result: ``exact``, ``estimate``, ``mcse``, ``z``, ``r_hat``
        and ``ess`` over ``task``; ``num_divergent``; checks ``z_below_4``,
        ``r_hat_below_1_01``, ``ess_above_400`` and ``no_divergences``.

    Raises
    ------
    ValueError
        For an unknown case or non-positive sizes.
    """
    if case not in CASES:
        raise ValueError(f"case must be one of {CASES}; got {case!r}")
    sizes = {"num_warmup": num_warmup, "num_samples": num_samples, "num_chains": num_chains}
    for name, value in sizes.items():
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be a positive integer; got {value!r}")
    data = scenario(seed)
    model, sampler, kwargs, exact = _case_inputs(case, data, log_likelihood_fn)
    kwargs = {
        k: jnp.asarray(v) if not isinstance(v, NormalGamma) else NormalGamma(*map(jnp.asarray, v))
        for k, v in kwargs.items()
    }
    samples = sample_task_identity(jax.random.key(seed), model, sampler, **sizes, **kwargs)

    draws = xr.Dataset({"p": (_SAMPLE_DIMS + ("task",), _per_draw_probabilities(samples))})
    dims = list(_SAMPLE_DIMS)
    exact = np.asarray(exact)
    estimate = draws["p"].mean(dims).values
    mcse = az.mcse(draws, sample_dims=dims, method="mean")["p"].values
    binomial = np.sqrt(exact * (1 - exact) / (num_chains * num_samples))
    mcse = np.where(mcse > 0, mcse, binomial)
    ess = az.ess(draws, sample_dims=dims, method="mean")["p"].values
    r_hat = az.rhat(draws, sample_dims=dims)["p"].values
    z = (estimate - exact) / mcse
    num_divergent = int(np.sum(samples["diverging"]))
    # A task drawn in every or no draw has an undefined R-hat (NaN): it then
    # carries no evidence of poor mixing, and z above still tests it.
    mixing = np.where(np.isnan(r_hat), 1.0, r_hat)

    checks = {
        "z_below_4": bool(np.all(np.abs(z) <= Z_MAX)),
        "r_hat_below_1_01": bool(np.all(mixing < R_HAT_MAX)),
        "ess_above_400": bool(np.all(np.nan_to_num(ess, nan=np.inf) > ESS_MIN)),
        "no_divergences": num_divergent == 0,
    }
    settings = dict(
        case=case,
        sampler=sampler,
        seed=seed,
        num_tasks=NUM_TASKS,
        num_pairs=NUM_PAIRS,
        true_task=TRUE_TASK,
        counts=COUNTS.tolist(),
        log_likelihood_fn=getattr(log_likelihood_fn, "__qualname__", repr(log_likelihood_fn)),
        **sizes,
    )
    t = ("task",)
    data_vars = {
        "exact": (t, exact),
        "estimate": (t, estimate),
        "mcse": (t, mcse),
        "z": (t, z),
        "r_hat": (t, r_hat),
        "ess": (t, ess),
        "num_divergent": ((), num_divergent),
    }
    return make_result(
        f"conjugacy/task_identity/{case}",
        data_vars,
        checks,
        settings,
        {"task": np.arange(NUM_TASKS)},
    )


def task_identity_suite(seed: int, **sizes) -> dict[str, xr.Dataset]:
    """Every case of this suite: the ``SUITES`` entry of :mod:`btlt_ppl.validation.conjugacy`."""
    return {case: task_identity_conjugacy(case, seed=seed, **sizes) for case in CASES}
