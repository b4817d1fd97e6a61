"""The sizes the figure modules refuse.

Every figure's tiny result, and the transfer figure at sizes other than its
tiny profile's, are tested in test_paper_figures.py, on the fixture that
computes every figure once.
"""

import pytest

from btlt_ppl.paper_figures import fig_dendrogram, fig_transfer


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("figures")


def test_figures_refuse_sizes_they_do_not_have(out):
    with pytest.raises(ValueError, match="unknown sizes"):
        fig_dendrogram.compute("tiny", 0, out, num_steps=100)
    with pytest.raises(ValueError, match="profile must be one of"):
        fig_transfer.compute("huge", 0, out)
