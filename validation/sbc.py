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

Gate: the ``pot_c`` p-value is above ``LEVEL`` = 0.001 for every quantity of
a correct case (false alarm 0.1 % per quantity, about 0.5 % for the five of
a run), and below it for some quantity of each negative control.

Every replication is vectorised: exact and task cases with ``vmap``
(``lax.map`` in batches for the task posterior, whose per-replication table is
``[tasks, pairs]``), NUTS with one compiled :func:`~btlt_ppl.models.normal_gamma.sample_nuts`
vmapped over keys and datasets, so nothing recompiles per replication.

References
----------
S. Talts, M. Betancourt, D. Simpson, A. Vehtari and A. Gelman, "Validating
Bayesian inference algorithms with simulation-based calibration",
arXiv:1804.06788, 2018.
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
from arviz_stats.ecdf_utils import ecdf_pit
from tqdm import tqdm

from btlt_ppl.validation.sweeps import Sweep, SweepRunner, replication_keys
from btlt_ppl.inference import generative_log_likelihood, log_task_posterior
from btlt_ppl.inference.checks import check_count
from btlt_ppl.models.normal_gamma import sample_nuts
from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats, posterior, reward_stats, sample_reward_stats
from btlt_ppl.validation.libraries import four_corner_library
from btlt_ppl.validation.results import make_result, result_settings
from btlt_ppl.validation.sizes import resolve_sizes

__all__ = [
    "CASES",
    "LEVEL",
    "OVERCONFIDENCE",
    "PRIOR",
    "SIZES",
    "TITLE",
    "describe",
    "plot",
    "posterior_without_shrinkage",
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

CASES = ("exact", "exact_misspecified", "nuts", "task_identity", "task_identity_misspecified")
_NEGATIVE = ("exact_misspecified", "task_identity_misspecified")
_QUANTITIES = {"exact": ("M", "lambda"), "nuts": ("M", "lambda"), "task_identity": ("T",)}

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
    """Ranks ``[fns, replications, (M, lambda)]``; every posterior sees the same datasets."""
    key_data, key_post = jax.random.split(key)
    keys = jax.random.split(key_data, num_replications)
    mean, precision, rewards = jax.vmap(lambda k: _simulate_rewards(k, prior, num_obs))(keys)
    stats = reward_stats(rewards)
    post = NormalGamma(*(jnp.stack(x)[..., None] for x in zip(*(fn(prior, stats) for fn in posterior_fns))))
    # One gamma call over [fns, replications, L] vectorises the rejection
    # sampler (and compiles once) where a vmap per replication or posterior would not.
    draws = _normal_gamma_draws(key_post, post, (len(posterior_fns), num_replications, num_draws))
    return jnp.stack([jnp.sum(d < t[:, None], axis=-1) for t, d in zip((mean, precision), draws)], axis=-1)


@partial(jax.jit, static_argnames=("num_obs", "num_draws", "num_warmup", "thin"))
def _nuts_ranks(keys, prior, num_obs, num_draws, num_warmup, thin):
    def one(key):
        key_data, key_post = jax.random.split(key)
        mean, precision, rewards = _simulate_rewards(key_data, prior, num_obs)
        samples = sample_nuts(
            key_post, prior, rewards, num_warmup=num_warmup, num_samples=num_draws * thin, num_chains=1
        )
        draws = (samples["mean"][0, ::thin], samples["precision"][0, ::thin])
        return _ranks((mean, precision), draws), jnp.sum(samples["diverging"])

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


def _case_tree(key, ranks: np.ndarray, quantities, num_draws: int) -> xr.DataTree:
    dims = ("replication",)
    ranks = np.asarray(ranks)
    pit = _pit(key, ranks, num_draws)
    attrs = {"num_draws": num_draws}
    return xr.DataTree.from_dict(
        {
            "prior_sbc": xr.Dataset({q: (dims, ranks[:, j]) for j, q in enumerate(quantities)}, attrs=attrs),
            "pit": xr.Dataset({q: (dims, pit[:, j]) for j, q in enumerate(quantities)}, attrs=attrs),
        }
    )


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
    ranks, divergent = _nuts_ranks(
        keys, _prior(), sizes["num_obs"], sizes["num_draws"], sizes["nuts_warmup"], sizes["nuts_thin"]
    )
    return xr.Dataset(
        {
            "rank": (("replication", "quantity"), np.asarray(ranks)),
            "divergent": ("replication", np.asarray(divergent)),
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
    ranks = {}
    with tqdm(total=3, desc="sbc", disable=not progress) as bar:
        exact = _exact_ranks(
            key_exact,
            prior,
            (posterior, posterior_without_shrinkage),
            sizes["num_exact"],
            sizes["num_obs"],
            num_draws,
        )
        ranks["exact"], ranks["exact_misspecified"] = np.asarray(exact)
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
        quantities = _QUANTITIES[case.removesuffix("_misspecified")]
        nodes[case] = tree = _case_tree(jax.random.fold_in(key_pit, j), ranks[case], quantities, num_draws)
        pv = _pvalues(tree["pit"].to_dataset())
        tests += [f"{case}/{q}" for q in quantities]
        p_values += [float(pv[q]) for q in quantities]
        mean_pits += [float(tree["pit"][q].mean()) for q in quantities]

    p_by_case = {case: [p for t, p in zip(tests, p_values) if t.split("/")[0] == case] for case in CASES}
    checks = {f"{case}_uniform": min(p_by_case[case]) > LEVEL for case in CASES if case not in _NEGATIVE} | {
        f"{case}_flagged": min(p_by_case[case]) <= LEVEL for case in _NEGATIVE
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
    summary = make_result("sbc", data_vars, checks, settings, coords={"test": tests, "case": list(CASES)})
    return xr.DataTree.from_dict({"/": summary, **{case: tree for case, tree in nodes.items()}})


def plot(result: xr.DataTree) -> dict:
    """PIT-ECDF of every case (ArviZ ``plot_ecdf_pit``) with 99 % simultaneous bands, from the saved result.

    ``plot_ecdf_pit`` marks the points that drive its ``pot_c`` p-value (the
    suite's gate). Its band-drawing ``"envelope"`` method fails in the
    installed arviz-plots (it passes a DataArray to ``np.linspace``), so the
    same band, :func:`arviz_stats.ecdf_utils.ecdf_pit` (Säilynoja et al. 2022,
    valid for the independent PIT values of SBC), is drawn onto each panel.
    """
    matplotlib.use("Agg")
    figures, bands = {}, {}
    for case in CASES:
        num = result[case]["pit"].sizes["replication"]
        pc = azp.plot_ecdf_pit(result[case], group="pit", sample_dims=["replication"], backend="matplotlib")
        # The band depends only on the number of replications; cases share it.
        if num not in bands:
            bands[num] = ecdf_pit(np.linspace(0, 1, num), BAND_PROB, n_simulations=BAND_SIMULATIONS)
        x, _, lower, upper = bands[num]
        for ax in pc.viz["figure"].item().axes:
            ax.fill_between(x, lower - x, upper - x, step="post", color="grey", alpha=0.25, linewidth=0)
        fig = pc.viz["figure"].item()
        fig.suptitle(f"SBC {case}: PIT-ECDF minus uniform, {num} replications, {BAND_PROB:.0%} band", y=1.04)
        figures[f"sbc_{case}"] = fig
    return figures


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
        f"{settings['overconfidence']:g}x the rewards must be flagged."
    )
