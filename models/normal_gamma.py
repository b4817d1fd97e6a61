r"""The normal-gamma reward model of SPEC section 2 as a NumPyro program.

.. math::

    \lambda \sim \mathrm{Gamma}(\alpha, \mathrm{rate}=\beta), \qquad
    M \mid \lambda \sim \mathcal N\!\left(\theta, \frac{1}{\tau\lambda}\right), \qquad
    r_j \mid M, \lambda \sim \mathcal N\!\left(M, \frac{1}{\lambda}\right),
    \quad j = 1..n .

The closed forms of :mod:`btlt_ppl.inference.normal_gamma` are the exact posterior of
this program; :mod:`btlt_ppl.validation.conjugacy` checks them against NUTS.

References
----------
M. H. DeGroot, *Optimal Statistical Decisions*, McGraw-Hill, 1970, section 9.6.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpyro
import numpyro.distributions as dist
from numpyro.infer import MCMC, NUTS

from btlt_ppl.inference.normal_gamma import NormalGamma
from btlt_ppl.models.locks import HANDLER_LOCK

__all__ = ["normal_gamma_model", "sample_nuts"]


def normal_gamma_model(prior: NormalGamma, num_obs: int | None = None, reward=None) -> None:
    r"""Generative normal-gamma model of the rewards of one pair.

    Sites: ``precision`` (:math:`\lambda`), ``mean`` (:math:`M`), the
    deterministic ``variance`` (:math:`S^2 = 1/\lambda`) and ``reward``
    (:math:`r_j`, observed when ``reward`` is given) inside the plate ``obs``.
    The observed argument is named after its site, as in NumPyro's examples,
    so that tools which condition a model through the argument of its
    observed site's name (simuk's ``SBC``, ``Predictive``) work unchanged.

    Parameters
    ----------
    prior : NormalGamma
        Scalar prior parameters :math:`(\theta, \tau, \alpha, \beta)`.
    num_obs : int, optional
        Number of rewards to generate when ``reward`` is ``None``.
    reward : array of shape ``[n]``, optional
        Observed rewards.
    """
    theta, tau, alpha, beta = prior
    precision = numpyro.sample("precision", dist.Gamma(alpha, beta))
    mean = numpyro.sample("mean", dist.Normal(theta, jax.lax.rsqrt(tau * precision)))
    numpyro.deterministic("variance", 1 / precision)
    size = num_obs if reward is None else jnp.shape(reward)[0]
    with numpyro.plate("obs", size):
        numpyro.sample("reward", dist.Normal(mean, jax.lax.rsqrt(precision)), obs=reward)


@partial(jax.jit, static_argnames=("num_warmup", "num_samples", "num_chains"))
def sample_nuts(
    key, prior: NormalGamma, reward, num_warmup: int = 1000, num_samples: int = 1000, num_chains: int = 2
) -> dict[str, jnp.ndarray]:
    """Draw from the posterior of :func:`normal_gamma_model` given the observed ``reward`` with NUTS.

    A pure, jitted function of its array arguments: repeated calls with new
    keys, priors or data of the same shape reuse one compilation, and it can be
    ``vmap``-ped over replications (simulation-based calibration). Chains run
    vectorised, which is what works under ``jit`` and ``vmap``.

    Returns
    -------
    dict
        ``mean``, ``precision``, ``variance`` and the NUTS flag ``diverging``,
        each of shape ``[num_chains, num_samples]``.
    """
    mcmc = MCMC(
        NUTS(normal_gamma_model),
        num_warmup=num_warmup,
        num_samples=num_samples,
        num_chains=num_chains,
        chain_method="vectorized",
        progress_bar=False,
    )
    with HANDLER_LOCK:
        mcmc.run(key, prior, reward=reward, extra_fields=("diverging",))
    samples = mcmc.get_samples(group_by_chain=True)
    samples["diverging"] = mcmc.get_extra_fields(group_by_chain=True)["diverging"]
    return samples
