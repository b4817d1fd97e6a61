r"""Simulation-based calibration (Talts et al. 2018) of the exact, NUTS and task posteriors.

For a prior :math:`\pi(\vartheta)`, a data model :math:`p(y \mid \vartheta)` and a
posterior sampler, SBC repeats

.. math::

    \tilde\vartheta \sim \pi, \qquad \tilde y \sim p(y \mid \tilde\vartheta), \qquad
    \vartheta_1..\vartheta_L \sim p(\vartheta \mid \tilde y), \qquad
    r = \#\{l : \vartheta_l < \tilde\vartheta\};

if the sampler draws from the true posterior, :math:`r` is uniform on
:math:`\{0, \dots, L\}` (Talts et al., theorem 1). The ranks are turned into
the randomised PIT :math:`u = (r + v)/(L + 1)`, :math:`v \sim U(0, 1)`, which is
exactly :math:`U(0, 1)` under that null, so ArviZ's continuous uniformity test
(``pot_c``, :meth:`xarray.Dataset.azstats.uniformity_test`) and its PIT-ECDF
plot (:func:`arviz_plots.plot_ecdf_pit`) apply without the tie corrections
that raw discrete ranks would need.

Cases (nodes of the returned tree):

=============================  ===============================================  ==========
case                           sampler                                          quantities
=============================  ===============================================  ==========
``exact``                      draws from the closed-form normal-gamma          M, lambda
                               posterior (:func:`btlt_ppl.posterior`)
``exact_misspecified``         the same without the shrinkage term of          M, lambda
                               :math:`\beta'` (negative control)
``exact_prior_only``           draws from the prior, ignoring the data          M, lambda
                               (negative control that only the log-likelihood
                               catches)
``nuts``                       NUTS on :func:`btlt_ppl.models.normal_gamma.     M, lambda
                               normal_gamma_model`, thinned
``task_identity``              categorical draws from the exact posterior of    T
                               the generative task-identity model
                               (:func:`~btlt_ppl.inference.generative_log_likelihood`)
                               given rewards simulated from that model
``task_identity_misspecified``  the same posterior computed as if each key      T
                               had ``OVERCONFIDENCE`` times its rewards
                               (negative control)
=============================  ===============================================  ==========

The task index is discrete: ties between a draw and the true task are broken
uniformly at random, which makes the rank uniform on :math:`\{0..L\}` under the
null (Talts et al., section 4.1 on discrete parameters). The task order is the
library's, an arbitrary but fixed order, which is all the theorem needs.

The normal-gamma cases also rank a data-dependent test quantity (Modrák et
al. 2023), the log-likelihood of the replication's own rewards,

.. math::

    \ell(M, \lambda) = \frac n2 \log\lambda - \frac\lambda2\left(m_2 + n(\bar r - M)^2\right)
    \quad (+\,\text{const}),

``loglik``: the rank of :math:`\ell(\tilde M, \tilde\lambda)` among
:math:`\ell(M_l, \lambda_l)`. Draws from the prior pass the parameters' SBC
(prior draws and a prior truth are exchangeable), but the truth explains its
own data better than prior draws do, so its log-likelihood ranks high: the
check that catches a posterior that ignores the likelihood. The closed-form
and NUTS cases also save :math:`z = (E[\vartheta \mid y] - \tilde\vartheta)/
\mathrm{sd}[\vartheta \mid y]` and the contraction
:math:`1 - \mathrm{Var}[\vartheta \mid y]/\mathrm{Var}[\vartheta]` of M and
lambda per replication (``posterior_summary``), and :func:`plot` draws the
views of :mod:`btlt_ppl.validation.sbc_diagnostics`.

Gate: the ``pot_c`` p-value is above ``LEVEL`` = 0.001 for every quantity of
a correct case (false alarm 0.1 % per quantity, about 0.8 % for the eight of
a run), and below it for some quantity of each negative control; the
prior-only control must pass on M and lambda alone (it is a control of the
log-likelihood, not of the parameters).

Every replication is vectorised: exact and task cases with ``vmap``
(``lax.map`` in batches for the task posterior, whose per-replication table is
``[tasks, pairs]``), NUTS with one compiled :func:`~btlt_ppl.models.normal_gamma.sample_nuts`
vmapped over keys and datasets, so nothing recompiles per replication.

References
----------
S. Talts, M. Betancourt, D. Simpson, A. Vehtari and A. Gelman, "Validating
Bayesian inference algorithms with simulation-based calibration",
arXiv:1804.06788, 2018.
M. Modrák, A. H. Moon, S. Kim, P. Bürkner, N. Huurre, K. Faltejsková,
A. Gelman and A. Vehtari, "Simulation-based calibration checking for Bayesian
computation: the choice of test quantities shapes sensitivity", Bayesian
Analysis, 2023.
"""

from __future__ import annotations

from functools import partial

import arviz_plots as azp
import arviz_stats  # noqa: F401  (registers the ``azstats`` accessor)
import jax
import jax.numpy as jnp
import matplotlib
import numpy as np
import xarray as xr
from tqdm import tqdm

from btlt_ppl.inference import generative_log_likelihood, log_task_posterior
from btlt_ppl.inference.checks import check_count
from btlt_ppl.inference.normal_gamma import (
    NormalGamma,
    RewardStats,
    posterior,
    reward_stats,
    sample_reward_stats,
)
from btlt_ppl.models.normal_gamma import sample_nuts
from btlt_ppl.validation import sbc_diagnostics as views
from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.results import make_result, result_settings
from btlt_ppl.validation.sizes import resolve_sizes
from btlt_ppl.validation.sweeps import Sweep, SweepRunner, replication_keys

__all__ = [
    "CASES",
    "HOW_TO_READ",
    "LEVEL",
    "OVERCONFIDENCE",
    "PRIOR",
    "SIZES",
    "TITLE",
    "describe",
    "log_likelihood",
    "plot",
    "posterior_without_shrinkage",
    "prior_only",
    "run",
]

TITLE = "Simulation-based calibration: exact, NUTS and task-identity posteriors"

#: Prior of the normal-gamma cases: E[lambda] = 1.5, so rewards have sd of
#: order 1 and NUTS meets no funnel; it is the data-generating law.
PRIOR = NormalGamma(0.0, 1.0, 3.0, 2.0)

#: False-alarm rate of the uniformity test per quantity.
LEVEL = 1e-3

#: The task-identity negative control scores each key as if it had this many
#: times its rewards: a posterior over-confident by a factor 2 in scale.
OVERCONFIDENCE = 4.0

#: Simultaneous coverage of the plotted PIT-ECDF band and the simulations behind it.
BAND_PROB = 0.99
BAND_SIMULATIONS = 500

CASES = ("exact", "exact_misspecified", "exact_prior_only", "nuts", "task_identity", "task_identity_misspecified")
_NEGATIVE = ("exact_misspecified", "exact_prior_only", "task_identity_misspecified")
_NORMAL_GAMMA = ("M", "lambda", "loglik")
_QUANTITIES = {case: _NORMAL_GAMMA for case in CASES[:4]} | {case: ("T",) for case in CASES[4:]}
_SUMMARISED = ("M", "lambda")

#: Bins of the rank histograms: about 20 expected counts per bin in the smallest case.
_HISTOGRAM_BINS = 20

#: What a reader looks for in each figure of :func:`plot` (shown beside it in the report).
HOW_TO_READ = {
    "sbc_rank_histograms": "Bars count the true value's rank among the posterior draws in 20 bins; the grey band "
    "holds all bins of a calibrated posterior with 99 % probability. A U shape means an over-confident "
    "posterior, a hump an under-confident one, a slope a biased one; red bars leave the band.",
    "sbc_ecdf_difference": "The ECDF of the PIT values minus the uniform CDF; a calibrated posterior stays inside "
    "the grey 99 % simultaneous band everywhere. A curve above zero on the left means the truth ranks low "
    "(draws too high).",
    "sbc_coverage_difference": "Coverage of the central posterior intervals minus their nominal level, against the "
    "level; below zero means intervals too narrow (over-confidence), above zero too wide. The grey band is "
    "the 99 % simultaneous band.",
    "sbc_z_contraction": "Each point is a replication: its posterior z-score of the truth against how much the "
    "posterior contracted from the prior. Calibrated posteriors keep |z| below about 3 (dashed); contraction "
    "near 0 means the posterior learned nothing from the data (the prior-only control).",
} | {
    f"sbc_{case}": "ArviZ's PIT-ECDF minus the uniform CDF for this case, one panel per quantity, with the grey "
    "99 % simultaneous band; marked points drive the pot_c p-value that gates the check."
    for case in CASES
}

#: ``num_draws`` is L, the posterior draws per replication (ranks in 0..L);
#: ``num_obs`` the rewards per normal-gamma dataset; NUTS keeps every
#: ``nuts_thin``-th of ``num_draws * nuts_thin`` draws to make them nearly
#: independent (Talts et al., section 5.1); ``num_visits`` pair visits, drawn
#: uniformly over the pairs of the four-corner library, make one target.
#: ``nuts_chunk`` and ``task_chunk`` replications make one chunk of the NUTS
#: and task-identity sweeps (:mod:`btlt_ppl.validation.sweeps`).
SIZES = {
    "tiny": {
        "num_exact": 1000,
        "num_nuts": 24,
        "num_task": 1000,
        "num_draws": 99,
        "num_obs": 8,
        "nuts_warmup": 200,
        "nuts_thin": 2,
        "num_visits": 200,
        "batch_size": 100,
        "nuts_chunk": 24,
        "task_chunk": 1000,
    },
    "quick": {
        "num_exact": 10_000,
        "num_nuts": 100,
        "num_task": 4000,
        "num_draws": 99,
        "num_obs": 8,
        "nuts_warmup": 300,
        "nuts_thin": 2,
        "num_visits": 200,
        "batch_size": 100,
        "nuts_chunk": 25,
        "task_chunk": 4000,
    },
    "paper": {
        "num_exact": 100_000,
        "num_nuts": 1000,
        "num_task": 20_000,
        "num_draws": 99,
        "num_obs": 8,
        "nuts_warmup": 500,
        "nuts_thin": 3,
        "num_visits": 200,
        "batch_size": 100,
        "nuts_chunk": 25,
        "task_chunk": 5000,
    },
}


def posterior_without_shrinkage(prior: NormalGamma, stats) -> NormalGamma:
    r"""DeGroot's update with :math:`\tau n (\bar r - \theta)^2 / (2(\tau + n))` dropped from :math:`\beta'`.

    A plausible transcription bug, kept as the negative control: it makes
    :math:`\beta'` too small, so the posterior of :math:`\lambda` sits too high.
    """
    theta, tau, alpha, beta = prior
    n, rbar, m2 = stats
    return NormalGamma((tau * theta + n * rbar) / (tau + n), tau + n, alpha + n / 2, beta + m2 / 2)


def prior_only(prior: NormalGamma, stats) -> NormalGamma:
    r"""The prior for every dataset, :math:`p(\vartheta \mid y) := p(\vartheta)`: the log-likelihood's negative control.

    Its parameter ranks are uniform (prior draws and a prior truth are
    exchangeable); only a data-dependent test quantity can flag it.
    """
    return NormalGamma(*(jnp.broadcast_to(x, jnp.shape(stats.count)) for x in prior))


def log_likelihood(mean, precision, stats):
    r"""Log-likelihood of rewards with statistics :math:`(n, \bar r, m_2)` under :math:`(M, \lambda)`, up to a constant.

    .. math::

        \sum_j \log \mathcal N(r_j; M, 1/\lambda) + \frac n2 \log 2\pi
        = \frac n2 \log\lambda - \frac\lambda2\left(m_2 + n(\bar r - M)^2\right).

    Parameters
    ----------
    mean, precision : array
        :math:`M` and :math:`\lambda > 0`, broadcasting with the statistics.
    stats : RewardStats
        :math:`(n, \bar r, m_2)`.
    """
    n, rbar, m2 = stats
    return 0.5 * n * jnp.log(precision) - 0.5 * precision * (m2 + n * (rbar - mean) ** 2)


def _z_contraction(truth, post_mean, post_var, prior_var):
    """``(z, contraction)`` of one quantity, each ``[..., replication]``."""
    return (post_mean - truth) / jnp.sqrt(post_var), 1 - post_var / prior_var


def _simulate_rewards(key, prior: NormalGamma, num_obs: int):
    """``(M, lambda, rewards)`` from the normal-gamma model of SPEC section 2."""
    key_lambda, key_mean, key_obs = jax.random.split(key, 3)
    precision = jax.random.gamma(key_lambda, prior.alpha) / prior.beta
    mean = prior.theta + jax.random.normal(key_mean) / jnp.sqrt(prior.tau * precision)
    rewards = mean + jax.random.normal(key_obs, (num_obs,)) / jnp.sqrt(precision)
    return mean, precision, rewards


def _normal_gamma_draws(key, ng: NormalGamma, shape):
    r"""Joint draws of ``shape``: :math:`\lambda \sim \mathrm{Gamma}(\alpha, \beta)`, :math:`M \mid \lambda \sim \mathcal N(\theta, 1/(\tau\lambda))`."""
    key_lambda, key_mean = jax.random.split(key)
    precision = jax.random.gamma(key_lambda, ng.alpha, shape) / ng.beta
    mean = ng.theta + jax.random.normal(key_mean, shape) / jnp.sqrt(ng.tau * precision)
    return mean, precision


def _ranks(true_values, draws):
    """``#{l : draw_l < true}`` for each quantity (stacked on the first axis)."""
    return jnp.stack([jnp.sum(d < t) for t, d in zip(true_values, draws)])


@partial(jax.jit, static_argnames=("posterior_fns", "num_replications", "num_obs", "num_draws"))
def _exact_ranks(key, prior, posterior_fns, num_replications, num_obs, num_draws):
    r"""Ranks ``[fns, replications, (M, lambda, loglik)]``, z and contraction ``[fns, replications, (M, lambda)]``.

    Every posterior sees the same datasets. The closed-form moments are those
    of SPEC section 2: :math:`E[M] = \theta'`, :math:`\mathrm{Var}[M] =
    \beta'/(\tau'(\alpha' - 1))`, :math:`E[\lambda] = \alpha'/\beta'`,
    :math:`\mathrm{Var}[\lambda] = \alpha'/\beta'^2`.
    """
    key_data, key_post = jax.random.split(key)
    keys = jax.random.split(key_data, num_replications)
    mean, precision, rewards = jax.vmap(lambda k: _simulate_rewards(k, prior, num_obs))(keys)
    stats = reward_stats(rewards)
    post = NormalGamma(*(jnp.stack(x)[..., None] for x in zip(*(fn(prior, stats) for fn in posterior_fns))))
    # One gamma call over [fns, replications, L] vectorises the rejection
    # sampler (and compiles once) where a vmap per replication or posterior would not.
    draws = _normal_gamma_draws(key_post, post, (len(posterior_fns), num_replications, num_draws))
    per_draw = RewardStats(*(x[:, None] for x in stats))
    loglik_draws = log_likelihood(*draws, per_draw)
    loglik_true = log_likelihood(mean, precision, stats)
    ranks = jnp.stack(
        [jnp.sum(d < t[:, None], axis=-1) for t, d in zip((mean, precision, loglik_true), (*draws, loglik_draws))],
        axis=-1,
    )
    theta, tau, alpha, beta = (x[..., 0] for x in post)
    z_m, s_m = _z_contraction(mean, theta, beta / (tau * (alpha - 1)), prior.beta / (prior.tau * (prior.alpha - 1)))
    z_l, s_l = _z_contraction(precision, alpha / beta, alpha / beta**2, prior.alpha / prior.beta**2)
    return ranks, jnp.stack([z_m, z_l], axis=-1), jnp.stack([s_m, s_l], axis=-1)


@partial(jax.jit, static_argnames=("num_obs", "num_draws", "num_warmup", "thin"))
def _nuts_ranks(keys, prior, num_obs, num_draws, num_warmup, thin):
    def one(key):
        key_data, key_post = jax.random.split(key)
        mean, precision, rewards = _simulate_rewards(key_data, prior, num_obs)
        samples = sample_nuts(
            key_post, prior, rewards, num_warmup=num_warmup, num_samples=num_draws * thin, num_chains=1
        )
        draws = (samples["mean"][0, ::thin], samples["precision"][0, ::thin])
        stats = reward_stats(rewards)
        loglik = (log_likelihood(mean, precision, stats), log_likelihood(*draws, stats))
        ranks = _ranks((mean, precision, loglik[0]), (*draws, loglik[1]))
        prior_var = (prior.beta / (prior.tau * (prior.alpha - 1)), prior.alpha / prior.beta**2)
        z, contraction = zip(
            *(_z_contraction(t, jnp.mean(d), jnp.var(d), v) for t, d, v in zip((mean, precision), draws, prior_var))
        )
        return ranks, jnp.sum(samples["diverging"]), jnp.stack(z), jnp.stack(contraction)

    return jax.vmap(one)(keys)


@partial(jax.jit, static_argnames=("num_visits", "num_draws", "batch_size"))
def _task_ranks(keys, library, count_scale, num_visits, num_draws, batch_size):
    r"""Ranks of the true task among draws from the generative posterior, one replication per key.

    Each replication draws :math:`T` uniformly, ``num_visits`` visits uniformly
    over the keys, and for every visited key :math:`(M, \lambda)` from task
    :math:`T`'s library posterior and the statistics of its rewards
    (:func:`~btlt_ppl.inference.normal_gamma.sample_reward_stats`): the generative
    task-identity model of SPEC section 6. The posterior is
    :func:`~btlt_ppl.inference.generative_log_likelihood` of the statistics, or,
    for the negative control, of the statistics scaled as if every key had
    ``count_scale`` times its rewards with the same mean and spread.
    """
    num_tasks, num_pairs = library.theta.shape
    log_prior = jnp.zeros(num_tasks, library.theta.dtype)

    def one(key):
        key_task, key_visit, key_stats, key_draw, key_tie = jax.random.split(key, 5)
        task = jax.random.categorical(key_task, log_prior)
        # Only visited keys enter the likelihood, so the replication works on
        # the (at most num_visits) distinct ones; padding entries get count 0.
        visits = jax.random.randint(key_visit, (num_visits,), 0, num_pairs)
        pairs, count = jnp.unique(visits, return_counts=True, size=num_visits, fill_value=-1)
        count = jnp.where(pairs >= 0, count, 0).astype(library.theta.dtype)
        visited = NormalGamma(*(x[:, jnp.maximum(pairs, 0)] for x in library))
        _, _, stats = sample_reward_stats(key_stats, NormalGamma(*(x[task] for x in visited)), count)
        scored = RewardStats(stats.count * count_scale, stats.mean, stats.m2 * count_scale)
        log_lik = generative_log_likelihood(visited, scored)
        draws = jax.random.categorical(key_draw, log_task_posterior(log_lik, log_prior), shape=(num_draws,))
        ties = jnp.sum(draws == task)
        return (jnp.sum(draws < task) + jax.random.randint(key_tie, (), 0, ties + 1))[None]

    return jax.lax.map(one, keys, batch_size=batch_size)


def _flat_library(library) -> NormalGamma:
    post = library.posterior
    return NormalGamma(*(jnp.asarray(x).reshape(library.num_tasks, -1) for x in post))


def _pit(key, ranks, num_draws):
    """Randomised PIT ``(r + v)/(L + 1)``, exactly uniform when ``r`` is uniform on ``0..L``."""
    return (ranks + np.asarray(jax.random.uniform(key, ranks.shape))) / (num_draws + 1)


def _pvalues(pit: xr.Dataset) -> xr.Dataset:
    p_values, _, _ = pit.azstats.uniformity_test(dim=["replication"], method="pot_c")
    return p_values


def _case_tree(key, ranks: np.ndarray, quantities, num_draws: int, summary=None) -> xr.DataTree:
    dims = ("replication",)
    ranks = np.asarray(ranks)
    pit = _pit(key, ranks, num_draws)
    attrs = {"num_draws": num_draws}
    nodes = {
        "prior_sbc": xr.Dataset({q: (dims, ranks[:, j]) for j, q in enumerate(quantities)}, attrs=attrs),
        "pit": xr.Dataset({q: (dims, pit[:, j]) for j, q in enumerate(quantities)}, attrs=attrs),
    }
    if summary is not None:
        z, contraction = (np.asarray(x) for x in summary)
        nodes["posterior_summary"] = xr.Dataset(
            {"z": (("replication", "quantity"), z), "contraction": (("replication", "quantity"), contraction)},
            coords={"quantity": list(_SUMMARISED)},
        )
    return xr.DataTree.from_dict(nodes)


def _check_sizes(profile: str, overrides: dict) -> dict:
    sizes = resolve_sizes(SIZES, profile, overrides)
    return {name: check_count(name, value) for name, value in sizes.items()}


def _root_keys(seed):
    """``key_exact, key_nuts, key_task, key_pit``: the streams of the cases and the PIT jitter."""
    return jax.random.split(jax.random.key(seed), 4)


def _prior() -> NormalGamma:
    return NormalGamma(*(jnp.asarray(x, dtype=jnp.result_type(float)) for x in PRIOR))


def _nuts_chunk(case, replications, seed, sizes) -> xr.Dataset:
    """NUTS ranks of ``replications`` (key ``fold_in(key_nuts, j)``): the chunk function of the NUTS sweep."""
    keys = replication_keys(_root_keys(seed)[1], jnp.asarray(replications))
    ranks, divergent, z, contraction = _nuts_ranks(
        keys, _prior(), sizes["num_obs"], sizes["num_draws"], sizes["nuts_warmup"], sizes["nuts_thin"]
    )
    return xr.Dataset(
        {
            "rank": (("replication", "quantity"), np.asarray(ranks)),
            "divergent": ("replication", np.asarray(divergent)),
            "z": (("replication", "summarised"), np.asarray(z)),
            "contraction": (("replication", "summarised"), np.asarray(contraction)),
        }
    )


def _task_chunk(case, replications, seed, sizes) -> xr.Dataset:
    """Task-identity ranks of ``replications`` (key ``fold_in(key_task, j)``) for ``case``; both cases see the same targets."""
    keys = replication_keys(_root_keys(seed)[2], jnp.asarray(replications))
    scale = OVERCONFIDENCE if case == "task_identity_misspecified" else 1.0
    library = _flat_library(four_corner_library())
    ranks = _task_ranks(keys, library, scale, sizes["num_visits"], sizes["num_draws"], sizes["batch_size"])
    return xr.Dataset({"rank": (("replication", "quantity"), np.asarray(ranks))})


def run(
    profile: str = "quick",
    seed: int = 0,
    progress: bool = True,
    runner: SweepRunner | None = None,
    **overrides,
) -> xr.DataTree:
    """Run the five SBC cases (module docstring).

    Parameters
    ----------
    profile : {"tiny", "quick", "paper"}
        Sizes from :data:`SIZES`.
    seed : int
        ``key(seed)`` is split into keys for the exact, NUTS and task cases and
        the PIT jitter; NUTS and task replication ``j`` fold ``j`` into theirs,
        so their chunking does not change them. The two exact cases see the
        same datasets, and so do the two task cases, so each negative control
        differs from its correct case only in the posterior.
    progress : bool
        Show a progress bar over the three samplers.
    runner : SweepRunner, optional
        Runs the chunks of the NUTS and task-identity sweeps (in-process by
        default; a Dask client, a chunk store and resume through
        :class:`~btlt_ppl.validation.sweeps.SweepRunner`). The exact cases are one
        call: their batched rejection sampler draws for all replications at
        once, and 100,000 of them take seconds.
    **overrides
        Replace entries of the profile's sizes.

    Returns
    -------
    xarray.DataTree
        The root is the labelled summary: ``p_value`` and ``mean_pit`` over
        ``test`` (``case/quantity``), ``num_replications`` over ``case``,
        ``num_divergent`` (NUTS) and the checks ``<case>_uniform`` and
        ``<negative case>_flagged``. Node ``<case>`` holds ``prior_sbc``
        (integer ranks over ``replication``, ``attrs["num_draws"]`` = L) and
        ``pit`` (the randomised PIT values).

    Raises
    ------
    ValueError
        For an unknown profile or override, or a size that is not an integer >= 1.
    """
    sizes = _check_sizes(profile, overrides)
    runner = SweepRunner() if runner is None else runner
    prior = _prior()
    num_draws = sizes["num_draws"]

    key_exact, _, _, key_pit = _root_keys(seed)
    ranks, summaries = {}, {}
    with tqdm(total=3, desc="sbc", disable=not progress) as bar:
        exact, z, contraction = _exact_ranks(
            key_exact,
            prior,
            (posterior, posterior_without_shrinkage, prior_only),
            sizes["num_exact"],
            sizes["num_obs"],
            num_draws,
        )
        for j, case in enumerate(CASES[:3]):
            ranks[case], summaries[case] = np.asarray(exact[j]), (z[j], contraction[j])
        bar.update()
        nuts = runner(
            Sweep(
                "sbc_nuts",
                partial(_nuts_chunk, sizes=sizes),
                sizes["num_nuts"],
                sizes["nuts_chunk"],
                seed,
                config=sizes,
            )
        )
        ranks["nuts"], divergent = nuts["rank"].values, nuts["divergent"].values
        summaries["nuts"] = (nuts["z"].values, nuts["contraction"].values)
        bar.update()
        task_cases = ("task_identity", "task_identity_misspecified")
        task = runner(
            Sweep(
                "sbc_task",
                partial(_task_chunk, sizes=sizes),
                sizes["num_task"],
                sizes["task_chunk"],
                seed,
                settings=task_cases,
                setting_dim="case",
                config=sizes,
            )
        )
        for case in task_cases:
            ranks[case] = task["rank"].sel(case=case).values
        bar.update()

    nodes, tests, p_values, mean_pits = {}, [], [], []
    for j, case in enumerate(CASES):
        quantities = _QUANTITIES[case]
        nodes[case] = tree = _case_tree(
            jax.random.fold_in(key_pit, j), ranks[case], quantities, num_draws, summaries.get(case)
        )
        pv = _pvalues(tree["pit"].to_dataset())
        tests += [f"{case}/{q}" for q in quantities]
        p_values += [float(pv[q]) for q in quantities]
        mean_pits += [float(tree["pit"][q].mean()) for q in quantities]

    p_by_case = {case: [p for t, p in zip(tests, p_values) if t.split("/")[0] == case] for case in CASES}
    parameters_only = min(p for t, p in zip(tests, p_values) if t in ("exact_prior_only/M", "exact_prior_only/lambda"))
    margins = {f"{case}_uniform": (min(p_by_case[case]), LEVEL) for case in CASES if case not in _NEGATIVE} | {
        f"{case}_flagged": (min(p_by_case[case]), LEVEL) for case in _NEGATIVE
    }
    margins["exact_prior_only_missed_by_parameters"] = (parameters_only, LEVEL)
    checks = {
        name: (value > bound if not name.endswith("_flagged") else value <= bound)
        for name, (value, bound) in margins.items()
    }
    data_vars = {
        "p_value": (("test",), np.array(p_values)),
        "mean_pit": (("test",), np.array(mean_pits)),
        "num_replications": (("case",), np.array([ranks[case].shape[0] for case in CASES])),
        "num_divergent": ((), int(np.sum(divergent))),
    }
    settings = dict(
        profile=profile,
        seed=seed,
        level=LEVEL,
        overconfidence=OVERCONFIDENCE,
        prior=dict(zip(NormalGamma._fields, (float(v) for v in PRIOR))),
        library="four_corner_library(slip=0.01, num_tasks=14, samples_per_pair=10000, seed=0)",
        uniformity_test="arviz_stats pot_c on randomised PIT (r + v)/(L + 1)",
        **sizes,
    )
    summary = make_result(
        "sbc", data_vars, checks, settings, coords={"test": tests, "case": list(CASES)}, margins=margins
    )
    return xr.DataTree.from_dict({"/": summary, **{case: tree for case, tree in nodes.items()}})


def plot(result: xr.DataTree) -> dict:
    """PIT-ECDF of every case (ArviZ ``plot_ecdf_pit``) with 99 % simultaneous bands, from the saved result.

    ``plot_ecdf_pit`` marks the points that drive its ``pot_c`` p-value (the
    suite's gate). Its band-drawing ``"envelope"`` method fails in the
    installed arviz-plots (it passes a DataArray to ``np.linspace``), so the
    same band, :func:`~btlt_ppl.validation.sbc_diagnostics.uniform_band` (Säilynoja et al. 2022,
    valid for the independent PIT values of SBC), is drawn onto each panel.
    """
    matplotlib.use("Agg")
    figures = {}
    for case in CASES:
        num = result[case]["pit"].sizes["replication"]
        pc = azp.plot_ecdf_pit(result[case], group="pit", sample_dims=["replication"], backend="matplotlib")
        # The band depends only on the number of replications: cases and views share it.
        x, lower, upper = views.uniform_band(num, BAND_PROB, BAND_SIMULATIONS)
        for ax in pc.viz["figure"].item().axes:
            ax.fill_between(x, lower - x, upper - x, step="post", color="grey", alpha=0.25, linewidth=0)
        fig = pc.viz["figure"].item()
        fig.suptitle(f"SBC {case}: PIT-ECDF minus uniform, {num} replications, {BAND_PROB:.0%} band", y=1.04)
        figures[f"sbc_{case}"] = fig
    figures |= _calibration_views(result)
    return figures


def _calibration_views(result: xr.DataTree) -> dict:
    """Rank histograms, ECDF and coverage differences, z against contraction: one figure each, a row per case."""
    import matplotlib.pyplot as plt

    width = max(len(q) for q in _QUANTITIES.values())
    shape = dict(nrows=len(CASES), ncols=width, figsize=(3.0 * width, 1.9 * len(CASES)), squeeze=False)
    out = {}
    for name, view in (
        ("sbc_rank_histograms", "hist"),
        ("sbc_ecdf_difference", "ecdf"),
        ("sbc_coverage_difference", "coverage"),
    ):
        fig, axes = plt.subplots(**shape)
        for row, case in zip(axes, CASES):
            ranks = result[case]["prior_sbc"].to_dataset()
            pit = result[case]["pit"].to_dataset()
            num_draws = int(ranks.attrs["num_draws"])
            if view == "hist":
                bins = min(_HISTOGRAM_BINS, num_draws + 1)
                hists = {q: views.rank_histogram(ranks[q].values, num_draws, bins, BAND_PROB) for q in ranks.data_vars}
                views.draw_rank_histograms(row, hists, case)
            elif view == "ecdf":
                bands = {q: views.ecdf_difference(pit[q].values, BAND_PROB, BAND_SIMULATIONS) for q in pit.data_vars}
                views.draw_lines(row, bands, case, "PIT")
            else:
                bands = {q: views.coverage_difference(pit[q].values, BAND_PROB, BAND_SIMULATIONS) for q in pit.data_vars}
                views.draw_lines(row, bands, case, "central interval level")
            for ax in row[len(ranks.data_vars) :]:
                ax.set_axis_off()
        fig.suptitle(f"SBC {name.removeprefix('sbc_').replace('_', ' ')} ({BAND_PROB:.0%} simultaneous bands)")
        fig.tight_layout()
        out[name] = fig
    summarised = [case for case in CASES if "posterior_summary" in result[case].children]
    fig, axes = plt.subplots(
        nrows=len(summarised), ncols=len(_SUMMARISED), figsize=(6, 1.9 * len(summarised)), squeeze=False
    )
    for row, case in zip(axes, summarised):
        ds = result[case]["posterior_summary"].to_dataset()
        pairs = {q: (ds.z.sel(quantity=q).values, ds.contraction.sel(quantity=q).values) for q in _SUMMARISED}
        views.draw_z_contraction(row, pairs, case)
    fig.suptitle("SBC posterior z-score against contraction")
    fig.tight_layout()
    out["sbc_z_contraction"] = fig
    return out


def describe(result: xr.DataTree) -> str:
    """One paragraph: which cases are uniform and whether the negative controls are caught."""
    summary = result.to_dataset()
    settings = result_settings(summary)
    parts = []
    for test, p in zip(summary.test.values, summary.p_value.values):
        parts.append(f"{test}: p = {p:.3g}")
    failed = [str(c) for c, ok in zip(summary.check.values, summary.check_passed.values) if not ok]
    verdict = "All checks hold" if not failed else f"Failing: {', '.join(failed)}"
    return (
        f"Ranks of the true value among L = {settings['num_draws']} posterior draws, as randomised PIT, "
        f"tested for uniformity with ArviZ's pot_c at level {settings['level']}: "
        + "; ".join(parts)
        + f". {verdict}. The correct posteriors (exact, NUTS, and the exact task posterior of the "
        "generative task-identity model on rewards simulated from it) should be uniform; the "
        "posterior without the shrinkage term and the task posterior with "
        f"{settings['overconfidence']:g}x the rewards must be flagged. The prior-only control passes on M and "
        "lambda and must be caught by the log-likelihood test quantity (loglik)."
    )
