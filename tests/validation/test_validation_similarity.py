"""Similarity suite: the BTLT distance recovers two known centres, structureless controls do not, plots load back."""

from itertools import combinations

import numpy as np
import pytest

from btlt_ppl.validation import similarity
from btlt_ppl.validation.results import all_passed, load_result, save_result


@pytest.fixture(scope="module")
def result():
    return similarity.run("tiny", seed=0, progress=False)


def test_tiny_run_passes_its_checks(result):
    assert all_passed(result), result.check_passed.to_series().to_dict()
    ari = result.ari_learned.sel(suite="two_centre").values
    np.testing.assert_array_equal(ari, 1.0)
    # Every target is assigned to its centre once it has explored for the whole run.
    assert float(result.recovery_rate.sel(suite="two_centre", measure="btlt")[-1]) >= 0.9


def test_flipped_target_labels_fall_below_chance(result):
    # Negative control of the statistic: scoring the same assignments against
    # the other centre must fail the above-chance check, or the check could
    # not tell recovery from its opposite.
    assigned = result.assigned.sel(suite="two_centre", measure="btlt").isel(checkpoint=-1)
    flipped = 1 - result.target_label
    assert float((assigned == flipped).mean()) < 0.5 < float(result.chance_bound)


def test_found_clusters_beat_a_permutation_test_of_the_true_labels(result):
    # A permutation test: the found clustering agrees with the true labels
    # better than with 95 % of their random relabellings. A clustering that
    # ignored the task structure would sit inside that null distribution.
    found = result.found_label.sel(suite="two_centre", measure="btlt").values
    labels = result.task_label.values
    observed = similarity.adjusted_rand_index(labels, found)
    rng = np.random.default_rng(0)
    null = np.array([similarity.adjusted_rand_index(rng.permutation(labels), found) for _ in range(500)])
    p_value = (1 + np.sum(null >= observed)) / (1 + null.size)
    assert p_value < 0.05, f"ARI {observed:.2f}, permutation p = {p_value:.3f}"
    # Negative control: a clustering drawn independently of the tasks is not significant.
    random_clusters = rng.integers(0, 2, labels.size)
    control = similarity.adjusted_rand_index(labels, random_clusters)
    null_control = np.array(
        [similarity.adjusted_rand_index(rng.permutation(labels), random_clusters) for _ in range(500)]
    )
    assert (1 + np.sum(null_control >= control)) / 501 > 0.05


def _pair_counting_ari(a, b):
    # The pair-counting form (Hubert and Arabie 1985, eq. 5), independent of the contingency-table code.
    same_a = np.array([a[i] == a[j] for i, j in combinations(range(len(a)), 2)])
    same_b = np.array([b[i] == b[j] for i, j in combinations(range(len(a)), 2)])
    tp, fn = np.sum(same_a & same_b), np.sum(same_a & ~same_b)
    fp, tn = np.sum(~same_a & same_b), np.sum(~same_a & ~same_b)
    return 2 * (tp * tn - fn * fp) / ((tp + fn) * (fn + tn) + (tp + fp) * (fp + tn))


@pytest.mark.parametrize("seed", range(5))
def test_adjusted_rand_index_matches_pair_counting_and_ignores_label_names(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.integers(0, 3, 12), rng.integers(0, 4, 12)
    # Both forms are exact rational arithmetic in float64: agreement to rounding.
    np.testing.assert_allclose(similarity.adjusted_rand_index(a, b), _pair_counting_ari(a, b), rtol=1e-12)
    assert similarity.adjusted_rand_index(a, (a + 1) % 3) == 1.0
    np.testing.assert_allclose(
        similarity.adjusted_rand_index([0, 0, 0, 1, 1, 1], [0, 0, 1, 1, 2, 2]), 0.8 / 3.3
    )


def test_same_seed_gives_identical_numbers_and_plots_load_back(result, tmp_path):
    loaded = load_result(save_result(result, tmp_path / "similarity.nc"))
    figures = similarity.plot(loaded)
    assert set(figures) == {"dendrograms", "recovery"}
    assert "adjusted Rand index" in similarity.describe(loaded)
    np.testing.assert_array_equal(loaded.linkage.values, result.linkage.values)
    again = similarity.run("tiny", seed=0, progress=False)
    np.testing.assert_array_equal(again.assigned.values, result.assigned.values)
    np.testing.assert_array_equal(again.distance.values, result.distance.values)


def test_bad_profiles_sizes_and_labels_are_refused():
    with pytest.raises(ValueError, match="profile must be one of"):
        similarity.run("huge")
    with pytest.raises(ValueError, match="separation must be <="):
        similarity.run("tiny", separation=6.0)
    with pytest.raises(ValueError, match="checkpoints must be increasing"):
        similarity.run("tiny", checkpoints=[50, 25])
    with pytest.raises(ValueError, match="num_per_cluster must be an integer >= 2"):
        similarity.run("tiny", num_per_cluster=1)
    with pytest.raises(ValueError, match="labels must be two 1-D arrays"):
        similarity.adjusted_rand_index([0, 1, 1], [0, 1])
