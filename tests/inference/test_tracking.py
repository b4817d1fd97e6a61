"""The task-tracking filter against brute-force enumeration over every task path and NumPyro's enumerated HMM.

References written here, independent of the package's term functions: the
library's one-reward law from ``scipy.stats.t``, a novel run's per-key
normal-gamma marginal likelihood from its closed form (DeGroot section 9.6,
``scipy.special.gammaln``), and the sticky chain's path probability, summed
over all :math:`(n + 1)^T` task paths.
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import special, stats

from btlt_ppl.inference.normal_gamma import NormalGamma, log_gamma_half_ratio
from btlt_ppl.inference.tracking import Tracker, _log_ratio_by_count, forward, switch_log_evidence
from btlt_ppl.inference.tracking_offline import sample_paths, smooth, switch_points, viterbi
from btlt_ppl.models.tracking import enumerated_log_evidence

#: float64 rounding over a few dozen log-space terms.
EXACT = 1e-8

#: NumPyro's enumerated HMM as one program per shape, not one per operation
#: (eager, funsor's contractions compiled 161 one-operation programs per case).
_enumerated_log_evidence = jax.jit(enumerated_log_evidence)


def random_case(seed, num_tasks=2, num_keys=3, num_steps=6, spread=1.0):
    """A small random library, novel prior, keys and rewards (rewards near the library's means)."""
    rng = np.random.default_rng(seed)
    shape = (num_tasks, num_keys)
    library = NormalGamma(
        rng.normal(0, spread, shape), rng.uniform(2, 20, shape), rng.uniform(2, 10, shape), rng.uniform(1, 5, shape)
    )
    novel = NormalGamma(rng.normal(0, 1, num_keys), rng.uniform(0.5, 2, num_keys),
                        rng.uniform(2, 4, num_keys), rng.uniform(1, 3, num_keys))
    keys = rng.integers(0, num_keys, num_steps)
    rewards = rng.normal(0, 1.5 * spread, num_steps)
    return library, novel, keys, rewards


def ng_log_marginal(prior, x):
    """:math:`\\log p(x_{1:n})` under one normal-gamma prior, the ratio of normalising constants."""
    theta, tau, alpha, beta = prior
    n = len(x)
    if n == 0:
        return 0.0
    mean = np.mean(x)
    tau_n, alpha_n = tau + n, alpha + n / 2
    beta_n = beta + 0.5 * np.sum((x - mean) ** 2) + tau * n * (mean - theta) ** 2 / (2 * tau_n)
    return (special.gammaln(alpha_n) - special.gammaln(alpha) + alpha * np.log(beta) - alpha_n * np.log(beta_n)
            + 0.5 * np.log(tau / tau_n) - 0.5 * n * np.log(2 * np.pi))


def library_log_laws(library, keys, rewards):
    r"""``[T, n]`` :math:`\log t_{2\alpha}(r_t; \theta, \sqrt{\beta(\tau + 1)/(\alpha\tau)})` at each step's key."""
    theta, tau, alpha, beta = (np.asarray(x)[:, keys].T for x in library)
    return stats.t(2 * alpha, theta, np.sqrt(beta * (tau + 1) / (alpha * tau))).logpdf(np.asarray(rewards)[:, None])


class PathScore:
    r""":math:`\log p(T_{1:t} = \text{path}, r_{1:t})` of the generative tracking model, for any prefix."""

    def __init__(self, library, novel, keys, rewards, h, log_init, shared_library=False):
        self.library, self.novel, self.keys, self.rewards = library, novel, np.asarray(keys), np.asarray(rewards)
        self.h, self.log_init, self.shared = h, log_init, shared_library
        self.n, self.num_keys = np.shape(library.theta)
        self.emit = library_log_laws(library, keys, rewards)
        self.memo = {}

    def group(self, task, steps):
        """Sum over keys of the normal-gamma marginal likelihood of the rewards at ``steps`` under one prior."""
        if (task, steps) not in self.memo:
            prior = self.novel if task == self.n else NormalGamma(*(np.asarray(v)[task] for v in self.library))
            idx = np.asarray(steps, int)
            self.memo[task, steps] = sum(
                ng_log_marginal(tuple(np.asarray(v)[k] for v in prior), self.rewards[idx][self.keys[idx] == k])
                for k in range(self.num_keys)
            )
        return self.memo[task, steps]

    def __call__(self, path):
        m = len(self.log_init) - 1
        out = self.log_init[path[0]]
        for a, b in zip(path[:-1], path[1:]):
            out += np.log1p(-self.h) if a == b else np.log(self.h / m)
        start = 0
        for t in range(1, len(path) + 1):
            if t == len(path) or path[t] != path[start]:
                if path[start] == self.n:  # a novel run: fresh per-key means shared by its rewards
                    out += self.group(self.n, tuple(range(start, t)))
                elif not self.shared:
                    out += self.emit[start:t, path[start]].sum()
                start = t
        if self.shared:  # one (M, lambda) per library task and key, shared by every visit
            for j in range(self.n):
                out += self.group(j, tuple(s for s, p in enumerate(path) if p == j))
        return out


def brute_force(library, novel, keys, rewards, h, log_init, **kw):
    """``(log evidence, filtered [T, S], smoothed [T, S], MAP path)`` by summing over every task path."""
    num_states, steps = len(log_init), len(keys)
    score = PathScore(library, novel, keys, rewards, h, log_init, **kw)
    filtered = np.zeros((steps, num_states))
    for t in range(1, steps):
        for path in itertools.product(range(num_states), repeat=t):
            filtered[t - 1, path[-1]] += np.exp(score(path))
    smoothed, best, best_score = np.zeros((steps, num_states)), None, -np.inf
    for path in itertools.product(range(num_states), repeat=steps):
        lj = score(path)
        smoothed[np.arange(steps), path] += np.exp(lj)
        if lj > best_score:
            best, best_score = path, lj
    evidence = smoothed[0].sum()
    filtered[-1] = smoothed[-1]
    filtered /= filtered.sum(1, keepdims=True)
    return np.log(evidence), filtered, smoothed / evidence, np.asarray(best)


@pytest.fixture(scope="module")
def case():
    library, novel, keys, rewards = random_case(0)
    tracker = Tracker.build(library, 0.2, novel_prior=novel, log_prior=np.log([0.3, 0.7]), prior_novel=0.25,
                            num_runs=len(keys))
    log_init = np.log([0.3 * 0.75, 0.7 * 0.75, 0.25])
    return tracker, library, novel, keys, rewards, log_init, brute_force(library, novel, keys, rewards, 0.2, log_init)


def test_filtered_marginals_and_log_evidence_equal_brute_force_enumeration(case):
    tracker, *_, keys, rewards, _, (log_evidence, filtered, _, _) = case
    final, record = forward(tracker, keys, rewards)
    np.testing.assert_allclose(final.log_evidence, log_evidence, rtol=0, atol=EXACT)
    labels = np.minimum(np.arange(record.log_prob.shape[1]), tracker.num_tasks)
    per_task = np.zeros_like(filtered)
    np.add.at(per_task.T, labels, np.exp(np.asarray(record.log_prob)).T)
    np.testing.assert_allclose(per_task, filtered, rtol=0, atol=EXACT)
    np.testing.assert_allclose(tracker.posterior(final), filtered[-1], rtol=0, atol=EXACT)


def test_smoothed_marginals_and_viterbi_path_equal_brute_force_enumeration(case):
    tracker, *_, keys, rewards, _, (_, _, smoothed, best) = case
    _, record = forward(tracker, keys, rewards)
    np.testing.assert_allclose(smooth(tracker, record), smoothed, rtol=0, atol=EXACT)
    np.testing.assert_array_equal(viterbi(tracker, record), best)


def test_brute_force_tells_a_wrong_switch_prob_and_a_missing_novel_task_apart(case):
    tracker, library, novel, keys, rewards, _, (log_evidence, *_) = case
    wrong_h = forward(tracker.replace(switch_prob=jnp.asarray(0.05)), keys, rewards)[0]
    assert abs(float(wrong_h.log_evidence) - log_evidence) > 1e-3
    no_novel = Tracker.build(library, 0.2, novel_prior=novel, log_prior=np.log([0.3, 0.7]), num_runs=0)
    assert abs(float(forward(no_novel, keys, rewards)[0].log_evidence) - log_evidence) > 1e-3


def test_one_step_predictive_is_the_increment_of_the_log_evidence(case):
    tracker, *_, keys, rewards, _, _ = case
    state, update, log_predictive = tracker.init(), jax.jit(tracker.update), jax.jit(tracker.log_predictive)
    for k, r in zip(keys, rewards):
        before = state.log_evidence
        predictive = log_predictive(state, k, r)
        state = update(state, k, r)
        np.testing.assert_allclose(state.log_evidence - before, predictive, rtol=0, atol=EXACT)
    np.testing.assert_allclose(state.log_evidence, forward(tracker, keys, rewards)[0].log_evidence, atol=EXACT)


@settings(max_examples=2, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), has_novel=st.booleans(), h=st.floats(0.01, 0.4))
def test_log_evidence_equals_numpyro_enumerated_log_density(seed, has_novel, h):
    library, novel, keys, rewards = random_case(seed, num_tasks=2, num_keys=2, num_steps=5)
    tracker = Tracker.build(library, h, novel_prior=novel, num_runs=5 if has_novel else 0)
    enumerated = _enumerated_log_evidence(library, novel if has_novel else None, keys, rewards, h, tracker.log_init)
    np.testing.assert_allclose(forward(tracker, keys, rewards)[0].log_evidence, enumerated, rtol=0, atol=EXACT)


def test_bounded_runs_keep_every_run_when_there_is_room_and_report_what_they_drop():
    library, novel, keys, rewards = random_case(3, num_tasks=2, num_keys=2, num_steps=40, spread=2.0)
    exact = forward(Tracker.build(library, 0.1, novel_prior=novel, num_runs=40), keys, rewards)
    few_state, few = forward(Tracker.build(library, 0.1, novel_prior=novel, num_runs=3), keys, rewards)
    assert np.all(np.isneginf(np.asarray(exact[1].log_pruned)))
    # What 3 runs lose is reported; a small, nonzero error (measured in the README, not asserted as a number).
    assert np.isfinite(np.asarray(few.log_pruned)).any()
    gap = abs(float(few_state.log_evidence - exact[0].log_evidence))
    assert 0 < gap < 0.5


def test_library_known_is_close_to_a_shared_library_draw_when_the_library_is_thoroughly_learned():
    library, novel, keys, rewards = random_case(5)
    h, log_init = 0.2, np.log(np.full(3, 1 / 3))
    gaps = []
    for scale in (100.0, 10_000.0):
        learned = NormalGamma(library.theta, library.tau * scale, library.alpha * scale, library.beta * scale)
        tracker = Tracker.build(learned, h, novel_prior=novel, num_runs=6)
        shared = brute_force(learned, novel, keys, rewards, h, log_init, shared_library=True)[0]
        gaps.append(abs(float(forward(tracker, keys, rewards)[0].log_evidence) - shared))
    # Treating the library as known drops a term of order (target rewards per key) / tau: it falls
    # 100-fold when tau grows 100-fold (a factor 2 either way allowed for the posterior's own shift).
    assert gaps[0] > 0 and 0.005 < gaps[1] / gaps[0] < 0.02


@pytest.mark.parametrize("alpha0", [0.3, 2.0, 19.7, 5000.0])
def test_a_run_s_emission_is_the_scipy_student_t_predictive_below_and_past_the_count_table(alpha0):
    # One key, so the run that entered at step 0 (slot 0: no run is dropped with 60 slots) has
    # counts 0..59 there, across the table of 40 counts and, for a small shape, across alpha = 20.
    rng = np.random.default_rng(7)
    steps, theta, tau, beta = 60, 0.4, 1.5, 2.0 * alpha0
    library = NormalGamma(rng.normal(0, 1, (2, 1)), np.full((2, 1), 5.0), np.full((2, 1), 4.0), np.full((2, 1), 3.0))
    novel = NormalGamma(np.array([theta]), np.array([tau]), np.array([alpha0]), np.array([beta]))
    rewards = rng.normal(1.0, 1.0, steps)
    tracker = Tracker.build(library, 0.01, novel_prior=novel, num_runs=steps)
    got = np.asarray(forward(tracker, np.zeros(steps, int), rewards)[1].log_emission)[:, 2]
    want = []
    for t in range(steps):
        x, n = rewards[:t], t
        mean = x.mean() if n else 0.0
        tau_n, alpha_n = tau + n, alpha0 + n / 2
        theta_n = (tau * theta + n * mean) / tau_n
        beta_n = beta + 0.5 * np.sum((x - mean) ** 2) + tau * n * (mean - theta) ** 2 / (2 * tau_n)
        want.append(stats.t(2 * alpha_n, theta_n, np.sqrt(beta_n * (tau_n + 1) / (alpha_n * tau_n))).logpdf(rewards[t]))
    np.testing.assert_allclose(got, want, rtol=0, atol=EXACT)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_the_count_table_gives_the_direct_log_gamma_ratio_bit_for_bit(dtype):
    count = jnp.arange(120, dtype=dtype)
    for alpha0 in (0.3, 2.0, 19.7, 5000.0):
        alpha = jnp.asarray(alpha0, dtype) + count / 2
        got = jax.jit(_log_ratio_by_count)(jnp.asarray(alpha0, dtype), count, alpha)
        assert got.dtype == dtype
        np.testing.assert_array_equal(got, jax.jit(log_gamma_half_ratio)(alpha))


def test_update_is_jittable_and_vmaps_over_switch_probs():
    library, novel, keys, rewards = random_case(1)
    tracker = Tracker.build(library, 0.1, novel_prior=novel, num_runs=6)
    grid = jnp.asarray([0.05, 0.1, 0.3])
    by_grid = switch_log_evidence(tracker, keys, rewards, grid)
    one_by_one = [forward(tracker.replace(switch_prob=g), keys, rewards)[0].log_evidence for g in grid]
    np.testing.assert_allclose(by_grid, one_by_one, rtol=0, atol=EXACT)
    state = jax.jit(tracker.update)(tracker.init(), keys[0], rewards[0])
    np.testing.assert_allclose(state.log_prob, forward(tracker, keys[:1], rewards[:1])[1].log_prob[0], atol=EXACT)


def test_posterior_path_draws_match_the_smoothed_marginals():
    library, novel, keys, rewards = random_case(2)
    tracker = Tracker.build(library, 0.2, novel_prior=novel, num_runs=6)
    _, record = forward(tracker, keys, rewards)
    draws = np.asarray(sample_paths(jax.random.key(0), tracker, record, 4000))
    freq = np.stack([(draws == j).mean(0) for j in range(tracker.num_states)], -1)
    # 4,000 draws: binomial standard error <= 0.008; 5 of them keeps a false alarm below 1e-5 per cell.
    np.testing.assert_allclose(freq, smooth(tracker, record), atol=0.04)
    assert not np.asarray(switch_points(draws))[:, 0].any()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"switch_prob": 0.0}, "switch_prob"),
        ({"switch_prob": 0.9}, "switch_prob"),
        ({"num_runs": -1}, "num_runs"),
        ({"num_runs": 1.5}, "num_runs"),
        ({"prior_novel": 1.0}, "prior_novel"),
        ({"log_prior": [0.0, 0.0, 0.0]}, "log_prior"),
    ],
)
def test_build_rejects_bad_arguments(kwargs, match):
    library, novel, _, _ = random_case(0)
    args = {"switch_prob": 0.1, "novel_prior": novel, **kwargs}
    with pytest.raises(ValueError, match=match):
        Tracker.build(library, **args)


def test_update_and_forward_reject_bad_keys_and_rewards():
    library, novel, keys, rewards = random_case(0)
    tracker = Tracker.build(library, 0.1, novel_prior=novel)
    with pytest.raises(ValueError, match="key"):
        tracker.update(tracker.init(), 3, 0.0)
    with pytest.raises(ValueError, match="rewards"):
        forward(tracker, keys, np.append(rewards[:-1], np.nan))
    with pytest.raises(ValueError, match="switch_probs"):
        switch_log_evidence(tracker, keys, rewards, [0.1, 0.99])
