# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 1. The normal-gamma reward model
#
# BTLT keeps, for every task and every state-action pair, a belief about the
# reward of that pair: its unknown mean $M$ and its unknown precision
# $\lambda = 1/S^2$. The belief is a **normal-gamma** law,
#
# $$
# \lambda \sim \mathrm{Gamma}(\alpha, \mathrm{rate}=\beta), \qquad
# M \mid \lambda \sim \mathcal N\!\left(\theta, \tfrac{1}{\tau\lambda}\right), \qquad
# r_j \mid M, \lambda \sim \mathcal N\!\left(M, \tfrac{1}{\lambda}\right).
# $$
#
# In this notebook we (1) derive its conjugate update, (2) check the closed form
# against a general-purpose sampler (NUTS), and (3) check that the posterior is
# *calibrated* with simulation-based calibration (SBC).

# %% [markdown]
# ## Sizes
#
# The sizes below are small so that the notebook runs in well under two
# minutes. **Increase them for real runs**: the checks become sharper (smaller
# Monte-Carlo error, more SBC simulations), and a subtle error that hides in
# the noise at these sizes will show. The tests of this repository run the
# notebook with `BTLT_NOTEBOOK_SMALL=1`, which shrinks them further.

# %%
import os

SMALL = os.environ.get("BTLT_NOTEBOOK_SMALL") == "1"
NUM_REWARDS = 30  # rewards of the one pair we learn
NUM_WARMUP = 300 if SMALL else 1000  # NUTS warm-up steps per chain
NUM_SAMPLES = 500 if SMALL else 2000  # NUTS draws per chain
NUM_SBC_SIMS = 500 if SMALL else 2000  # SBC replications (increase for real runs: 10_000)
NUM_SBC_DRAWS = 49  # posterior draws per SBC replication: ranks take 50 values
NUM_SBC_REWARDS = 10  # rewards per SBC replication: few, so that the prior matters

# %%
import jax
import matplotlib.pyplot as plt
import numpy as np
from btlt_ppl.models.normal_gamma import sample_nuts
from scipy import stats

from btlt_ppl.inference.normal_gamma import (
    NormalGamma,
    add_reward,
    empty_stats,
    variance_mean,
    mean_marginal,
    posterior,
    precision_mean,
    reward_stats,
)
from btlt_ppl.testing import assert_coverage, assert_matches_mcmc, assert_sbc_uniform

# Notebooks are entry points: they choose the precision (the library respects it).
jax.config.update("jax_enable_x64", True)

# %% [markdown]
# ## Deriving the update
#
# Write $n$ rewards through their sufficient statistics: the count $n$, the
# mean $\bar r$ and $m_2 = \sum_j (r_j - \bar r)^2$. Since
# $\sum_j (r_j - M)^2 = m_2 + n(\bar r - M)^2$, the likelihood is
#
# $$
# p(r \mid M, \lambda) \propto \lambda^{n/2}
# \exp\!\Big(-\tfrac{\lambda}{2}\big[m_2 + n(\bar r - M)^2\big]\Big).
# $$
#
# Multiply by the prior density
# $\lambda^{\alpha - 1} e^{-\beta\lambda} \cdot \lambda^{1/2} e^{-\tau\lambda (M - \theta)^2/2}$
# and *complete the square in $M$*:
#
# $$
# \tau (M - \theta)^2 + n (M - \bar r)^2
# = (\tau + n)\Big(M - \tfrac{\tau\theta + n\bar r}{\tau + n}\Big)^2
# + \tfrac{\tau n}{\tau + n} (\bar r - \theta)^2 .
# $$
#
# The posterior has the prior's form again (that is what *conjugate* means),
# with (DeGroot 1970, section 9.6)
#
# $$
# \theta' = \frac{\tau\theta + n\bar r}{\tau + n}, \quad
# \tau' = \tau + n, \quad
# \alpha' = \alpha + \frac n2, \quad
# \beta' = \beta + \frac{m_2}{2} + \frac{\tau n (\bar r - \theta)^2}{2(\tau + n)} .
# $$
#
# Read it as: $\tau$ counts pseudo-observations of the mean, $\theta'$ is a
# weighted average of prior guess and data, and $\beta'$ grows with the spread
# of the data *and* with the disagreement between data and prior (the last
# term). Forgetting the $\tfrac12$ in $\alpha'$ (counting each reward as a
# whole degree of freedom) is a classic bug; we plant it below and watch the
# checks catch it.

# %%
rng = np.random.default_rng(0)
rewards = rng.normal(1.0, 2.0, size=NUM_REWARDS)
prior = NormalGamma(theta=5.0, tau=1.0, alpha=2.0, beta=1.0)
post = posterior(prior, reward_stats(rewards))
print(post)

# %% [markdown]
# The statistics can also be accumulated one reward at a time (Welford's
# recursion), which is what an agent does as it acts. Both routes give the same
# posterior up to rounding error, in any order:

# %%
stats_seq = empty_stats()
for r in rng.permutation(rewards):
    stats_seq = add_reward(stats_seq, r)
print(np.max(np.abs(np.array(posterior(prior, stats_seq)) - np.array(post))))

# %% [markdown]
# ## Checking the closed form against NUTS
#
# `btlt_ppl.models.normal_gamma` writes the same model as a NumPyro program.
# NUTS knows nothing about conjugacy; if its draws agree with our formulas
# within Monte-Carlo error, the formulas are right. "Within Monte-Carlo error"
# is made precise by `assert_matches_mcmc`: a $z$-test with the Monte-Carlo
# standard error (MCSE) that ArviZ estimates from the autocorrelated draws,
# Bonferroni-corrected over the quantities, failing with probability 0.001 when
# everything is right.

# %%
samples = sample_nuts(
    jax.random.key(1), prior, rewards, num_warmup=NUM_WARMUP, num_samples=NUM_SAMPLES
)
exact = {
    "mean": post.theta,  # E[M]
    "precision": precision_mean(post),  # E[lambda] = alpha'/beta'
    "variance": variance_mean(post),  # E[S^2] = beta'/(alpha' - 1)
}
result = assert_matches_mcmc(exact, samples)
for name, z, threshold in zip(result.names, result.z, result.threshold):
    print(f"{name:>10}: z = {z:+.2f} (threshold {threshold:.2f})")

# %% [markdown]
# The histograms of the NUTS draws lie on the exact marginals: a Student-t
# with $2\alpha'$ degrees of freedom for $M$, a gamma for $\lambda$.

# %%
t = mean_marginal(post)
grid_m = np.linspace(*np.quantile(samples["mean"], [0.001, 0.999]), 200)
grid_l = np.linspace(*np.quantile(samples["precision"], [0.001, 0.999]), 200)
fig, (ax_m, ax_l) = plt.subplots(1, 2, figsize=(9, 3.2))
ax_m.hist(np.ravel(samples["mean"]), bins=50, density=True, alpha=0.5, label="NUTS")
ax_m.plot(grid_m, stats.t(float(t.df), float(t.loc), float(t.scale)).pdf(grid_m), label="exact")
ax_m.set(xlabel="mean $M$", ylabel="density")
ax_l.hist(np.ravel(samples["precision"]), bins=50, density=True, alpha=0.5, label="NUTS")
ax_l.plot(
    grid_l, stats.gamma(float(post.alpha), scale=1 / float(post.beta)).pdf(grid_l), label="exact"
)
ax_l.set(xlabel=r"precision $\lambda$")
ax_l.legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Simulation-based calibration
#
# Agreement with NUTS on one dataset is one check. SBC (Talts et al. 2018)
# checks the posterior over *all* datasets the model can produce: draw a true
# $(M, \lambda)$ from the prior, rewards given it, the posterior given the
# rewards, and $L$ posterior draws; count how many draws fall below the truth.
# If the posterior is right, that **rank** is uniform on $\{0, \dots, L\}$,
# because the truth is then just one more draw from the same law.
#
# The closed form makes SBC exact and cheap, so we run it vectorised over all
# replications at once. `posterior_fn` lets us swap in the planted bug.

# %%
SBC_PRIOR = NormalGamma(theta=0.0, tau=1.0, alpha=3.0, beta=2.0)


def sbc_ranks(posterior_fn, seed=0):
    """Ranks of the true M and lambda among NUM_SBC_DRAWS posterior draws, per replication."""
    rng = np.random.default_rng(seed)
    theta, tau, alpha, beta = SBC_PRIOR
    lam = rng.gamma(alpha, 1 / beta, NUM_SBC_SIMS)
    m = rng.normal(theta, 1 / np.sqrt(tau * lam))
    data = rng.normal(m[:, None], 1 / np.sqrt(lam[:, None]), (NUM_SBC_SIMS, NUM_SBC_REWARDS))
    p = posterior_fn(SBC_PRIOR, reward_stats(data))
    p = [np.asarray(x)[:, None] for x in p]
    lam_draws = rng.gamma(p[2], 1 / p[3], (NUM_SBC_SIMS, NUM_SBC_DRAWS))
    m_draws = rng.normal(p[0], 1 / np.sqrt(p[1] * lam_draws))
    return {
        "M": np.sum(m_draws < m[:, None], axis=1),
        "lambda": np.sum(lam_draws < lam[:, None], axis=1),
    }


def posterior_double_counted(prior, stats):
    """The planted bug: alpha' = alpha + n instead of alpha + n/2."""
    return posterior(prior, stats)._replace(alpha=prior.alpha + stats.count)


ranks = {"correct": sbc_ranks(posterior), "planted bug": sbc_ranks(posterior_double_counted)}
fig, axes = plt.subplots(1, 2, figsize=(9, 3.2), sharey=True)
for ax, (label, r) in zip(axes, ranks.items()):
    for name, values in r.items():
        ax.hist(values, bins=10, range=(0, NUM_SBC_DRAWS + 1), histtype="step", label=name)
    ax.axhline(NUM_SBC_SIMS / 10, color="k", lw=0.8, ls="--")
    ax.set(title=label, xlabel=f"rank among {NUM_SBC_DRAWS} draws")
axes[0].set(ylabel="replications")
axes[0].legend()
fig.tight_layout()
plt.show()

# %% [markdown]
# Left: the correct posterior gives flat rank histograms (the dashed line is the
# expected count; the wiggle is binomial noise). Right: with $\alpha'$ too
# large the posterior of $\lambda$ sits too high and is too narrow, so few
# posterior draws fall below the true $\lambda$ and its ranks pile up near 0;
# the posterior of $M$, whose spread is $1/(\tau'\lambda)$, becomes too narrow
# and the truth falls outside the draws too often (a U shape, milder).
#
# `assert_sbc_uniform` turns the picture into a test with a stated false-alarm
# rate (a chi-square test on the bins, Bonferroni over the parameters):

# %%
assert_sbc_uniform(ranks["correct"], NUM_SBC_DRAWS)
try:
    assert_sbc_uniform(ranks["planted bug"], NUM_SBC_DRAWS)
except AssertionError as error:
    print(error)

# %% [markdown]
# ## Coverage
#
# A last, very practical view of calibration: a 90 % credible interval should
# contain the truth in 90 % of replications. The count of covered truths is
# binomial, so `assert_coverage` uses an exact binomial bound.

# %%
rng = np.random.default_rng(2)
theta, tau, alpha, beta = SBC_PRIOR
lam = rng.gamma(alpha, 1 / beta, NUM_SBC_SIMS)
m_true = rng.normal(theta, 1 / np.sqrt(tau * lam))
data = rng.normal(m_true[:, None], 1 / np.sqrt(lam[:, None]), (NUM_SBC_SIMS, NUM_SBC_REWARDS))
for label, fn in (("correct", posterior), ("planted bug", posterior_double_counted)):
    t = mean_marginal(fn(SBC_PRIOR, reward_stats(data)))
    law = stats.t(np.asarray(t.df), np.asarray(t.loc), np.asarray(t.scale))
    intervals = np.stack([law.ppf(0.05), law.ppf(0.95)], axis=-1)
    try:
        result = assert_coverage(intervals, m_true, 0.9)
        print(
            f"{label}: {result.num_covered} of {result.num_total} covered, accepted "
            f"[{result.accept_low}, {result.accept_high}]"
        )
    except AssertionError as error:
        print(f"{label}: {error}")

# %% [markdown]
# The same three assertions are what you would put in your own test suite: see
# "Using btlt_ppl in your tests" in the README.
