"""The transition-keys figure (issue 10): tiny run, saved variables, checks from its claims, PNG from the saved result."""

import numpy as np
import pytest

from btlt_ppl.paper_figures import fig_transition_keys
from btlt_ppl.validation._result import load_result, result_settings


@pytest.fixture(scope="module")
def figure(tmp_path_factory):
    out = tmp_path_factory.mktemp("figures")
    nc = fig_transition_keys.compute("tiny", 0, out)
    return nc, fig_transition_keys.plot(nc, out)


def test_result_has_both_keyings_of_both_methods_and_a_png(figure):
    nc, png = figure
    ds = load_result(nc)
    assert {"p_true_quartiles", "final_correct", "final_p_true"} <= set(ds.data_vars)
    assert list(ds.reward_key.values) == ["pair", "transition"]
    assert list(ds.method.values) == list(fig_transition_keys.METHODS)
    settings = result_settings(ds)
    assert settings["profile"] == "tiny" and settings["slip"] == fig_transition_keys.SLIP
    assert ds.sizes["run"] == settings["num_targets"] * settings["num_seeds"]
    assert png.exists() and png.stat().st_size > 10_000
    assert png.name == f"{fig_transition_keys.NAME}.png"


def test_checks_are_the_claims_of_the_saved_result(figure):
    ds = load_result(figure[0])
    rows = fig_transition_keys.claims(ds)
    assert list(ds.check.values) == [c.key for c in rows]
    assert list(ds.check_passed.values) == [c.verdict == "yes" for c in rows]


def test_quartiles_are_ordered_probabilities_and_the_keyings_differ(figure):
    ds = load_result(figure[0])
    q = ds.p_true_quartiles.transpose("quantile", ...).values
    assert np.all((q >= 0) & (q <= 1))
    assert np.all(np.diff(q, axis=0) >= 0)
    # At slip 0.1 the keyings score different statistics: the replays are not the same.
    pair, transition = (ds.p_true_quartiles.sel(reward_key=k).values for k in ("pair", "transition"))
    assert not np.allclose(pair, transition)
