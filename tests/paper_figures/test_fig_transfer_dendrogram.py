"""The transfer figure at sizes other than tiny, and the sizes the figure modules refuse.

The dendrogram figure's tiny result is tested in test_paper_figures.py, on the
fixture that computes every figure once.
"""

import numpy as np
import pytest

from btlt_ppl.paper_figures import fig_dendrogram, fig_transfer
from btlt_ppl.validation.results import load_result, result_settings


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("figures")


def _saved(module, out, **overrides):
    nc = module.compute("tiny", 0, out, **overrides)
    return load_result(nc), module.plot(nc, out)


def test_transfer_figure_saves_the_learning_curves_and_a_png(out):
    # 300 localization + 800 learning steps: 11 windows of 100.
    ds, png = _saved(fig_transfer, out, num_steps=800, num_seeds=4)
    assert {"learning_curve", "margin_over_scratch", "margin_se", "auto_source_rank"} <= set(ds.data_vars)
    assert ds.learning_curve.sizes == {"kind": 2, "target": 4, "agent": 4, "seed": 4, "window": 11}
    assert result_settings(ds)["num_learn_steps"] == 800
    assert png.exists() and png.stat().st_size > 10_000
    assert list(ds.check.values) == [c.key for c in fig_transfer.claims(ds)]
    np.testing.assert_array_equal(ds.margin_over_scratch.sel(agent="scratch"), 0.0)


def test_figures_refuse_sizes_they_do_not_have(out):
    with pytest.raises(ValueError, match="unknown sizes"):
        fig_dendrogram.compute("tiny", 0, out, num_steps=100)
    with pytest.raises(ValueError, match="profile must be one of"):
        fig_transfer.compute("huge", 0, out)
