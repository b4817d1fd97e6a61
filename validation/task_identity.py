r"""The generative task-identity posterior against NumPyro: exact enumeration and MCMC (SPEC section 6).

The closed form under test is :func:`btlt_ppl.inference.generative_log_likelihood`
(a normal-gamma normalising-constant ratio per key) and its
:func:`~btlt_ppl.inference.task_posterior`. Three cases, each a labelled
result over the dimension ``task``:

===============  ==================================================  ===================================
case             NumPyro program and inference                       estimate
===============  ==================================================  ===================================
``enumeration``  :func:`task_identity_marginal_model`, the task       :math:`P(T = i \mid r)` and
                 summed out by ``funsor`` (exact)                    :math:`\log p(r)`, to 1e-8
``nuts``         :func:`task_identity_model`, NUTS over              the mean of the Rao-Blackwellised
                 :math:`(M, \lambda)` with :math:`T` enumerated       :math:`P(T = i \mid M, \lambda)`
``gibbs``        :func:`task_identity_model`, ``DiscreteHMCGibbs``   the mean of the indicator
                 over :math:`(T, M, \lambda)`                         :math:`[T = i]`
===============  ==================================================  ===================================

The enumeration case is exact: NumPyro multiplies Student-t predictives
reward by reward and sums the task out, the closed form divides normalising
constants key by key, and both must agree to ``ENUMERATION_TOL``. The MCMC
cases compare :math:`\hat p_i` with the exact :math:`p_i` by
:math:`z = (\hat p_i - p_i)/\mathrm{MCSE}_i` through
:func:`btlt_ppl.validation.mcmc.compare_with_mcmc`, the package's published
:func:`btlt_ppl.testing.mcmc_z_test` (ArviZ's MCSE and ESS, Student-t with
ESS/3.5 degrees of freedom, Bonferroni over the tasks at family-wise rate
``MCMC_ALPHA``), with ArviZ's R-hat beside it. A task never (or always) drawn
has MCSE 0; the exact binomial tail of that run of draws judges it instead.

The scenario (:func:`scenario`): 4 tasks, 6 keys, library means
:math:`0.3 i` plus :math:`\mathcal N(0, 0.2^2)` noise, weak laws
(:math:`\tau = 2, \alpha = 3, \beta = 2`, so :math:`E[S^2] = 1` and the tasks'
laws of :math:`(M, \lambda)` overlap and the chains move between tasks), and
0-3 rewards per key at task 1's means plus the normal quantiles
:math:`\Phi^{-1}((j + 1/2)/n)`. Fixed rewards keep every task's probability
above a few per cent for any seed (measured: at least 0.04 over seeds 0-19),
where a rare task's Rao-Blackwellised estimate would be too skewed for its
MCSE to describe.

False alarms on a correct posterior: the z-test fails with probability at
most ``MCMC_ALPHA`` = 2e-4 per MCMC case (the conjugacy suite's family-wise
0.001 over its five MCMC cases).
"""

from __future__ import annotations

from typing import NamedTuple

import arviz as az
import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import xarray as xr
from jax.scipy.special import logsumexp
from numpyro.contrib.funsor import config_enumerate, enum
from numpyro.contrib.funsor import log_density as enumerated_log_density
from numpyro.infer.util import log_density
from scipy import stats

from btlt_ppl.inference import generative_log_likelihood, log_task_posterior
from btlt_ppl.inference.checks import check_count
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats
from btlt_ppl.models.locks import HANDLER_LOCK
from btlt_ppl.models.task_identity import (
    sample_task_identity,
    task_identity_marginal_model,
    task_identity_model,
)
from btlt_ppl.validation.mcmc import MCMC_ALPHA, compare_with_mcmc
from btlt_ppl.validation.results import make_result

__all__ = [
    "CASES",
    "Scenario",
    "enumerated_log_posterior",
    "scenario",
    "task_identity_conjugacy",
    "task_identity_suite",
]

CASES = ("enumeration", "nuts", "gibbs")
NUM_TASKS, NUM_KEYS, TRUE_TASK = 4, 6, 1
#: Rewards per key of the target; the 0 exercises an unvisited key.
COUNTS = np.array([0, 1, 2, 3, 2, 1])
#: Spacing of the tasks' mean rewards.
SPACING = 0.3

R_HAT_MAX = 1.01
ESS_MIN = 400
#: The enumeration and the closed form are two float64 computations of a sum
#: of about ten log densities, each exact to a few ulps: 1e-8 leaves a margin of
#: about 1e6 over rounding, and any modelling difference is far larger.
ENUMERATION_TOL = 1e-8

_SAMPLE_DIMS = ("chain", "draw")


class Scenario(NamedTuple):
    r"""A library and a target's rewards, for every case.

    Parameters
    ----------
    library : NormalGamma
        ``[n_tasks, K]``.
    key_index : array
        ``[R]`` the key of each reward.
    reward : array
        ``[R]`` the rewards.
    stats : RewardStats
        ``[K]`` their statistics per key.
    """

    library: NormalGamma
    key_index: np.ndarray
    reward: np.ndarray
    stats: RewardStats


def scenario(seed: int = 0) -> Scenario:
    """The suite's library (from ``seed``) and target rewards (module docstring)."""
    rng = np.random.default_rng(seed)
    shape = (NUM_TASKS, NUM_KEYS)
    theta = SPACING * np.arange(NUM_TASKS)[:, None] + rng.normal(0, 0.2, shape)
    library = NormalGamma(theta, np.full(shape, 2.0), np.full(shape, 3.0), np.full(shape, 2.0))
    key_index = np.repeat(np.arange(NUM_KEYS), COUNTS)
    spread = np.concatenate([stats.norm.ppf((np.arange(n) + 0.5) / n) for n in COUNTS])
    reward = theta[TRUE_TASK, key_index] + spread
    count = COUNTS.astype(float)
    sums = np.bincount(key_index, reward, NUM_KEYS)
    key_mean = np.where(count > 0, sums / np.maximum(count, 1), 0.0)
    m2 = np.bincount(key_index, (reward - key_mean[key_index]) ** 2, NUM_KEYS)
    return Scenario(library, key_index, reward, RewardStats(count, key_mean, m2))


def _as_jax(data: Scenario):
    library = NormalGamma(*(jnp.asarray(x) for x in data.library))
    return library, jnp.asarray(data.key_index), jnp.asarray(data.reward)


def enumerated_log_posterior(library: NormalGamma, key_index, reward, log_prior=None):
    r"""``(log p(r), [n_tasks] log P(T | r))`` by NumPyro's enumeration of :func:`task_identity_marginal_model`.

    The log evidence is ``numpyro.contrib.funsor.log_density`` with the task
    summed out; the per-task log joints come from conditioning the task on
    each value in turn, so the posterior is their log-sum-exp normalisation.
    """
    model = enum(config_enumerate(task_identity_marginal_model), first_available_dim=-2)
    args = (library, key_index, log_prior)
    with HANDLER_LOCK:
        log_evidence, _ = enumerated_log_density(model, args, {"reward": reward}, {})
        per_task = jnp.stack(
            [
                log_density(task_identity_marginal_model, args, {"reward": reward}, {"task": jnp.asarray(i)})[0]
                for i in range(jnp.shape(library.theta)[0])
            ]
        )
    return log_evidence, per_task - logsumexp(per_task)


def _rao_blackwell(library: NormalGamma, samples: dict) -> np.ndarray:
    r""":math:`P(T = i \mid M, \lambda) \propto \pi_i \prod_k \mathrm{NG}(M_k, \lambda_k; \theta_{ik}, \tau_{ik}, \alpha_{ik}, \beta_{ik})` per draw, ``[chain, draw, task]``."""
    precision = samples["precision"][..., None, :]
    mean = samples["mean"][..., None, :]
    log_joint = dist.Gamma(library.alpha, library.beta).log_prob(precision) + dist.Normal(
        library.theta, jax.lax.rsqrt(library.tau * precision)
    ).log_prob(mean)
    return np.asarray(jax.nn.softmax(jnp.sum(log_joint, axis=-1), axis=-1))


def _indicators(samples: dict) -> np.ndarray:
    return (np.asarray(samples["task"])[..., None] == np.arange(NUM_TASKS)).astype(float)


def _name(fn) -> str:
    return getattr(fn, "__qualname__", repr(fn))


def _settings(case, seed, **sizes) -> dict:
    return dict(
        case=case,
        seed=seed,
        num_tasks=NUM_TASKS,
        num_keys=NUM_KEYS,
        true_task=TRUE_TASK,
        counts=COUNTS.tolist(),
        **sizes,
    )


def _enumeration_result(data: Scenario, seed: int, log_likelihood_fn) -> xr.Dataset:
    library, key_index, reward = _as_jax(data)
    stats = RewardStats(*(jnp.asarray(x) for x in data.stats))
    closed = log_likelihood_fn(library, stats)
    log_prior = jnp.full(NUM_TASKS, -jnp.log(NUM_TASKS))
    log_evidence, log_post = enumerated_log_posterior(library, key_index, reward)
    exact_evidence = logsumexp(closed + log_prior)
    exact_post = log_task_posterior(closed)
    error = float(max(abs(log_evidence - exact_evidence), np.max(np.abs(log_post - exact_post))))
    t = ("task",)
    data_vars = {
        "exact": (t, np.exp(np.asarray(exact_post))),
        "estimate": (t, np.exp(np.asarray(log_post))),
        "log_evidence_exact": ((), float(exact_evidence)),
        "log_evidence_enumerated": ((), float(log_evidence)),
        "max_abs_error": ((), error),
    }
    checks = {"enumeration_equals_closed_form_to_1e_8": error <= ENUMERATION_TOL}
    settings = _settings("enumeration", seed, sampler="funsor enumeration", log_likelihood_fn=_name(log_likelihood_fn))
    return make_result(
        "conjugacy/task_identity/enumeration", data_vars, checks, settings, {"task": np.arange(NUM_TASKS)}
    )


def task_identity_conjugacy(
    case: str = "nuts",
    *,
    seed: int = 0,
    num_warmup: int = 500,
    num_samples: int = 2000,
    num_chains: int = 2,
    log_likelihood_fn=generative_log_likelihood,
) -> xr.Dataset:
    """Compare NumPyro on the generative task-identity model with the exact posterior.

    Parameters
    ----------
    case : str
        One of :data:`CASES`.
    seed : int
        Seeds the scenario and the MCMC key.
    num_warmup, num_samples, num_chains : int
        MCMC settings (ignored by ``"enumeration"``).
    log_likelihood_fn : callable
        ``(library, stats) -> [n_tasks]``, the closed form under test; a wrong
        one must make every case fail.

    Returns
    -------
    xarray.Dataset
        A labelled result: ``exact`` and ``estimate`` over ``task``, and for
        the MCMC cases ``mcse``, ``z``, ``r_hat``, ``ess`` and
        ``num_divergent`` with checks ``matches_mcmc``, ``r_hat_below_1_01``,
        ``ess_above_400`` and ``no_divergences``; for ``"enumeration"`` the
        log evidences and the check ``enumeration_equals_closed_form_to_1e_8``.

    Raises
    ------
    ValueError
        For an unknown case or non-positive sizes.
    """
    if case not in CASES:
        raise ValueError(f"case must be one of {CASES}; got {case!r}")
    sizes = {"num_warmup": num_warmup, "num_samples": num_samples, "num_chains": num_chains}
    for name, value in sizes.items():
        check_count(name, value)
    data = scenario(seed)
    if case == "enumeration":
        return _enumeration_result(data, seed, log_likelihood_fn)
    library, key_index, reward = _as_jax(data)
    sampler = "nuts" if case == "nuts" else "discrete_hmc_gibbs"
    samples = sample_task_identity(
        jax.random.key(seed),
        task_identity_model,
        sampler,
        **sizes,
        library=library,
        key_index=key_index,
        reward=reward,
    )
    per_draw = _rao_blackwell(library, samples) if case == "nuts" else _indicators(samples)
    stats = RewardStats(*(jnp.asarray(x) for x in data.stats))
    exact = np.exp(np.asarray(log_task_posterior(log_likelihood_fn(library, stats))))

    draws = xr.Dataset({"p": (_SAMPLE_DIMS + ("task",), per_draw)})
    dims = list(_SAMPLE_DIMS)
    comparison = compare_with_mcmc(exact, per_draw)
    estimate, mcse, ess, z = comparison.estimate, comparison.mcse, comparison.ess, comparison.z
    r_hat = az.rhat(draws, sample_dims=dims)["p"].values
    num_divergent = int(np.sum(samples["diverging"]))
    # A task drawn in every or no draw has an undefined R-hat (NaN): it then
    # carries no evidence of poor mixing, and z above still tests it.
    mixing = np.where(np.isnan(r_hat), 1.0, r_hat)

    checks = {
        "matches_mcmc": comparison.passed,
        "r_hat_below_1_01": bool(np.all(mixing < R_HAT_MAX)),
        "ess_above_400": bool(np.all(np.nan_to_num(ess, nan=np.inf) > ESS_MIN)),
        "no_divergences": num_divergent == 0,
    }
    t = ("task",)
    data_vars = {
        "exact": (t, exact),
        "estimate": (t, estimate),
        "mcse": (t, mcse),
        "z": (t, z),
        "p_value": (t, comparison.p_value),
        "z_threshold": (t, comparison.z_threshold),
        "p_level": ((), comparison.level),
        "r_hat": (t, r_hat),
        "ess": (t, ess),
        "num_divergent": ((), num_divergent),
    }
    return make_result(
        f"conjugacy/task_identity/{case}",
        data_vars,
        checks,
        _settings(
            case, seed, sampler=sampler, log_likelihood_fn=_name(log_likelihood_fn), mcmc_alpha=MCMC_ALPHA, **sizes
        ),
        {"task": np.arange(NUM_TASKS)},
        {"matches_mcmc": (float(np.min(comparison.p_value)), comparison.level)},
    )


def task_identity_suite(seed: int, **sizes) -> dict[str, xr.Dataset]:
    """Every case of this suite: the ``SUITES`` entry of :mod:`btlt_ppl.validation.conjugacy`."""
    return {case: task_identity_conjugacy(case, seed=seed, **sizes) for case in CASES}
