"""The information gain I(T; R) against Monte Carlo and adaptive quadrature (scipy), never its own terms."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, stats
from scipy.special import gammaln, logsumexp

from btlt_ppl.inference.information import (
    RewardLaws,
    all_key_gains,
    gains_at,
    key_divergences,
    key_gains,
    kl_divergence,
    mutual_information,
    predictive_laws,
    transition_information_gain,
)
from btlt_ppl.inference.normal_gamma import NormalGamma

#: Goal-like laws of four tasks: two close, one far, one narrow (a deterministic key's predictive).
LOC = np.array([1.0, 1.3, 4.0, 0.0])
SCALE = np.array([0.5, 0.7, 1.0, 0.01])
ALPHA = np.array([3.0, 5.0, 20.0, 30.0])
PROBS = np.array([0.4, 0.3, 0.2, 0.1])


def laws(loc=LOC, scale=SCALE, alpha=ALPHA):
    return RewardLaws(jnp.asarray(loc), jnp.asarray(scale), jnp.asarray(alpha))


def scipy_laws(loc=LOC, scale=SCALE, alpha=ALPHA):
    return [stats.t(2 * a, loc=m, scale=s) for m, s, a in zip(loc, scale, alpha)]


def quad_mutual_information(loc, scale, alpha, probs):
    """I = sum_i pi_i KL(f_i || f_bar) by scipy.integrate.quad, breakpoints at every law's centre."""
    nu = 2 * np.asarray(alpha, float)
    log_norm = gammaln((nu + 1) / 2) - gammaln(nu / 2) - 0.5 * np.log(nu * np.pi) - np.log(scale)

    def log_pdf(r):
        z = (r - loc) / scale
        return log_norm - (nu + 1) / 2 * np.log1p(z * z / nu)

    total = 0.0
    for i, d in enumerate(scipy_laws(loc, scale, alpha)):
        if probs[i] == 0:
            continue
        lo, hi = d.ppf(1e-12), d.ppf(1 - 1e-12)
        points = sorted({float(x) for x in loc if lo < x < hi})

        def integrand(r, i=i):
            lf = log_pdf(r)
            return np.exp(lf[i]) * (lf[i] - logsumexp(lf, b=probs))

        value, _ = integrate.quad(integrand, lo, hi, points=points or None, limit=500, epsabs=1e-12, epsrel=1e-10)
        total += probs[i] * value
    return total


def test_gain_matches_monte_carlo():
    # Simulate T from the posterior and R from T's law; I = E[log f_T(R) - log f_bar(R)].
    rng = np.random.default_rng(0)
    num = 200_000
    dists = scipy_laws()
    task = rng.choice(len(PROBS), size=num, p=PROBS)
    r = np.empty(num)
    for i, d in enumerate(dists):
        r[task == i] = d.rvs(size=np.sum(task == i), random_state=rng)
    log_f = np.stack([d.logpdf(r) for d in dists])
    log_mix = np.log(np.sum(PROBS[:, None] * np.exp(log_f), axis=0))
    terms = log_f[task, np.arange(num)] - log_mix
    estimate, se = terms.mean(), terms.std(ddof=1) / np.sqrt(num)
    gain = float(mutual_information(laws(), jnp.asarray(PROBS)))
    # 4 MC standard errors: a false alarm below 1e-4.
    assert abs(gain - estimate) < 4 * se
    # A planted bug, the posterior ignored (uniform weights), is far outside the bound.
    wrong = float(mutual_information(laws(), jnp.full(4, 0.25)))
    assert abs(wrong - estimate) > 4 * se


@pytest.mark.parametrize(
    "case",
    [
        (LOC, SCALE, ALPHA, PROBS),
        (np.array([0.0, 0.2, -0.1]), np.array([1.0, 1.1, 0.9]), np.array([2.0, 30.0, 5000.0]), np.array([0.2, 0.5, 0.3])),
        (np.array([0.0, 0.0]), np.array([1.0, 0.01]), np.array([5000.0, 5000.0]), np.array([0.5, 0.5])),
    ],
)
def test_gain_matches_adaptive_quadrature(case):
    loc, scale, alpha, probs = case
    reference = quad_mutual_information(loc, scale, alpha, probs)
    gain = float(mutual_information(laws(loc, scale, alpha), jnp.asarray(probs)))
    # Measured errors of the default 16 x 3 rule: 1.2e-4 nats beside a 6-df law, at most 3e-6 otherwise
    # (README); the 32 x 8 rule converges to 2e-6. The bounds are twice the measured errors.
    assert gain == pytest.approx(reference, abs=2.5e-4)
    fine = float(mutual_information(laws(loc, scale, alpha), jnp.asarray(probs), num_hermite=32, num_mixing=8))
    assert fine == pytest.approx(reference, abs=4e-6)
    coarse = float(mutual_information(laws(loc, scale, alpha), jnp.asarray(probs), num_hermite=2, num_mixing=1))
    assert abs(coarse - reference) > 4e-6


def test_tasks_that_agree_give_zero_and_disjoint_tasks_give_the_entropy():
    same = laws(np.full(3, 2.0), np.full(3, 0.3), np.full(3, 40.0))
    probs = jnp.asarray([0.5, 0.3, 0.2])
    assert float(mutual_information(same, probs)) == pytest.approx(0.0, abs=1e-12)
    apart = laws(np.array([0.0, 100.0, 200.0]), np.full(3, 0.3), np.full(3, 40.0))
    entropy = float(stats.entropy(np.asarray(probs)))
    assert float(mutual_information(apart, probs)) == pytest.approx(entropy, abs=1e-9)


def test_transition_gain_is_the_outcome_weighted_gain_by_monte_carlo():
    # Outcome K ~ p (task-free), then T ~ pi, then R from task T's law at K: I(T; K, R) by simulation.
    rng = np.random.default_rng(1)
    loc = np.array([[1.0, 3.0, 5.0], [-3.0, -3.0, -2.0]])  # [outcome, task]
    scale = np.array([[0.5, 0.5, 0.5], [0.3, 0.3, 0.4]])
    alpha = np.full((2, 3), 10.0)
    p_out = np.array([0.7, 0.3])
    probs = np.array([0.5, 0.25, 0.25])
    num = 200_000
    k = rng.choice(2, size=num, p=p_out)
    task = rng.choice(3, size=num, p=probs)
    r = stats.t.rvs(2 * alpha[k, task], loc=loc[k, task], scale=scale[k, task], random_state=rng)
    log_f = stats.t.logpdf(r[:, None], 2 * alpha[k], loc=loc[k], scale=scale[k])  # [num, task]
    terms = log_f[np.arange(num), task] - np.log(np.exp(log_f) @ probs)
    estimate, se = terms.mean(), terms.std(ddof=1) / np.sqrt(num)
    per_key = mutual_information(laws(loc, scale, alpha), jnp.asarray(probs))
    gain = float(transition_information_gain(per_key, jnp.asarray(p_out)))
    assert abs(gain - estimate) < 4 * se  # 4 MC standard errors
    unweighted = float(jnp.sum(per_key))
    assert abs(unweighted - estimate) > 4 * se


def test_predictive_laws_are_the_normal_gamma_predictive():
    ng = NormalGamma(jnp.array([[0.5, 1.0]]), jnp.array([[3.0, 10.0]]), jnp.array([[4.0, 6.0]]), jnp.array([[2.0, 1.0]]))
    out = predictive_laws(ng)
    # SPEC section 2: t with 2 alpha df, loc theta, scale sqrt(beta (tau + 1) / (alpha tau)).
    np.testing.assert_allclose(out.scale[:, 0], np.sqrt(np.array([2.0, 1.0]) * np.array([4.0, 11.0]) / (np.array([4.0, 6.0]) * np.array([3.0, 10.0]))))
    assert out.loc.shape == (2, 1)


def test_kl_divergence_matches_quadrature():
    # Goal-like laws of 40 and 60 degrees of freedom; the rule's relative error there is below 1e-4.
    alpha = np.array([20.0, 30.0, 20.0, 30.0])
    d = scipy_laws(alpha=alpha)
    kl = np.asarray(kl_divergence(laws(alpha=alpha)))
    value, _ = integrate.quad(lambda r: d[0].pdf(r) * (d[0].logpdf(r) - d[1].logpdf(r)), -np.inf, np.inf)
    assert kl[0, 1] == pytest.approx(value, rel=1e-4)
    np.testing.assert_array_equal(np.diag(kl), 0.0)


def test_key_gains_drop_only_keys_that_cannot_inform():
    loc = np.array([[0.0, 0.0, 0.0], [0.0, 2.0, 4.0], [1.0, 1.0, 1.001]])
    flat = laws(loc, np.full((3, 3), 0.5), np.full((3, 3), 10.0))
    weight = np.array([1.0, 1.0, 1e-3])
    gains = key_gains(flat, weight, tolerance=1e-4)
    np.testing.assert_array_equal(np.asarray(gains.kept), [1])
    probs = jnp.asarray([0.2, 0.3, 0.5])
    full = np.asarray(mutual_information(flat, probs))
    np.testing.assert_allclose(np.asarray(all_key_gains(gains, probs)), [0.0, full[1], 0.0])
    np.testing.assert_allclose(np.asarray(gains_at(gains, probs, jnp.array([2, 1]))), [0.0, full[1]])
    # The dropped keys' weighted gain is below the tolerance for this posterior as for every other.
    assert np.all(weight[[0, 2]] * full[[0, 2]] <= 1e-4)
    np.testing.assert_allclose(np.asarray(key_divergences(flat, batch_size=2)), np.asarray(kl_divergence(flat)))


def test_bad_input_is_rejected_before_tracing():
    with pytest.raises(ValueError, match="alpha"):
        mutual_information(laws(alpha=np.array([1.0, 2.0, 2.0, 2.0])), jnp.asarray(PROBS))
    with pytest.raises(ValueError, match="probs"):
        mutual_information(laws(), jnp.asarray([0.5, 0.5, 0.5, 0.5]))
    with pytest.raises(ValueError, match="num_hermite"):
        mutual_information(laws(), jnp.asarray(PROBS), num_hermite=0)
    with pytest.raises(ValueError, match="tolerance"):
        key_gains(laws(LOC[None], SCALE[None], ALPHA[None]), np.ones(1), tolerance=0.0)
    with pytest.raises(ValueError, match="weight"):
        key_gains(laws(LOC[None], SCALE[None], ALPHA[None]), np.full(1, 2.0))
    with pytest.raises(TypeError, match="RewardLaws"):
        mutual_information((LOC, SCALE, ALPHA), jnp.asarray(PROBS))
