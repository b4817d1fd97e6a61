r"""Calibration assertions for users' own regression tests, in the style of :mod:`numpy.testing`.

Each assertion is a statistical test with a declared false-alarm rate
``alpha``: on a correct (calibrated) input it fails with probability at most
``alpha`` (up to the asymptotic approximation named in its docstring), and a
fixed seed makes a test that passed once pass always. Each has a companion
``*_test`` function returning the test's numbers as a NamedTuple, for reports
and for checking the false-alarm rate over many replications.

========================  =====================================  ============================
assertion                 null hypothesis                        test
========================  =====================================  ============================
:func:`assert_matches_mcmc`  MCMC means, sds and quantiles      z with ArviZ MCSE against Student-t, Bonferroni
                             equal the exact values
:func:`assert_sbc_uniform`   SBC ranks are uniform              chi-square on bins, Monte Carlo p, Bonferroni
:func:`assert_coverage`      intervals cover at rate ``level``  exact two-sided binomial
========================  =====================================  ============================

A failure raises :class:`AssertionError` whose message says what was expected,
what was seen, and by how much.

References
----------
S. Talts, M. Betancourt, D. Simpson, A. Vehtari and A. Gelman, "Validating
Bayesian Inference Algorithms with Simulation-Based Calibration", 2018.
A. Vehtari, A. Gelman, D. Simpson, B. Carpenter and P.-C. Bürkner,
"Rank-normalization, folding, and localization: an improved R-hat", 2021
(the MCSE that :func:`arviz.mcse` computes).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from functools import lru_cache
from typing import NamedTuple

import arviz as az
import numpy as np
import xarray as xr
from scipy import stats

from btlt_ppl.testing.ess import ess_mean

__all__ = [
    "DEFAULT_ALPHA",
    "CoverageTest",
    "McmcTest",
    "SbcTest",
    "assert_coverage",
    "assert_matches_mcmc",
    "assert_sbc_uniform",
    "coverage_test",
    "mcmc_z_test",
    "sbc_uniformity_test",
]

#: Default false-alarm rate of every assertion: one failure in a thousand fresh seeds.
DEFAULT_ALPHA = 1e-3

#: ArviZ's MCSE needs a few draws per chain to estimate autocorrelation.
_MIN_DRAWS = 4

#: The z of :func:`mcmc_z_test` is referred to a Student-t of ESS / this many
#: degrees of freedom. ArviZ's MCSE is itself estimated from the chain's
#: autocorrelation, and its noise fattens the tails of z: at an ESS of about
#: 110 the normal reference fails 2 times too often at 1e-3. Measured over
#: 2e5 replications each of AR(1) chains (rho 0 to 0.9, ESS 115 to 1,250, 1
#: to 4 chains), t with ESS/3.5 degrees of freedom fails 0.88 to 1.06 times
#: the declared rate at 1e-3 and 0.93 to 1.02 times at 0.01 and 0.05: the
#: MCSE is about as noisy as a standard deviation from ESS/3.5 draws.
MCSE_DOF_DIVISOR = 3.5

#: Size of the Monte Carlo reference of :func:`sbc_uniformity_test`, in
#: simulated bin counts: ``max(_MIN_REFERENCE, _REFERENCE_WORK // num_bins)``
#: null tables, drawn once per (simulations, bins) and cached.
_REFERENCE_WORK = 20_000_000
_MIN_REFERENCE = 200_000


def _check_alpha(alpha) -> float:
    if (
        isinstance(alpha, bool)
        or not isinstance(alpha, (int, float, np.floating))
        or not 0 < alpha < 1
    ):
        raise ValueError(f"alpha must be a false-alarm rate in (0, 1); got {alpha!r}")
    return float(alpha)


def _label(name: str, index: tuple[int, ...]) -> str:
    return name + (str(list(index)) if index else "")


def _fail(header: str, lines: list[str], err_msg: str) -> None:
    message = "\n".join([header, *lines] + ([err_msg] if err_msg else []))
    raise AssertionError(message)


# --------------------------------------------------------------------------- exact vs MCMC


class McmcTest(NamedTuple):
    r"""Result of :func:`mcmc_z_test`; arrays are flat over every compared quantity.

    Parameters
    ----------
    names : tuple of str
        ``"var"`` or ``"var[i, j]"`` per mean, ``"sd(var)"`` per standard
        deviation, ``"q0.9(var)"`` per quantile.
    exact, estimate, mcse, ess : array
        The exact value, the MCMC estimate (mean, standard deviation or
        quantile), its Monte-Carlo standard error and its effective sample
        size (both from ArviZ, ``method="mean"``, ``"sd"`` or ``"quantile"``).
    z : array
        :math:`(\hat q - q) / \mathrm{MCSE}`.
    dof : array
        :math:`\nu = \mathrm{ESS}/3.5`, the Student-t degrees of freedom of each z.
    p_value : array
        Two-sided :math:`p = 2 P(t_\nu > |z|)` per quantity.
    threshold : array
        :math:`z^* = t_\nu^{-1}(1 - \alpha / (2m))` per quantity, for :math:`m` quantities.
    alpha : float
        The family-wise false-alarm rate.
    passed : bool
        Every :math:`p \ge \alpha/m`.
    """

    names: tuple[str, ...]
    exact: np.ndarray
    estimate: np.ndarray
    mcse: np.ndarray
    ess: np.ndarray
    z: np.ndarray
    dof: np.ndarray
    p_value: np.ndarray
    threshold: np.ndarray
    alpha: float
    passed: bool


def _sample_arrays(samples, sample_dims: tuple[str, str]) -> dict[str, np.ndarray]:
    """``{name: array [chain, draw, *shape]}`` from an array, a mapping, a Dataset or a DataTree."""
    if isinstance(samples, xr.DataTree):
        if "posterior" not in samples.children:
            raise ValueError("samples is a DataTree without a 'posterior' group")
        samples = samples["posterior"].to_dataset()
    if isinstance(samples, xr.Dataset):
        missing = [d for d in sample_dims if d not in samples.dims]
        if missing:
            raise ValueError(
                f"samples lacks the sample dims {missing}; it has {tuple(samples.dims)}"
            )
        return {str(k): v.transpose(*sample_dims, ...).values for k, v in samples.data_vars.items()}
    if isinstance(samples, Mapping):
        return {str(k): np.asarray(v) for k, v in samples.items()}
    return {"x": np.asarray(samples)}


def _exact_arrays(exact, names) -> dict[str, np.ndarray]:
    if isinstance(exact, xr.Dataset):
        exact = {k: v.values for k, v in exact.data_vars.items()}
    if isinstance(exact, Mapping):
        unknown = sorted(set(map(str, exact)) - set(names))
        if unknown:
            raise ValueError(
                f"exact names {unknown} are not in samples; samples has {sorted(names)}"
            )
        return {str(k): np.asarray(v, dtype=float) for k, v in exact.items()}
    if names != ["x"]:
        raise TypeError(
            "exact must be a mapping of variable names when samples holds several variables"
        )
    return {"x": np.asarray(exact, dtype=float)}


def _check_quantiles(quantiles) -> dict:
    if quantiles is None:
        return {}
    if not isinstance(quantiles, Mapping):
        raise TypeError("quantiles must map probabilities to exact quantiles, e.g. {0.9: {'mean': 1.28}}")
    for prob in quantiles:
        if isinstance(prob, bool) or not isinstance(prob, (int, float, np.floating)) or not 0 < prob < 1:
            raise ValueError(f"quantiles keys must be probabilities in (0, 1); got {prob!r}")
    return dict(quantiles)


def _estimates(draws: np.ndarray, statistic: str, prob):
    """MCMC estimate, ArviZ MCSE and ESS of one statistic, each of the sample shape."""
    method = {"mean": "mean", "sd": "sd"}.get(statistic, "quantile")
    if statistic == "mean":
        estimate = draws.mean(axis=(0, 1))
    elif statistic == "sd":
        estimate = draws.std(axis=(0, 1), ddof=1)
    else:
        estimate = np.quantile(draws.reshape(-1, *draws.shape[2:]), prob, axis=0)
    if statistic == "mean":
        # az.ess(draws, method="mean") bit for bit, for all quantities at once
        # (ArviZ loops over them in Python: 20,000 quantities 17-18 s against
        # 1.7-2.6 s here, back to back in one process).
        ess = ess_mean(draws).reshape(estimate.shape)
        # ArviZ's mean MCSE is sd / sqrt(ESS of the mean) with this very ESS
        # (arviz_stats.base.diagnostics._mcse_mean); az.mcse would compute the
        # ESS a second time (20,000 quantities: 16.1 s against 34.6 s, stop 30).
        mcse = draws.std(axis=(0, 1), ddof=1) / np.sqrt(ess)
    else:
        ess = np.asarray(az.ess(draws, method=method, prob=prob), dtype=float).reshape(estimate.shape)
        mcse = np.asarray(az.mcse(draws, method=method, prob=prob), dtype=float).reshape(estimate.shape)
    return estimate, mcse, ess


def mcmc_z_test(
    exact,
    samples,
    *,
    sd=None,
    quantiles=None,
    alpha: float = DEFAULT_ALPHA,
    sample_dims=("chain", "draw"),
) -> McmcTest:
    r"""z-test of MCMC means, sds and quantiles against exact values, with ArviZ's MCSE and a Student-t reference.

    For each compared scalar quantity :math:`q` (a mean, a standard deviation
    or a quantile of one variable) with exact value :math:`q_0`,

    .. math::

        z = \frac{\hat q - q_0}{\mathrm{MCSE}(\hat q)}, \qquad
        \text{pass iff } 2 P(t_\nu > |z|) \ge \frac{\alpha}{m}, \qquad
        \nu = \frac{\mathrm{ESS}}{3.5},

    with :math:`\hat q` the mean, standard deviation (``ddof=1``) or
    quantile of the draws, the MCSE and ESS of ``arviz.mcse`` and
    ``arviz.ess`` with the matching ``method`` (``"mean"``, ``"sd"``,
    ``"quantile"`` with ``prob``; autocorrelation-aware; the mean's ESS is
    ArviZ's computed for every quantity at once, bit for bit, by
    :func:`btlt_ppl.testing.ess.ess_mean`) and :math:`m` the
    number of quantities (Bonferroni: the family-wise false-alarm rate is at
    most :math:`\alpha`). The Student-t accounts for
    the noise of the estimated MCSE, which a normal reference ignores
    (:data:`MCSE_DOF_DIVISOR` records the measurement behind :math:`\nu`); the
    rate holds when the MCMC central limit theorem does, from an ESS of about
    100.

    Parameters
    ----------
    exact : float, array, mapping or None
        Exact means. With array ``samples``, a scalar or an array that
        broadcasts to the sample shape ``samples.shape[2:]``; with a mapping
        or Dataset of samples, a mapping ``{name: value}`` naming the
        variables to compare (the others are ignored). ``None`` compares no
        means.
    sd : same form as ``exact``, optional
        Exact posterior standard deviations.
    quantiles : mapping of float to the form of ``exact``, optional
        ``{prob: exact quantiles}``, e.g. ``{0.05: {"mean": -1.6}, 0.95: {"mean": 1.6}}``.
    samples : array, mapping, xarray.Dataset or xarray.DataTree
        Draws of shape ``[chain, draw, *shape]``: an array, ``{name: array}``
        (e.g. ``MCMC.get_samples(group_by_chain=True)``), a Dataset with the
        ``sample_dims``, or a DataTree whose ``posterior`` group is one
        (``arviz.from_numpyro``).
    alpha : float
        The family-wise false-alarm rate, in (0, 1).
    sample_dims : pair of str
        The chain and draw dimension names of a Dataset.

    Returns
    -------
    McmcTest

    Raises
    ------
    ValueError
        For ``alpha`` outside (0, 1), fewer than 4 draws, non-finite draws or
        exact values, a shape that does not broadcast, a quantity whose
        draws are constant (MCSE 0), a quantile probability outside (0, 1),
        or nothing to compare.
    TypeError
        When ``quantiles`` is not a mapping.
    """
    alpha = _check_alpha(alpha)
    arrays = _sample_arrays(samples, tuple(sample_dims))
    wanted = [("mean", None, exact), ("sd", None, sd)]
    wanted += [("quantile", prob, value) for prob, value in _check_quantiles(quantiles).items()]
    wanted = [(stat, prob, value) for stat, prob, value in wanted if value is not None]
    if not wanted:
        raise ValueError("give at least one of exact, sd and quantiles to compare")
    names, rows = [], []
    for statistic, prob, values in wanted:
        names_rows = _compare(arrays, _exact_arrays(values, list(arrays)), statistic, prob)
        names += names_rows[0]
        rows += names_rows[1]
    exact_v, estimate_v, mcse_v, ess_v = (np.array(col, dtype=float) for col in zip(*rows))
    z = (estimate_v - exact_v) / mcse_v
    dof = np.maximum(ess_v / MCSE_DOF_DIVISOR, 1.0)
    p_value = 2 * stats.t.sf(np.abs(z), dof)
    level = alpha / len(names)
    return McmcTest(
        tuple(names),
        exact_v,
        estimate_v,
        mcse_v,
        ess_v,
        z,
        dof,
        p_value,
        stats.t.isf(level / 2, dof),
        alpha,
        bool(np.all(p_value >= level)),
    )


def _compare(arrays, exact_arrays, statistic, prob):
    """Names and ``(exact, estimate, mcse, ess)`` rows of one statistic of every named variable."""
    names, rows = [], []
    for name, value in exact_arrays.items():
        draws = arrays[name]
        if draws.ndim < 2 or draws.shape[1] < _MIN_DRAWS:
            raise ValueError(
                f"samples[{name!r}] must have shape [chain, draw, ...] with at least {_MIN_DRAWS} draws; "
                f"got shape {draws.shape}"
            )
        if not np.all(np.isfinite(draws)) or not np.all(np.isfinite(value)):
            raise ValueError(f"samples[{name!r}] and exact[{name!r}] must be finite")
        try:
            value = np.broadcast_to(value, draws.shape[2:])
        except ValueError:
            raise ValueError(
                f"exact[{name!r}] of shape {value.shape} does not broadcast to the sample shape "
                f"{draws.shape[2:]}"
            ) from None
        estimate, mcse, ess = _estimates(draws, statistic, prob)
        for index in np.ndindex(value.shape):
            label = _label(name, index)
            if statistic == "sd":
                label = f"sd({label})"
            elif statistic == "quantile":
                label = f"q{prob:g}({label})"
            if not mcse[index] > 0:
                raise ValueError(
                    f"samples of {label} are constant: the MCSE is 0 and no z-test exists"
                )
            names.append(label)
            rows.append((value[index], estimate[index], mcse[index], ess[index]))
    return names, rows


def _kind(name: str) -> str:
    """``"sd"``, ``"quantile"`` or ``"mean"``: which estimate a quantity name of :func:`mcmc_z_test` holds."""
    if name.startswith("sd("):
        return "sd"
    return "quantile" if name.startswith("q") and "(" in name and name[1:2].isdigit() else "mean"


def assert_matches_mcmc(
    exact,
    samples,
    *,
    sd=None,
    quantiles=None,
    alpha: float = DEFAULT_ALPHA,
    sample_dims=("chain", "draw"),
    err_msg: str = "",
) -> McmcTest:
    r"""Assert that MCMC means, sds and quantiles agree with exact values within their Monte-Carlo error.

    The test of :func:`mcmc_z_test` (see there for the arguments and the
    formula): fails with probability at most ``alpha`` when the sampler is
    correct. ``err_msg`` is appended to the failure message.

    Returns
    -------
    McmcTest
        When the assertion holds.

    Raises
    ------
    AssertionError
        Listing, for every quantity with :math:`|z| > z^*`, the exact value,
        the MCMC estimate, the difference, and the difference in MCSE units.

    Examples
    --------
    >>> import numpy as np
    >>> draws = np.random.default_rng(0).normal(1.0, 2.0, size=(2, 1000))
    >>> assert_matches_mcmc(1.0, draws).passed
    True
    """
    result = mcmc_z_test(exact, samples, sd=sd, quantiles=quantiles, alpha=alpha, sample_dims=sample_dims)
    if not result.passed:
        level = result.alpha / len(result.names)
        bad = np.flatnonzero(result.p_value < level)
        lines = [
            f"  {result.names[i]}: expected {result.exact[i]:.6g}, MCMC {_kind(result.names[i])} {result.estimate[i]:.6g}, "
            f"off by {result.estimate[i] - result.exact[i]:+.3g} = {result.z[i]:+.2f} MCSE "
            f"(|z| > {result.threshold[i]:.2f}; MCSE {result.mcse[i]:.3g}, ESS {result.ess[i]:.0f}, "
            f"p = {result.p_value[i]:.2g})"
            for i in bad
        ]
        _fail(
            f"MCMC estimates do not match the exact values: {bad.size} of {len(result.names)} quantities "
            f"have p < {level:.2g} (family-wise false-alarm rate {result.alpha:g}, Bonferroni)",
            lines,
            err_msg,
        )
    return result


# --------------------------------------------------------------------------- SBC ranks


class SbcTest(NamedTuple):
    r"""Result of :func:`sbc_uniformity_test`; arrays are over the flat parameters.

    Parameters
    ----------
    names : tuple of str
        ``"x"``, ``"x[i]"`` or the mapping's keys, per parameter.
    counts : array
        ``[num_params, num_bins]`` rank counts per bin.
    expected : array
        ``[num_bins]`` expected counts under uniform ranks.
    statistic, pvalue : array
        Pearson's :math:`X^2` and its Monte Carlo p-value per parameter.
    level : float
        Per-parameter level :math:`\alpha / m`.
    alpha : float
        The family-wise false-alarm rate.
    passed : bool
        Every p-value :math:`\ge \alpha / m`.
    """

    names: tuple[str, ...]
    counts: np.ndarray
    expected: np.ndarray
    statistic: np.ndarray
    pvalue: np.ndarray
    level: float
    alpha: float
    passed: bool


def _check_int(name: str, value, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}; got {value!r}")
    return int(value)


def _simuk_ranks(ranks) -> dict[str, np.ndarray]:
    """``{name: [num_sims, ...]}`` from simuk's ``SBC.simulations`` (group ``prior_sbc`` or ``posterior_sbc``)."""
    if isinstance(ranks, xr.DataTree):
        groups = [g for g in ("prior_sbc", "posterior_sbc") if g in ranks.children]
        if not groups:
            raise ValueError("ranks is a DataTree without a 'prior_sbc' or 'posterior_sbc' group (simuk's output)")
        ranks = ranks[groups[0]].to_dataset()
    sample = [d for d in ("chain", "draw") if d in ranks.dims]
    out = {}
    for name, value in ranks.data_vars.items():
        value = value.stack(simulation=sample).transpose("simulation", ...) if sample else value
        out[str(name)] = value.values
    return out


def _rank_arrays(ranks) -> tuple[list[str], np.ndarray]:
    """Names and a ``[num_sims, num_params]`` integer array from an array, a mapping or simuk's output."""
    if isinstance(ranks, (xr.DataTree, xr.Dataset)):
        ranks = _simuk_ranks(ranks)
    if isinstance(ranks, Mapping):
        columns = {str(k): np.asarray(v) for k, v in ranks.items()}
        shapes = {np.shape(v)[0] if np.ndim(v) else None for v in columns.values()}
        if len(shapes) != 1 or None in shapes:
            raise ValueError("ranks must map names to arrays of one common leading length num_sims")
        names, blocks = [], []
        for name, value in columns.items():
            flat = value.reshape(value.shape[0], -1)
            names += (
                [name]
                if value.ndim == 1
                else [_label(name, i) for i in np.ndindex(value.shape[1:])]
            )
            blocks.append(flat)
        return names, np.concatenate(blocks, axis=1)
    ranks = np.asarray(ranks)
    if ranks.ndim == 0:
        raise ValueError("ranks must have shape [num_sims, ...]; got a scalar")
    names = ["x"] if ranks.ndim == 1 else [_label("x", i) for i in np.ndindex(ranks.shape[1:])]
    return names, ranks.reshape(ranks.shape[0], -1)


#: Seed of the Monte Carlo reference of :func:`sbc_uniformity_test`: every
#: call with the same sizes compares with the same null tables.
_REFERENCE_SEED = 20180412


@lru_cache(maxsize=32)
def _null_statistics(num_sims: int, bin_sizes: tuple[int, ...]) -> np.ndarray:
    """Sorted Pearson :math:`X^2` of multinomial null tables with these sizes (cached)."""
    probs = np.asarray(bin_sizes, dtype=float) / sum(bin_sizes)
    expected = num_sims * probs
    size = max(_MIN_REFERENCE, _REFERENCE_WORK // len(bin_sizes))
    rng = np.random.default_rng(_REFERENCE_SEED)
    chunk = max(1, 2_000_000 // len(bin_sizes))
    parts = []
    for start in range(0, size, chunk):
        counts = rng.multinomial(num_sims, probs, size=min(chunk, size - start))
        parts.append(np.sum((counts - expected) ** 2 / expected, axis=1))
    return np.sort(np.concatenate(parts))


def _monte_carlo_pvalue(statistic: np.ndarray, counts: np.ndarray, reference: np.ndarray) -> np.ndarray:
    r"""Randomised Monte Carlo p-values :math:`(G + U(E + 1))/(K + 1)` of each statistic.

    :math:`G` and :math:`E` count the :math:`K` reference statistics above and
    equal to (within rounding) the observed one; :math:`U \sim U(0, 1)` comes
    from a generator seeded by the observed counts, so one input always gets
    one answer, and ties of the discrete :math:`X^2` are split at random, which
    makes the p-value exactly uniform under the null.
    """
    tol = 1e-9 * (1 + np.abs(statistic))
    below_or_equal = np.searchsorted(reference, statistic + tol, side="right")
    below = np.searchsorted(reference, statistic - tol, side="left")
    greater, equal = reference.size - below_or_equal, below_or_equal - below
    digest = hashlib.sha256(np.ascontiguousarray(counts, dtype=np.int64).tobytes()).digest()
    u = np.random.default_rng(int.from_bytes(digest[:8], "little")).uniform(size=statistic.shape)
    return (greater + u * (equal + 1)) / (reference.size + 1)


def sbc_uniformity_test(
    ranks, num_draws: int, *, num_bins: int | None = None, alpha: float = DEFAULT_ALPHA
) -> SbcTest:
    r"""Chi-square test that simulation-based calibration ranks are uniform (Talts et al. 2018).

    With :math:`L` = ``num_draws`` posterior draws per simulation, a calibrated
    posterior makes the rank :math:`r \in \{0, \dots, L\}` of the true value
    uniform. Rank values are grouped into :math:`B` contiguous bins, bin
    :math:`b` holding the :math:`L_b` values with :math:`\lfloor rB/(L+1)
    \rfloor = b`, so that its probability :math:`L_b/(L+1)` is exact even when
    :math:`B` does not divide :math:`L + 1`. Per parameter, with :math:`N`
    simulations and counts :math:`c_b`,

    .. math::

        X^2 = \sum_b \frac{(c_b - N p_b)^2}{N p_b}, \qquad p_b = \frac{L_b}{L + 1},

    and the parameter fails when its p-value is below :math:`\alpha/m` for
    :math:`m` parameters (Bonferroni). The p-value is a Monte Carlo one
    against :math:`K \ge 2\times10^5` multinomial :math:`(N, p)` null tables,
    drawn once per (N, bins) from a fixed seed and cached, with ties split at
    random (:func:`_monte_carlo_pvalue`). The :math:`\chi^2_{B-1}` law it
    replaces is only asymptotic: with 10 expected counts per bin it fails 5 to
    15 % too often at :math:`10^{-3}`, and with 2 bins it is off by a factor 3
    either way. The reference's own sampling error moves the false-alarm rate
    by about :math:`1/\sqrt{\alpha K/m}` relative (3 % at :math:`10^{-3}` with
    :math:`10^6` tables).

    Parameters
    ----------
    ranks : array of int, mapping, xarray.Dataset or xarray.DataTree
        ``[num_sims, *param_shape]`` ranks in ``[0, num_draws]``, a mapping
        ``{name: [num_sims, ...]}``, or simuk's ``SBC.simulations`` (a
        DataTree whose ``prior_sbc`` or ``posterior_sbc`` group holds ranks
        over ``chain`` and ``draw``, both stacked into the simulations).
    num_draws : int
        :math:`L \ge 1`, the posterior draws per simulation.
    num_bins : int, optional
        :math:`B \in [2, L + 1]`; default :math:`\min(L + 1, \max(2, \lfloor N/10 \rfloor))`.
    alpha : float
        The family-wise false-alarm rate, in (0, 1).

    Returns
    -------
    SbcTest

    Raises
    ------
    ValueError
        For ranks that are not integers in ``[0, num_draws]``, fewer than 2
        simulations, a bad ``num_draws``, ``num_bins`` or ``alpha``.
    """
    alpha = _check_alpha(alpha)
    num_draws = _check_int("num_draws", num_draws, 1)
    names, flat = _rank_arrays(ranks)
    num_sims = flat.shape[0]
    if num_sims < 2:
        raise ValueError(f"ranks must hold at least 2 simulations; got {num_sims}")
    if not (np.issubdtype(flat.dtype, np.integer) or np.all(flat == np.round(flat))):
        raise ValueError("ranks must be integers (counts of posterior draws below the truth)")
    if flat.min() < 0 or flat.max() > num_draws:
        raise ValueError(
            f"ranks must lie in [0, num_draws={num_draws}]; got values in [{flat.min()}, {flat.max()}]"
        )
    if num_bins is None:
        num_bins = min(num_draws + 1, max(2, num_sims // 10))
    num_bins = _check_int("num_bins", num_bins, 2)
    if num_bins > num_draws + 1:
        raise ValueError(
            f"num_bins must lie in [2, num_draws + 1 = {num_draws + 1}]; got {num_bins}"
        )
    bin_of_value = np.arange(num_draws + 1) * num_bins // (num_draws + 1)
    probs = np.bincount(bin_of_value, minlength=num_bins) / (num_draws + 1)
    bins = bin_of_value[flat.astype(np.int64)]
    counts = np.stack([np.bincount(bins[:, j], minlength=num_bins) for j in range(flat.shape[1])])
    expected = num_sims * probs
    statistic = np.sum((counts - expected) ** 2 / expected, axis=1)
    bin_sizes = tuple(int(n) for n in np.bincount(bin_of_value, minlength=num_bins))
    pvalue = _monte_carlo_pvalue(statistic, counts, _null_statistics(num_sims, bin_sizes))
    level = alpha / len(names)
    return SbcTest(
        tuple(names),
        counts,
        expected,
        statistic,
        pvalue,
        level,
        alpha,
        bool(np.all(pvalue >= level)),
    )


def assert_sbc_uniform(
    ranks,
    num_draws: int,
    *,
    num_bins: int | None = None,
    alpha: float = DEFAULT_ALPHA,
    err_msg: str = "",
) -> SbcTest:
    r"""Assert that SBC ranks are uniform: the posterior is calibrated.

    The chi-square test of :func:`sbc_uniformity_test` (see there for the
    arguments and the formula), failing with probability about ``alpha`` on a
    calibrated posterior.

    Returns
    -------
    SbcTest
        When the assertion holds.

    Raises
    ------
    AssertionError
        Listing, for every failing parameter, :math:`X^2` against its degrees
        of freedom, the p-value against the level, and the bin most over- and
        most under-filled (expected versus seen counts).
    """
    result = sbc_uniformity_test(ranks, num_draws, num_bins=num_bins, alpha=alpha)
    if not result.passed:
        bad = np.flatnonzero(result.pvalue < result.level)
        num_bins = result.expected.size
        edges = np.searchsorted(
            np.arange(num_draws + 1) * num_bins // (num_draws + 1), np.arange(num_bins + 1)
        )
        lines = []
        for j in bad:
            excess = result.counts[j] - result.expected
            hi, lo = int(np.argmax(excess)), int(np.argmin(excess))
            lines.append(
                f"  {result.names[j]}: X^2 = {result.statistic[j]:.1f} on {num_bins - 1} dof "
                f"(p = {result.pvalue[j]:.2g} < {result.level:.2g}); ranks [{edges[hi]}, {edges[hi + 1] - 1}]: "
                f"expected {result.expected[hi]:.1f}, seen {result.counts[j, hi]} ({excess[hi]:+.1f}); "
                f"ranks [{edges[lo]}, {edges[lo + 1] - 1}]: expected {result.expected[lo]:.1f}, "
                f"seen {result.counts[j, lo]} ({excess[lo]:+.1f})"
            )
        _fail(
            f"SBC ranks are not uniform for {bad.size} of {len(result.names)} parameters "
            f"(family-wise false-alarm rate {result.alpha:g}, Bonferroni)",
            lines,
            err_msg,
        )
    return result


# --------------------------------------------------------------------------- interval coverage


class CoverageTest(NamedTuple):
    r"""Result of :func:`coverage_test`.

    Parameters
    ----------
    num_covered, num_total : int
        :math:`k` intervals that hold their truth, of :math:`n`.
    level : float
        The nominal coverage :math:`\gamma`.
    pvalue : float
        Two-sided exact binomial p-value of :math:`k` under :math:`\mathrm{Bin}(n, \gamma)`.
    accept_low, accept_high : int
        The acceptance region :math:`[k_-, k_+]`: the counts with p-value :math:`\ge \alpha`.
    false_alarm_rate : float
        The exact size :math:`P(k \notin [k_-, k_+])`, at most ``alpha``
        (the binomial's discreteness makes it smaller).
    alpha : float
        The declared false-alarm rate.
    passed : bool
        :math:`k_- \le k \le k_+`.
    """

    num_covered: int
    num_total: int
    level: float
    pvalue: float
    accept_low: int
    accept_high: int
    false_alarm_rate: float
    alpha: float
    passed: bool


def _binomial_pvalues(num_total: int, level: float) -> np.ndarray:
    r"""Two-sided exact p-values of every count :math:`0..n`: the mass of counts no likelier than it.

    This is the "minlike" rule of :func:`scipy.stats.binomtest`, for all counts
    at once; the relative tolerance ``1 + 1e-7`` is scipy's, which keeps
    counts of equal probability (up to rounding) on the same side.
    """
    pmf = stats.binom.pmf(np.arange(num_total + 1), num_total, level)
    order = np.argsort(pmf)
    cumulative = np.cumsum(pmf[order])
    # For each count, the mass of all counts with pmf <= its pmf (ties included).
    below = np.searchsorted(pmf[order], pmf * (1 + 1e-7), side="right")
    return np.minimum(1.0, cumulative[below - 1])


def coverage_test(intervals, truths, level: float, *, alpha: float = DEFAULT_ALPHA) -> CoverageTest:
    r"""Exact two-sided binomial test that intervals cover their truths at the rate ``level``.

    Calibrated :math:`\gamma`-intervals of independent cases each hold their
    true value with probability :math:`\gamma`, so the number covered is
    :math:`k \sim \mathrm{Bin}(n, \gamma)`. The acceptance region is the set
    of counts whose two-sided p-value (the probability of a count no likelier
    than it, as in :func:`scipy.stats.binomtest`) is at least :math:`\alpha`;
    it is an interval :math:`[k_-, k_+]` and its exact size, reported as
    ``false_alarm_rate``, is at most :math:`\alpha`. Under- and over-coverage
    both fail.

    Parameters
    ----------
    intervals : array
        ``[..., 2]`` lower and upper bounds (closed intervals).
    truths : array
        ``[...]`` true values; cases are every entry.
    level : float
        The nominal coverage :math:`\gamma \in (0, 1)`.
    alpha : float
        The false-alarm rate, in (0, 1).

    Returns
    -------
    CoverageTest

    Raises
    ------
    ValueError
        For shapes that disagree, no cases, non-finite or reversed bounds, NaN
        truths, or ``level`` or ``alpha`` outside (0, 1).
    """
    alpha = _check_alpha(alpha)
    if (
        isinstance(level, bool)
        or not isinstance(level, (int, float, np.floating))
        or not 0 < level < 1
    ):
        raise ValueError(f"level must be a coverage probability in (0, 1); got {level!r}")
    intervals, truths = np.asarray(intervals, dtype=float), np.asarray(truths, dtype=float)
    if intervals.shape != truths.shape + (2,):
        raise ValueError(
            f"intervals must have shape truths.shape + (2,) = {truths.shape + (2,)}; got {intervals.shape}"
        )
    if truths.size == 0:
        raise ValueError("truths must hold at least one case")
    lower, upper = intervals[..., 0], intervals[..., 1]
    if np.isnan(intervals).any() or np.isnan(truths).any():
        raise ValueError("intervals and truths must not hold NaN")
    if np.any(lower > upper):
        raise ValueError("intervals must have lower <= upper in every case")
    num_covered = int(np.sum((lower <= truths) & (truths <= upper)))
    num_total = int(truths.size)
    pvalues = _binomial_pvalues(num_total, float(level))
    accepted = np.flatnonzero(pvalues >= alpha)
    pmf = stats.binom.pmf(np.arange(num_total + 1), num_total, level)
    return CoverageTest(
        num_covered=num_covered,
        num_total=num_total,
        level=float(level),
        pvalue=float(pvalues[num_covered]),
        accept_low=int(accepted[0]),
        accept_high=int(accepted[-1]),
        false_alarm_rate=float(1.0 - pmf[accepted].sum()),
        alpha=alpha,
        passed=bool(pvalues[num_covered] >= alpha),
    )


def assert_coverage(
    intervals, truths, level: float, *, alpha: float = DEFAULT_ALPHA, err_msg: str = ""
) -> CoverageTest:
    r"""Assert that ``level`` intervals cover their truths as often as they claim.

    The exact binomial test of :func:`coverage_test` (see there for the
    arguments and the formula); its false-alarm rate on calibrated intervals is
    at most ``alpha``.

    Returns
    -------
    CoverageTest
        When the assertion holds.

    Raises
    ------
    AssertionError
        Stating the expected number covered :math:`n\gamma` with its
        acceptance range, the number seen, the difference, and the p-value.

    Examples
    --------
    >>> import numpy as np
    >>> truths = np.random.default_rng(0).normal(size=1000)
    >>> intervals = np.stack([np.full(1000, -1.96), np.full(1000, 1.96)], axis=-1)
    >>> assert_coverage(intervals, truths, 0.95).passed
    True
    """
    result = coverage_test(intervals, truths, level, alpha=alpha)
    if not result.passed:
        n, k = result.num_total, result.num_covered
        _fail(
            f"Intervals of level {result.level:g} {'under' if k < n * result.level else 'over'}-cover: "
            f"expected {n * result.level:.1f} of {n} covered (accepted [{result.accept_low}, "
            f"{result.accept_high}]), seen {k} ({k / n:.4f}), off by {k - n * result.level:+.1f} "
            f"(two-sided binomial p = {result.pvalue:.2g} < alpha = {result.alpha:g})",
            [],
            err_msg,
        )
    return result
