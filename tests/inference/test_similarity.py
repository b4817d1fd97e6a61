"""The BTLT task distance: its formula, invariances, partly learned targets and cluster recovery."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate, stats

from btlt_ppl import NormalGamma, RewardStats, posterior
from btlt_ppl.inference import subjective_prior
from btlt_ppl.inference.similarity import distance_matrix, informativeness, task_distance
from btlt_ppl.learning.clustering import cluster_tasks

SHAPE = (6, 4)


def two_cluster_library(seed=0, per_cluster=4, samples=5000):
    """Tasks whose per-pair means scatter (sd 0.1) around two centres 2 apart; reward sd 1."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(0, 1, (2, *SHAPE))
    centres[1] = centres[0] + 2.0
    theta = np.concatenate([c + rng.normal(0, 0.1, (per_cluster, *SHAPE)) for c in centres])
    n = theta.shape[0]
    return NormalGamma(
        jnp.asarray(theta),
        jnp.full((n, *SHAPE), float(samples)),
        jnp.full((n, *SHAPE), samples / 2),
        jnp.full((n, *SHAPE), samples / 2 - 1.0),
    ), np.repeat([1, 2], per_cluster)


def test_task_distance_is_the_symmetrised_normal_kl_of_the_means():
    library, _ = two_cluster_library()
    a, b = (NormalGamma(*(x[i] for x in library)) for i in (0, 5))
    var_a = np.asarray(a.beta / (a.alpha - 1))
    var_b = np.asarray(b.beta / (b.alpha - 1))
    # KL(N(d, v) || N(0, v)) per visit by quadrature of p log(p/q), averaged
    # over the two variances (the symmetrisation over which task is true).
    def kl(d, v):
        sd = np.sqrt(v)
        return integrate.quad(
            lambda x: stats.norm.pdf(x, d, sd) * (stats.norm.logpdf(x, d, sd) - stats.norm.logpdf(x, 0, sd)),
            d - 12 * sd,
            d + 12 * sd,
        )[0]

    delta = np.asarray(a.theta - b.theta).ravel()
    want = [(kl(d, va) + kl(d, vb)) / 2 for d, va, vb in zip(delta, var_a.ravel(), var_b.ravel())]
    # quad's default tolerance is 1.5e-8 relative; 1e-6 leaves a margin.
    np.testing.assert_allclose(task_distance(a, b), np.mean(want), rtol=1e-6)
    assert float(task_distance(a, a)) == 0.0
    np.testing.assert_allclose(task_distance(a, b), task_distance(b, a), rtol=1e-14)


def test_weights_pick_the_pairs_and_zero_weight_pairs_do_not_count():
    library, _ = two_cluster_library()
    a, b = (NormalGamma(*(x[i] for x in library)) for i in (0, 5))
    weights = np.zeros(SHAPE)
    weights[2, 1] = 3.0
    one = NormalGamma(*(x[2, 1] for x in a)), NormalGamma(*(x[2, 1] for x in b))
    np.testing.assert_allclose(task_distance(a, b, weights), task_distance(*one), rtol=1e-14)
    assert float(task_distance(a, b, np.zeros(SHAPE))) == 0.0


def test_the_distance_recovers_two_clusters_of_tasks():
    library, truth = two_cluster_library()
    labels, tree = cluster_tasks(distance_matrix(library), 2)
    assert tree.shape == (len(truth) - 1, 4)
    # Same partition up to the label names.
    assert len({(t, label) for t, label in zip(truth, labels)}) == 2


def test_a_partly_learned_target_is_nearest_to_its_own_cluster():
    library, truth = two_cluster_library()
    rng = np.random.default_rng(3)
    count = rng.integers(0, 4, SHAPE).astype(float)
    true_means = np.asarray(library.theta[6])
    rbar = true_means + rng.normal(0, 1, SHAPE) / np.sqrt(np.maximum(count, 1))
    prior = subjective_prior(0.0, 0.5, 2.0, 1.0, shape=SHAPE)
    target = posterior(prior, RewardStats(jnp.asarray(count), jnp.asarray(np.where(count > 0, rbar, 0.0)), jnp.asarray(count)))
    weights = informativeness(target, prior)
    assert float(weights[count == 0].max()) == 0.0 and float(weights[count > 0].min()) > 0
    d = jax.vmap(lambda task: task_distance(target, task, weights))(library)
    assert truth[int(jnp.argmin(d))] == truth[6]


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda lib: task_distance(lib[0], lib[1], -np.ones(SHAPE)), "weights must be finite and >= 0"),
        (lambda lib: task_distance(lib[0], lib[1], np.ones(7)), "do not broadcast"),
        (lambda lib: task_distance(lib[0]._replace(alpha=jnp.ones(SHAPE)), lib[1]), r"library_i.alpha must be > 1"),
        (lambda lib: cluster_tasks(np.ones((3, 2)), 2), "symmetric non-negative square"),
        (lambda lib: cluster_tasks(np.zeros((3, 3)), 4), r"num_clusters must be an integer in \[1, 3\]"),
        (lambda lib: cluster_tasks(np.zeros((3, 3)), 2, "ward"), "method must be one of"),
    ],
)
def test_bad_input_is_refused(call, message):
    library, _ = two_cluster_library()
    tasks = [NormalGamma(*(x[i] for x in library)) for i in range(2)]
    with pytest.raises(ValueError, match=message):
        call(tasks)
