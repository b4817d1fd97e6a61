"""Simulation-based calibration suite: correct posteriors pass, mis-specified ones are flagged."""

import matplotlib.figure
import numpy as np
import pytest
import xarray as xr

from btlt_ppl.validation import sbc
from btlt_ppl.validation.results import failed_checks, load_result, save_result


@pytest.fixture(scope="module")
def result():
    return sbc.run("tiny", seed=0, progress=False)


def test_correct_posteriors_are_uniform_and_negative_controls_flagged(result):
    assert failed_checks(result) == []
    summary = result.to_dataset()
    assert set(summary.check.values) == {
        "exact_uniform",
        "nuts_uniform",
        "task_identity_uniform",
        "exact_misspecified_flagged",
        "task_identity_misspecified_flagged",
    }
    # Dropping the shrinkage term makes beta' too small, so lambda's draws sit
    # too high and the true lambda ranks low: its mean PIT falls below 1/2.
    # 1000 uniform PITs have a mean within 0.5 +- 0.03 (3.3 standard errors of sqrt(1/12/1000)).
    assert float(summary.mean_pit.sel(test="exact_misspecified/lambda")) < 0.47
    assert abs(float(summary.mean_pit.sel(test="exact/lambda")) - 0.5) < 0.03
    assert int(summary.num_divergent) == 0


def test_ranks_lie_in_zero_to_L_and_pit_in_the_unit_interval(result):
    for case in sbc.CASES:
        ranks = result[case]["prior_sbc"].to_dataset()
        pit = result[case]["pit"].to_dataset()
        num_draws = ranks.attrs["num_draws"]
        for q in ranks.data_vars:
            assert ranks[q].dtype.kind == "i"
            assert 0 <= int(ranks[q].min()) and int(ranks[q].max()) <= num_draws
            # The PIT jitter stays inside the rank's cell [r, r + 1) / (L + 1).
            np.testing.assert_array_equal(np.floor(pit[q].values * (num_draws + 1)), ranks[q].values)
    sizes = sbc.SIZES["tiny"]
    assert result["nuts"]["prior_sbc"].sizes["replication"] == sizes["num_nuts"]
    assert result["exact"]["prior_sbc"].sizes["replication"] == sizes["num_exact"]


def test_same_seed_gives_identical_results(result):
    xr.testing.assert_identical(
        sbc.run("tiny", seed=0, progress=False)["/"].to_dataset(), result["/"].to_dataset()
    )


def test_plots_draw_from_a_saved_result(result, tmp_path):
    loaded = load_result(save_result(result, tmp_path / "sbc.nc"))
    figures = sbc.plot(loaded)
    assert set(figures) == {f"sbc_{case}" for case in sbc.CASES}
    assert all(isinstance(f, matplotlib.figure.Figure) for f in figures.values())
    assert "exact" in sbc.describe(loaded)


@pytest.mark.parametrize(
    "kwargs, name",
    [({"profile": "huge"}, "profile"), ({"num_exact": 0}, "num_exact"), ({"num_chains": 2}, "num_chains")],
)
def test_run_rejects_bad_input(kwargs, name):
    with pytest.raises(ValueError, match=name):
        sbc.run(**{"profile": "tiny", **kwargs})
