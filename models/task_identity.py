r"""The generative task-identity model of SPEC section 6 as NumPyro programs.

What the task posterior claims to be the posterior of, at the level of rewards:

.. math::

    T \sim \mathrm{Categorical}(\pi), \qquad
    \lambda_k \mid T \sim \mathrm{Gamma}(\alpha_{Tk}, \beta_{Tk}), \qquad
    M_k \mid \lambda_k, T \sim \mathcal N\!\left(\theta_{Tk}, \frac{1}{\tau_{Tk}\lambda_k}\right), \qquad
    r_j \mid M, \lambda \sim \mathcal N\!\left(M_{k_j}, \frac1{\lambda_{k_j}}\right),

for every key :math:`k` (a pair, or a transition under transition keys) with
task :math:`T`'s library posterior :math:`\mathrm{NG}(\theta_{Tk}, \tau_{Tk},
\alpha_{Tk}, \beta_{Tk})`, and every reward :math:`r_j` observed at key
:math:`k_j`. Two programs of the same law:

- :func:`task_identity_model` keeps :math:`(T, M, \lambda)` latent: the
  program for MCMC over all of them (``DiscreteHMCGibbs``, or NUTS with
  :math:`T` enumerated) and for prior-predictive simulation.
- :func:`task_identity_marginal_model` integrates :math:`(M, \lambda)` out by
  the chain rule: reward :math:`j` follows the Student-t predictive of task
  :math:`T`'s posterior after the earlier rewards at its key (SPEC section 2).
  :math:`T` is its only latent, an enumerated site, so NumPyro's enumeration
  (``funsor``) gives :math:`\log p(r)` and :math:`P(T \mid r)` exactly.

Both are checked against the closed form
:func:`btlt_ppl.inference.generative_log_likelihood`, which sums normal-gamma
normalising-constant ratios per key: a different computation of the same
number (``validation/task_identity.py``, ``tests/test_task_identity.py``).

References
----------
M. H. DeGroot, *Optimal Statistical Decisions*, McGraw-Hill, 1970, section 9.6.
F. Obermeyer et al., "Tensor variable elimination for plated factor graphs",
ICML 2019 (the enumeration behind ``numpyro.contrib.funsor``).
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from numpyro.contrib.funsor import config_enumerate
from numpyro.infer import MCMC, NUTS, DiscreteHMCGibbs

from btlt_ppl.inference.normal_gamma import NormalGamma
from btlt_ppl.models.locks import HANDLER_LOCK

__all__ = [
    "KERNELS",
    "prefix_stats",
    "sample_task_identity",
    "task_identity_marginal_model",
    "task_identity_model",
]


def _logits(library: NormalGamma, log_prior):
    num_tasks = jnp.shape(library.theta)[0]
    return jnp.zeros(num_tasks) if log_prior is None else jnp.asarray(log_prior)


def task_identity_model(library: NormalGamma, key_index, log_prior=None, reward=None) -> None:
    r"""The task, every key's :math:`(M, \lambda)` and the rewards (module docstring).

    Sites: ``task`` (:math:`T`; ``DiscreteHMCGibbs`` samples it, and NUTS sums
    it out once it is marked for enumeration, :data:`KERNELS`); ``precision``
    (:math:`\lambda_k`) and ``mean`` (:math:`M_k`) in the plate ``key``;
    ``reward`` in the plate ``rewards``, observed when given.

    Parameters
    ----------
    library : NormalGamma
        ``[n_tasks, K]`` library posteriors over ``K`` flat keys.
    key_index : int array
        ``[R]`` the key of each reward.
    log_prior : array, optional
        ``[n_tasks]`` logits of :math:`P(T)`; uniform by default.
    reward : array, optional
        ``[R]`` observed rewards.
    """
    num_keys = jnp.shape(library.theta)[1]
    task = numpyro.sample("task", dist.Categorical(logits=_logits(library, log_prior)))
    # [task, arange(K)] keeps an enumerated task's dimension left of the key plate.
    theta, tau, alpha, beta = (x[task, jnp.arange(num_keys)] for x in library)
    with numpyro.plate("key", num_keys):
        precision = numpyro.sample("precision", dist.Gamma(alpha, beta))
        mean = numpyro.sample("mean", dist.Normal(theta, jax.lax.rsqrt(tau * precision)))
    with numpyro.plate("rewards", jnp.shape(key_index)[0]):
        numpyro.sample(
            "reward",
            dist.Normal(mean[..., key_index], jax.lax.rsqrt(precision[..., key_index])),
            obs=reward,
        )


def prefix_stats(key_index, reward, num_keys: int):
    r"""Statistics :math:`(n, \bar r, m_2)` of the rewards *before* each one at its key, ``[R]`` each.

    Welford's recursion over the sequence in a :func:`jax.lax.scan`; reward
    :math:`j` at key :math:`k_j` gets the statistics of :math:`\{r_i : i < j,
    k_i = k_j\}`.
    """
    dtype = jnp.result_type(float, reward)

    def step(carry, xs):
        count, mean, m2 = carry
        k, r = xs
        n, m, s = count[k], mean[k], m2[k]
        new_n = n + 1
        delta = r - m
        new_m = m + delta / new_n
        carry = (count.at[k].set(new_n), mean.at[k].set(new_m), m2.at[k].set(s + delta * (r - new_m)))
        return carry, (n, m, s)

    zeros = jnp.zeros(num_keys, dtype)
    _, out = jax.lax.scan(step, (zeros, zeros, zeros), (jnp.asarray(key_index), jnp.asarray(reward, dtype)))
    return out


def task_identity_marginal_model(library: NormalGamma, key_index, log_prior=None, reward=None) -> None:
    r"""The same law with :math:`(M, \lambda)` integrated out: rewards by the chain rule of predictives.

    .. math::

        r_j \mid T, r_{<j} \sim t_{2\alpha'}\!\left(\theta',\
        \sqrt{\beta'(\tau' + 1)/(\alpha'\tau')}\right),

    with :math:`(\theta', \tau', \alpha', \beta')` task :math:`T`'s posterior
    at key :math:`k_j` after the earlier rewards there (:func:`prefix_stats`,
    DeGroot's update written out here). Its only latent is ``task``; under
    ``numpyro.contrib.funsor.enum(config_enumerate(model))`` it is summed out
    exactly. ``reward`` is observed and required, since the predictive of each
    reward depends on the earlier ones.

    Parameters
    ----------
    library, key_index, log_prior
        As for :func:`task_identity_model`.
    reward : array
        ``[R]`` observed rewards.

    Raises
    ------
    ValueError
        When ``reward`` is not given.
    """
    if reward is None:
        raise ValueError("task_identity_marginal_model needs the observed reward (it conditions on earlier ones)")
    num_keys = jnp.shape(library.theta)[1]
    n, rbar, m2 = prefix_stats(key_index, reward, num_keys)
    task = numpyro.sample("task", dist.Categorical(logits=_logits(library, log_prior)))
    theta, tau, alpha, beta = (x[task, key_index] for x in library)
    tau_post = tau + n
    theta_post = (tau * theta + n * rbar) / tau_post
    alpha_post = alpha + n / 2
    beta_post = beta + m2 / 2 + tau * n * (rbar - theta) ** 2 / (2 * tau_post)
    scale = jnp.sqrt(beta_post * (tau_post + 1) / (alpha_post * tau_post))
    with numpyro.plate("rewards", jnp.shape(key_index)[0]):
        numpyro.sample("reward", dist.StudentT(2 * alpha_post, theta_post, scale), obs=reward)


#: Sampler name -> (kernel builder, chain method, divergence field).
#: ``discrete_hmc_gibbs`` updates ``task`` by Gibbs (enumerating its
#: conditional, ``modified=False``) and ``(M, lambda)`` by NUTS; its Gibbs step
#: takes one key, so its chains are mapped with ``jax.vmap``. ``nuts`` marks
#: ``task`` for parallel enumeration, sums it out with ``funsor`` and samples
#: ``(M, lambda)``.
KERNELS = {
    "discrete_hmc_gibbs": (
        lambda model: DiscreteHMCGibbs(NUTS(model)),
        jax.vmap,
        "hmc_state.diverging",
    ),
    "nuts": (lambda model: NUTS(config_enumerate(model)), "vectorized", "diverging"),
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
    with warnings.catch_warnings(), HANDLER_LOCK:
        # Mapping chains with jax.vmap donates buffers XLA cannot always reuse;
        # the warning is about memory reuse only, never about the draws.
        warnings.filterwarnings("ignore", message="Some donated buffers were not usable")
        mcmc.run(key, extra_fields=(diverging,), **model_kwargs)
    samples = mcmc.get_samples(group_by_chain=True)
    samples["diverging"] = mcmc.get_extra_fields(group_by_chain=True)[diverging]
    return samples
