r"""The task-identity posterior of SPEC section 3 as NumPyro programs.

**Marginal model** (:func:`task_identity_model`): the task index is the only
latent and the target's per-pair means are observed with BTLT's likelihood,

.. math::

    T \sim \mathrm{Categorical}(\pi), \qquad
    \theta_{k,p} \mid T = i \sim t_{2\alpha_{ip}}\!\left(\theta_{ip},\
    \sqrt{\beta_{ip} / (\alpha_{ip} n_p)}\right), \quad n_p \ge m .

Its exact posterior, by enumerating the :math:`n` values of :math:`T`, is
:func:`btlt_ppl.localize.task_posterior` of
:func:`btlt_ppl.localize.btlt_log_likelihood`.

**Joint model** (:func:`task_identity_joint_model`): latent per-pair target
means :math:`\mu_p` between the task and an observed per-pair sample mean
:math:`\bar r_p` with known noise :math:`\sigma_p`,

.. math::

    \mu_p \mid T = i \sim \mathcal N\!\left(\theta_{ip},\ \frac{\beta_{ip}}{\alpha_{ip} n_p}\right),
    \qquad \bar r_p \mid \mu_p \sim \mathcal N(\mu_p, \sigma_p^2),

a normal stand-in for the Student-t of the marginal model, chosen because the
mean can then be integrated out exactly:
:math:`\bar r_p \mid T = i \sim \mathcal N(\theta_{ip}, \beta_{ip}/(\alpha_{ip} n_p) + \sigma_p^2)`
(:func:`joint_log_likelihood`). For NUTS the task is enumerated by hand in
:func:`task_identity_joint_enumerated_model`; ``funsor``, which NumPyro's own
enumeration needs, is not a dependency.

References
----------
J. Carroll and K. Seppi, "A Bayesian Technique for Task Localization in
Multiple Goal Markov Decision Processes", ICMLA 2004, section 4.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from jax.scipy.special import logsumexp
from numpyro.infer import MCMC, NUTS, DiscreteHMCGibbs

from btlt_ppl.normal_gamma import NormalGamma

__all__ = [
    "KERNELS",
    "joint_log_likelihood",
    "sample_task_identity",
    "task_identity_joint_enumerated_model",
    "task_identity_joint_model",
    "task_identity_model",
]


def _logits(library: NormalGamma, log_prior):
    num_tasks = jnp.shape(library.theta)[0]
    return jnp.zeros(num_tasks) if log_prior is None else jnp.asarray(log_prior)


def task_identity_model(
    library: NormalGamma, count, log_prior=None, target_mean=None, min_samples=1
) -> None:
    r"""Categorical task index with the BTLT likelihood of the target's per-pair means.

    Sites: ``task`` (:math:`T`) and ``target_mean`` (:math:`\theta_{k,p}`,
    observed when given) in the plate ``pair``; pairs with fewer than
    ``min_samples`` samples are masked out, as in
    :func:`btlt_ppl.localize.btlt_log_likelihood`.

    Parameters
    ----------
    library : NormalGamma
        ``[n_tasks, P]`` library posteriors.
    count : array
        ``[P]`` target sample counts :math:`n_p`.
    log_prior : array, optional
        ``[n_tasks]`` logits of :math:`P(T)`; uniform by default.
    target_mean : array, optional
        ``[P]`` observed :math:`E[M_k]`.
    min_samples : int
        :math:`m`.
    """
    task = numpyro.sample("task", dist.Categorical(logits=_logits(library, log_prior)))
    theta, _, alpha, beta = (x[task] for x in library)
    used = count >= min_samples
    n = jnp.where(used, count, 1)
    with numpyro.plate("pair", jnp.shape(count)[0]):
        numpyro.sample(
            "target_mean",
            dist.StudentT(2 * alpha, theta, jnp.sqrt(beta / (alpha * n))).mask(used),
            obs=target_mean,
        )


def _mean_scale(library: NormalGamma, count):
    return jnp.sqrt(library.beta / (library.alpha * count))


def task_identity_joint_model(
    library: NormalGamma, count, obs_scale, log_prior=None, sample_mean=None
) -> None:
    r"""Task, latent per-pair means and observed sample means (module docstring).

    Sites: ``task``; ``mu`` (:math:`\mu_p`) and ``sample_mean``
    (:math:`\bar r_p`, observed when given) in the plate ``pair``. Every pair
    must have :math:`n_p \ge 1`; give only the visited pairs.

    Parameters
    ----------
    library : NormalGamma
        ``[n_tasks, P]`` library posteriors.
    count : array
        ``[P]`` counts :math:`n_p \ge 1`.
    obs_scale : array
        ``[P]`` (or scalar) known noise :math:`\sigma_p` of the sample means.
    log_prior : array, optional
        ``[n_tasks]`` logits of :math:`P(T)`.
    sample_mean : array, optional
        ``[P]`` observed :math:`\bar r_p`.
    """
    task = numpyro.sample("task", dist.Categorical(logits=_logits(library, log_prior)))
    scale = _mean_scale(library, count)[task]
    with numpyro.plate("pair", jnp.shape(count)[0]):
        mu = numpyro.sample("mu", dist.Normal(library.theta[task], scale))
        numpyro.sample("sample_mean", dist.Normal(mu, obs_scale), obs=sample_mean)


def task_identity_joint_enumerated_model(
    library: NormalGamma, count, obs_scale, log_prior=None, sample_mean=None
) -> None:
    r""":func:`task_identity_joint_model` with the task summed out by hand, for NUTS.

    .. math::

        p(\mu, \bar r) = \sum_i \pi_i \prod_p \mathcal N(\mu_p; \theta_{ip}, s_{ip}^2)\,
        \mathcal N(\bar r_p; \mu_p, \sigma_p^2),

    with ``mu`` on an improper flat base measure and the log-sum-exp over
    tasks added by ``numpyro.factor``. The deterministic ``task_probs`` is
    :math:`P(T \mid \mu)`; its posterior mean is the Rao-Blackwellised estimate
    of :math:`P(T \mid \bar r)`.
    """
    log_pi = jax.nn.log_softmax(_logits(library, log_prior))
    with numpyro.plate("pair", jnp.shape(count)[0]):
        mu = numpyro.sample("mu", dist.ImproperUniform(dist.constraints.real, (), ()))
        numpyro.sample("sample_mean", dist.Normal(mu, obs_scale), obs=sample_mean)
    log_joint = log_pi + jnp.sum(
        dist.Normal(library.theta, _mean_scale(library, count)).log_prob(mu), axis=-1
    )
    numpyro.factor("task_marginal", logsumexp(log_joint))
    numpyro.deterministic("task_probs", jax.nn.softmax(log_joint))


def joint_log_likelihood(library: NormalGamma, count, obs_scale, sample_mean):
    r"""Exact :math:`\log p(\bar r \mid T = i)` of the joint model, ``[n_tasks]``.

    .. math::

        \log p(\bar r \mid T = i) = \sum_p \log\mathcal N\!\left(\bar r_p;\
        \theta_{ip},\ \frac{\beta_{ip}}{\alpha_{ip} n_p} + \sigma_p^2\right).
    """
    variance = _mean_scale(library, count) ** 2 + jnp.asarray(obs_scale) ** 2
    return jnp.sum(dist.Normal(library.theta, jnp.sqrt(variance)).log_prob(sample_mean), axis=-1)


#: Sampler name -> (kernel builder, chain method, divergence field). ``DiscreteHMCGibbs``
#: updates ``task`` by Metropolis-within-Gibbs and any continuous site by NUTS
#: (it also runs a model whose only latent is discrete, as NumPyro 0.22
#: allows); its Gibbs step takes one key, so its chains are mapped with
#: ``jax.vmap`` rather than NumPyro's ``"vectorized"``. ``nuts`` needs a model
#: without discrete sites.
KERNELS = {
    "discrete_hmc_gibbs": (
        lambda model: DiscreteHMCGibbs(NUTS(model)),
        jax.vmap,
        "hmc_state.diverging",
    ),
    "nuts": (NUTS, "vectorized", "diverging"),
}


def sample_task_identity(
    key,
    model,
    sampler: str,
    *,
    num_warmup: int = 1000,
    num_samples: int = 1000,
    num_chains: int = 2,
    **model_kwargs,
) -> dict[str, jnp.ndarray]:
    """Run ``sampler`` (a key of :data:`KERNELS`) on ``model(**model_kwargs)``.

    Chains run side by side in one program. Returns the draws of every site
    and the NUTS flag ``diverging``, grouped by chain
    (``[num_chains, num_samples, ...]``).

    Raises
    ------
    ValueError
        For an unknown ``sampler``.
    """
    if sampler not in KERNELS:
        raise ValueError(f"sampler must be one of {tuple(KERNELS)}; got {sampler!r}")
    kernel_fn, chain_method, diverging = KERNELS[sampler]
    mcmc = MCMC(
        kernel_fn(model),
        num_warmup=num_warmup,
        num_samples=num_samples,
        num_chains=num_chains,
        chain_method=chain_method,
        progress_bar=False,
    )
    with warnings.catch_warnings():
        # Mapping chains with jax.vmap donates buffers XLA cannot always reuse;
        # the warning is about memory reuse only, never about the draws.
        warnings.filterwarnings("ignore", message="Some donated buffers were not usable")
        mcmc.run(key, extra_fields=(diverging,), **model_kwargs)
    samples = mcmc.get_samples(group_by_chain=True)
    samples["diverging"] = mcmc.get_extra_fields(group_by_chain=True)[diverging]
    return samples
