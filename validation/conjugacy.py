r"""Exact-versus-MCMC conjugacy suite (SPEC section 6).

NUTS draws from :func:`btlt_ppl.models.normal_gamma.normal_gamma_model` are
compared with the closed-form posterior :func:`btlt_ppl.posterior`. For each
quantity :math:`q` the estimate is the mean of a function :math:`f` of the draws

=============  ===========================  ==============================
quantity       exact                        :math:`f` of a draw
=============  ===========================  ==============================
``mean_M``     :math:`\theta'`              :math:`M`
``var_M``      :math:`\beta'/(\tau'(\alpha'-1))`  :math:`(M - \bar M)^2`
``mean_lambda``  :math:`\alpha'/\beta'`     :math:`\lambda`
``var_lambda``   :math:`\alpha'/\beta'^2`   :math:`(\lambda - \bar\lambda)^2`
``mean_S2``    :math:`\beta'/(\alpha'-1)`   :math:`1/\lambda`
=============  ===========================  ==============================

and :math:`z = (\hat q - q)/\mathrm{MCSE}`, judged by
:func:`btlt_ppl.validation.mcmc.compare_with_mcmc`, that is the package's
published :func:`btlt_ppl.testing.mcmc_z_test` (ArviZ's MCSE and ESS of the
mean of :math:`f`, a Student-t reference with ESS/3.5 degrees of freedom,
Bonferroni over the five quantities at the family-wise rate ``MCMC_ALPHA``),
with rank-normalised split ``az.rhat`` beside it. For a variance, :math:`f`
is centred on the sample mean and the MCSE is that of the mean of the
squared deviations; the centring's own error changes the estimate by
:math:`O(1/\mathrm{ESS})`, far below one MCSE (:math:`O(1/\sqrt{\mathrm{ESS}})`).

Alongside, Kolmogorov-Smirnov tests compare draws, thinned to about one per
effective sample, with the exact marginals: Student-t for :math:`M`
(:func:`btlt_ppl.mean_marginal`) and Gamma for :math:`\lambda`.

False-alarm rates of the checks on a correct posterior: the z-tests of the
suite's five MCMC cases fail with probability at most ``SUITE_ALPHA`` = 0.001
together (``MCMC_ALPHA`` = 2e-4 per case), the KS test with probability
``KS_LEVEL`` = 0.001 per marginal; over the three datasets of
:func:`run_conjugacy` that is about 0.7 % at most for a fresh seed.
"""

from __future__ import annotations

import math

import arviz as az
import jax
import numpy as np
import xarray as xr
from arviz_base import from_dict
from scipy import stats
from tqdm import tqdm

from btlt_ppl.inference.checks import check_count
from btlt_ppl.inference.normal_gamma import (
    NormalGamma,
    mean_marginal,
    mean_variance,
    posterior,
    precision_mean,
    precision_variance,
    reward_stats,
    variance_mean,
)
from btlt_ppl.models.normal_gamma import sample_nuts
from btlt_ppl.validation.datasets import DATASETS, make_dataset
from btlt_ppl.validation.mcmc import MCMC_ALPHA, compare_with_mcmc
from btlt_ppl.validation.results import make_result
from btlt_ppl.validation.task_identity import CASES as TASK_IDENTITY_CASES
from btlt_ppl.validation.task_identity import task_identity_conjugacy

__all__ = [
    "DEFAULT_PRIOR",
    "HOW_TO_READ",
    "KS_LEVEL",
    "QUANTITIES",
    "SIZES",
    "SUITES",
    "TITLE",
    "describe",
    "normal_gamma_conjugacy",
    "plot",
    "run",
    "run_conjugacy",
]

TITLE = "Conjugacy: closed forms against NumPyro (NUTS, DiscreteHMCGibbs, enumeration)"

#: MCMC sizes per report profile (the suite contract of btlt_ppl.report).
SIZES = {
    "tiny": dict(num_warmup=500, num_samples=1000, num_chains=2),
    "quick": dict(num_warmup=1000, num_samples=1000, num_chains=2),
    "paper": dict(num_warmup=2000, num_samples=4000, num_chains=4),
}

#: Prior of the suite. Its mean (5) lies far from every dataset's (about 0 or
#: 1), so the shrinkage term of beta' is large (about 12 for 50 rewards) and a
#: posterior that drops it is many MCSEs off in Var[M], E[lambda] and E[S^2].
DEFAULT_PRIOR = NormalGamma(5.0, 1.0, 2.0, 1.0)

QUANTITIES = ("mean_M", "var_M", "mean_lambda", "var_lambda", "mean_S2")

#: Level of the KS tests: the false-alarm rate per marginal.
KS_LEVEL = 1e-3
R_HAT_MAX = 1.01
ESS_MIN = 400

_SAMPLE_DIMS = ("chain", "draw")


def _exact(ng: NormalGamma) -> np.ndarray:
    values = (ng.theta, mean_variance(ng), precision_mean(ng), precision_variance(ng), variance_mean(ng))
    return np.array([float(v) for v in values])


def _functionals(samples: dict) -> xr.Dataset:
    """Per-draw functions whose means estimate :data:`QUANTITIES`."""
    m = np.asarray(samples["mean"])
    lam = np.asarray(samples["precision"])
    values = (m, (m - m.mean()) ** 2, lam, (lam - lam.mean()) ** 2, np.asarray(samples["variance"]))
    return xr.Dataset({q: (_SAMPLE_DIMS, v) for q, v in zip(QUANTITIES, values)})


def _stacked(ds: xr.Dataset) -> np.ndarray:
    return np.array([float(ds[q]) for q in QUANTITIES])


def _ks(samples: dict, ng: NormalGamma) -> tuple[np.ndarray, np.ndarray, int]:
    """KS statistics and p-values of ``M`` and ``lambda`` draws against the exact marginals."""
    draws = xr.Dataset({k: (_SAMPLE_DIMS, np.asarray(samples[k])) for k in ("mean", "precision")})
    ess_bulk = az.ess(draws, sample_dims=list(_SAMPLE_DIMS), method="bulk")
    total = draws.sizes["chain"] * draws.sizes["draw"]
    # KS assumes independent draws: keep about one per effective sample.
    stride = max(1, math.ceil(total / min(float(ess_bulk[k]) for k in draws.data_vars)))
    t = mean_marginal(ng)
    exact_cdfs = {
        "mean": stats.t(float(t.df), float(t.loc), float(t.scale)).cdf,
        "precision": stats.gamma(float(ng.alpha), scale=1 / float(ng.beta)).cdf,
    }
    results = [stats.kstest(draws[k].values[:, ::stride].ravel(), cdf) for k, cdf in exact_cdfs.items()]
    return np.array([r.statistic for r in results]), np.array([r.pvalue for r in results]), stride


def normal_gamma_conjugacy(
    rewards,
    prior: NormalGamma = DEFAULT_PRIOR,
    *,
    num_warmup: int = 1000,
    num_samples: int = 1000,
    num_chains: int = 2,
    num_rewards: int = 50,
    seed: int = 0,
    posterior_fn=posterior,
    keep_fit: bool = False,
):
    """Compare NUTS on the normal-gamma model with ``posterior_fn`` on one dataset.

    Parameters
    ----------
    rewards : str or array of shape ``[n]``
        A dataset name of :data:`btlt_ppl.validation.datasets.DATASETS`
        (generated with ``seed`` and ``num_rewards``) or the rewards themselves.
    prior : NormalGamma
        Scalar prior; the default is far from the data (:data:`DEFAULT_PRIOR`).
    num_warmup, num_samples, num_chains : int
        NUTS settings.
    seed : int
        Seeds the dataset and the NUTS key.
    posterior_fn : callable
        ``(prior, stats) -> NormalGamma``, the closed form under test; a wrong
        one must make the suite fail.
    keep_fit : bool
        Also return the NUTS fit as an ArviZ DataTree (groups ``posterior``:
        ``mean``, ``precision``, ``variance``; ``sample_stats``: ``diverging``).

    Returns
    -------
    xarray.Dataset, or (xarray.Dataset, xarray.DataTree) with ``keep_fit``
        A labelled result (:mod:`btlt_ppl.validation.results`): ``exact``,
        ``estimate``, ``mcse``, ``z``, ``r_hat`` and ``ess`` over ``quantity``;
        ``ks_statistic`` and ``ks_pvalue`` over ``marginal``; the exact
        ``posterior`` over ``param``; ``num_divergent``; checks ``matches_mcmc``,
        ``r_hat_below_1_01``, ``ess_above_400``, ``ks_pvalue_above_0_001`` and
        ``no_divergences``.

    Raises
    ------
    ValueError
        For an unknown dataset name, non-positive sizes, rewards that are not a
        finite 1-D array, or an invalid prior.
    """
    sizes = dict(num_warmup=num_warmup, num_samples=num_samples, num_chains=num_chains)
    sizes = {k: check_count(k, v) for k, v in sizes.items()}
    name = rewards if isinstance(rewards, str) else "custom"
    if isinstance(rewards, str):
        rewards = make_dataset(rewards, seed, num_rewards)
    rewards = np.asarray(rewards, dtype=float)
    if rewards.ndim != 1 or rewards.size == 0:
        raise ValueError(f"rewards must be a non-empty 1-D array; got shape {rewards.shape}")
    prior = NormalGamma(*(np.asarray(v, dtype=float) for v in prior)).validate()
    if any(np.ndim(v) for v in prior):
        raise ValueError("prior must hold scalar parameters")
    exact_ng = posterior_fn(prior, reward_stats(rewards))
    samples = sample_nuts(jax.random.key(seed), prior, rewards, **sizes)

    draws = _functionals(samples)
    exact = _exact(exact_ng)
    dims = list(_SAMPLE_DIMS)
    comparison = compare_with_mcmc(exact, np.stack([draws[q].values for q in QUANTITIES], axis=-1))
    r_hat = _stacked(az.rhat(draws, sample_dims=dims))
    estimate, mcse, ess, z = comparison.estimate, comparison.mcse, comparison.ess, comparison.z
    ks_statistic, ks_pvalue, stride = _ks(samples, exact_ng)
    num_divergent = int(np.sum(samples["diverging"]))

    checks = {
        "matches_mcmc": comparison.passed,
        "r_hat_below_1_01": bool(np.all(r_hat < R_HAT_MAX)),
        "ess_above_400": bool(np.all(ess > ESS_MIN)),
        "ks_pvalue_above_0_001": bool(np.all(ks_pvalue > KS_LEVEL)),
        "no_divergences": num_divergent == 0,
    }
    settings = dict(
        dataset=name,
        num_rewards=int(rewards.size),
        prior=dict(zip(NormalGamma._fields, (float(v) for v in prior))),
        seed=seed,
        posterior_fn=getattr(posterior_fn, "__qualname__", repr(posterior_fn)),
        ks_level=KS_LEVEL,
        mcmc_alpha=MCMC_ALPHA,
        ks_thinning=stride,
        **sizes,
    )
    q, marg = ("quantity",), ("marginal",)
    data_vars = dict(
        exact=(q, exact), estimate=(q, estimate), mcse=(q, mcse), z=(q, z), r_hat=(q, r_hat), ess=(q, ess),
        p_value=(q, comparison.p_value), z_threshold=(q, comparison.z_threshold), p_level=((), comparison.level),
        ks_statistic=(marg, ks_statistic), ks_pvalue=(marg, ks_pvalue),
        posterior=(("param",), np.array([float(v) for v in exact_ng])),
        num_divergent=((), num_divergent),
    )
    coords = dict(quantity=list(QUANTITIES), marginal=["M", "lambda"], param=list(NormalGamma._fields))
    margins = {
        "matches_mcmc": (float(np.min(comparison.p_value)), comparison.level),
        "r_hat_below_1_01": (float(np.max(r_hat)), R_HAT_MAX),
        "ess_above_400": (float(np.min(ess)), ESS_MIN),
        "ks_pvalue_above_0_001": (float(np.min(ks_pvalue)), KS_LEVEL),
        "no_divergences": (float(num_divergent), 0.0),
    }
    result = make_result(f"conjugacy/normal_gamma/{name}", data_vars, checks, settings, coords, margins)
    if not keep_fit:
        return result
    fit = from_dict(
        {
            "posterior": {k: np.asarray(samples[k]) for k in ("mean", "precision", "variance")},
            "sample_stats": {"diverging": np.asarray(samples["diverging"])},
        }
    )
    return result, fit


def _normal_gamma_case(case: str, seed: int, **sizes) -> dict:
    """The labelled result of one dataset and, under ``<case>/fit``, its NUTS fit."""
    result, fit = normal_gamma_conjugacy(case, seed=seed, keep_fit=True, **sizes)
    return {case: result, f"{case}/fit": fit}


def _task_identity_case(case: str, seed: int, **sizes) -> dict:
    return {case: task_identity_conjugacy(case, seed=seed, **sizes)}


#: Suite name -> ``(cases, (case, seed, **sizes) -> {node: result or fit})``.
#: Every model checked exact-versus-MCMC registers here.
SUITES = {
    "normal_gamma": (tuple(DATASETS), _normal_gamma_case),
    "task_identity": (TASK_IDENTITY_CASES, _task_identity_case),
}


def run_conjugacy(
    seed: int = 0,
    num_warmup: int = 1000,
    num_samples: int = 1000,
    num_chains: int = 2,
    progress: bool = False,
) -> xr.DataTree:
    """Run every conjugacy suite on every dataset, with a progress bar over the cases.

    Returns
    -------
    xarray.DataTree
        One node per ``suite/case``, each a labelled result; the normal-gamma
        cases have a child ``fit`` with the NUTS draws as ArviZ groups
        ``posterior`` and ``sample_stats``.
    """
    sizes = dict(num_warmup=num_warmup, num_samples=num_samples, num_chains=num_chains)
    jobs = [(suite, case, fn) for suite, (cases, fn) in SUITES.items() for case in cases]
    nodes = {}
    with tqdm(total=len(jobs), desc="conjugacy", unit="case", disable=not progress) as bar:
        for suite, case, fn in jobs:
            bar.set_postfix_str(f"{suite}/{case}")
            nodes |= {f"{suite}/{path}": node for path, node in fn(case, seed, **sizes).items()}
            bar.update()
    return xr.DataTree.from_dict(nodes)


def run(profile: str = "quick", seed: int = 0, progress: bool = True, **overrides) -> xr.DataTree:
    """The conjugacy suite at a report profile's sizes (see :data:`SIZES`)."""
    if profile not in SIZES:
        raise ValueError(f"profile must be one of {tuple(SIZES)}; got {profile!r}")
    return run_conjugacy(seed, progress=progress, **{**SIZES[profile], **overrides})


#: What a reader looks for in each figure of :func:`plot`.
HOW_TO_READ = {
    "z_scores": "One bar per closed-form quantity and case: (MCMC estimate - exact) / MCSE. The ticks at each bar "
    "mark the largest passing |z| of the z-test (Student-t with ESS/3.5 degrees of freedom, Bonferroni over the "
    "case's quantities at a family-wise false-alarm rate of 0.001); a red bar is a closed form (or sampler) that "
    "disagrees.",
}


def _comparisons(result: xr.DataTree) -> list[tuple[str, float, float, bool]]:
    """``(label, z, largest passing |z|, passed)`` of every compared quantity in ``result``."""
    rows = []
    for path, node in result.subtree_with_keys:
        ds = node.to_dataset()
        if "z" not in ds.data_vars:
            continue
        dim = ds.z.dims[0]
        passed = ds.p_value.values >= float(ds.p_level)
        rows += [
            (f"{path} {name}", float(z), float(t), bool(ok))
            for name, z, t, ok in zip(ds[dim].values, ds.z.values, ds.z_threshold.values, passed)
        ]
    return rows


def plot(result: xr.DataTree) -> dict:
    """z-scores of every exact-versus-MCMC comparison, one bar per quantity and case, with its bound."""
    import matplotlib.pyplot as plt

    rows = _comparisons(result)
    fig, ax = plt.subplots(figsize=(8, 0.35 * len(rows) + 1.5))
    labels, values, bounds, ok = zip(*rows) if rows else ((), (), (), ())
    ax.barh(range(len(values)), values, color=["tab:blue" if good else "tab:red" for good in ok])
    ax.set_yticks(range(len(values)), labels, fontsize=7)
    for sign in (-1, 1):
        ax.scatter([sign * b for b in bounds], range(len(bounds)), marker="|", color="k", s=80)
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlabel("z = (MCMC estimate - exact) / MCSE")
    ax.set_title("Closed forms against MCMC (ticks: the z-test's bound per quantity)")
    ax.invert_yaxis()
    fig.tight_layout()
    return {"z_scores": fig}


def describe(result: xr.DataTree) -> str:
    """A short paragraph of what the numbers show: how many comparisons, the largest ``|z|``, any failure."""
    rows = _comparisons(result)
    if not rows:
        return "<p>No exact-versus-MCMC comparison in this result.</p>"
    label, worst, _, _ = max(rows, key=lambda row: abs(row[1]))
    failed = [name for name, _, _, ok in rows if not ok]
    verdict = (
        "every one within the bound"
        if not failed
        else f"{len(failed)} outside the bound ({', '.join(failed[:5])}{', ...' if len(failed) > 5 else ''})"
    )
    return (
        f"<p>{len(rows)} closed-form quantities compared with MCMC estimates, each as "
        f"z = (estimate - exact) / MCSE against the published z-test (btlt_ppl.testing.mcmc_z_test, "
        f"family-wise false-alarm rate {MCMC_ALPHA:g} per case): {verdict}. The largest |z| is "
        f"{abs(worst):.2f} ({label}).</p>"
    )
