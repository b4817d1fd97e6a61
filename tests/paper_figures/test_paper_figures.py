"""Paper figures: every module runs at tiny sizes, plots from its saved result, and CLAIMS.md is generated from them."""

import re
from importlib import import_module
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from btlt_ppl import cli
from btlt_ppl.paper_figures import claims, common, fig4_task_switching, fig_dendrogram
from btlt_ppl.paper_figures.claims import FIGURES, collect, render
from btlt_ppl.validation.results import load_result, result_settings
from btlt_ppl.validation.similarity import adjusted_rand_index

#: The variables each figure's plot and claims read.
EXPECTED = {
    "fig3_random_exploration": ("p_true_quartiles", "localization_step", "representative_probs", "sg_goal_entries"),
    "fig4_task_switching": ("p_true_quartiles", "localization_step", "representative_probs"),
    "fig5_average_reward": ("mean_reward", "reward_quartiles", "reach_step", "level"),
    "fig6_negative_rewards": ("negative_quartiles", "negative_at_localization", "localization_step"),
    "fig_trivial_bayes": ("p_true_quartiles", "final_correct", "swings"),
    "fig_mse_vs_btlt": ("settle_step",),
    "fig_novelty": ("flagged_fraction", "ever_flagged", "entries_before_flag"),
    "fig_two_goal": ("p_base_quartiles", "max_p_base_before_far", "far_entries_to_flag"),
    "fig_transition_keys": ("p_true_quartiles", "final_correct", "final_p_true"),
    "fig_statistic": ("final_correct", "final_p_true", "localization_step", "one_reward_p_task"),
    "fig_dendrogram": ("fc_linkage", "tc_linkage", "tc_label", "tc_ari"),
    "fig_transfer": ("learning_curve", "margin_over_scratch", "margin_se"),
    "fig_tracking": ("p_filtered", "p_smoothed", "true_task"),
}
COMMITTED = Path(claims.__file__).parent


#: Sizes other than the tiny profile's, for figures whose override is tested
#: here: the transfer figure at 300 localization + 800 learning steps (11
#: windows of 100) and 4 seeds, a quarter of its tiny run's work.
OVERRIDES = {"fig_transfer": {"num_steps": 800, "num_seeds": 4}}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("figures")
    paths = {}
    for name in FIGURES:
        module = import_module(f"btlt_ppl.paper_figures.{name}")
        nc = module.compute("tiny", 0, out, **OVERRIDES.get(name, {}))
        paths[name] = (nc, module.plot(nc, out))
    claims.write(out)
    return out, paths


@pytest.mark.parametrize("name", FIGURES)
def test_each_figure_saves_its_variables_and_a_png_and_its_checks_are_its_claims(results, name):
    _, paths = results
    nc, png = paths[name]
    ds = load_result(nc)
    assert set(EXPECTED[name]) <= set(ds.data_vars)
    assert png.exists() and png.stat().st_size > 10_000
    assert result_settings(ds)["profile"] == "tiny"
    module = import_module(f"btlt_ppl.paper_figures.{name}")
    rows = module.claims(ds)
    assert list(ds.check.values) == [c.key for c in rows]
    assert list(ds.check_passed.values) == [c.verdict == "yes" for c in rows]
    assert all(c.verdict in ("yes", "partly", "no") and (c.verdict == "yes" or c.reason) for c in rows)


def _table_rows(text):
    """``(figure, paper, measured, verdict, reason)`` per row of a CLAIMS.md table."""
    rows = [line for line in text.splitlines() if line.startswith("| fig") and not line.startswith("| figure |")]
    return [tuple(c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]) for line in rows]


def test_claims_table_holds_one_row_per_saved_check_with_its_verdict(results):
    # The table is rendered from the claims functions; the checks were stored
    # in each .nc when it was computed. Both must agree row by row.
    out, _ = results
    rows = _table_rows((out / "CLAIMS.md").read_text())
    expected = []
    for name in FIGURES:
        ds = load_result(out / f"{name}.nc")
        expected += [(name, bool(passed)) for passed in ds.check_passed.values]
    assert [(r[0], r[3] == "yes") for r in rows] == expected
    assert all(r[3] in ("yes", "partly", "no") for r in rows)


def test_claims_table_states_the_medians_of_the_saved_localization_steps(results):
    # An independent reading of one figure's numbers: the medians in the Fig. 4
    # row are those of the saved localization steps, computed here with numpy.
    out, _ = results
    ds = load_result(out / "fig4_task_switching.nc")
    steps = ds.sizes["step"]
    row = next(r for r in _table_rows((out / "CLAIMS.md").read_text()) if r[0] == "fig4_task_switching")
    for policy in ds.policy.values:
        median = np.median(ds.localization_step.sel(policy=policy).values)
        shown = f"> {steps:,}" if median > steps else f"{int(round(median)):,}"
        assert f"median {shown}" in row[2], (policy, row[2])


def test_committed_claims_table_matches_the_committed_results():
    assert (COMMITTED / "CLAIMS.md").read_text() == render(collect(COMMITTED))
    for name in FIGURES:
        assert result_settings(load_result(COMMITTED / f"{name}.nc"))["profile"] == "paper"
        assert (COMMITTED / f"{name}.png").exists()


def test_a_claim_verdict_follows_the_saved_numbers(results):
    # Negative control: swapping the two policies' localization steps must flip the Fig. 4 verdict.
    _, paths = results
    ds = load_result(paths["fig4_task_switching"][0])
    swapped = ds.assign(localization_step=ds.localization_step[::-1].assign_coords(policy=ds.policy))
    before, after = (fig4_task_switching.claims(x)[0].verdict for x in (ds, swapped))
    tie = np.median(ds.localization_step[0]) == np.median(ds.localization_step[1])
    assert tie or {before, after} == {"yes", "no"}


def test_an_interrupted_figure_or_claims_write_keeps_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    fig = Figure()
    fig.add_subplot().plot([0, 1])
    png = common.save_figure(fig, tmp_path, "fig")
    table = claims.write(COMMITTED, out=tmp_path / "CLAIMS.md")
    before = {path: path.read_bytes() for path in (png, table)}

    def half_then_interrupt(target, *args, **kwargs):
        Path(target).write_bytes(b"half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(fig, "savefig", half_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        common.save_figure(fig, tmp_path, "fig")
    monkeypatch.setattr(Path, "write_text", half_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        claims.write(COMMITTED, out=table)
    assert {path: path.read_bytes() for path in (png, table)} == before
    assert sorted(path.name for path in tmp_path.iterdir()) == ["CLAIMS.md", "fig.png"]


def test_settle_step_is_the_first_step_from_which_the_condition_holds():
    ok = np.array([[0, 1, 0, 1, 1], [1, 1, 1, 1, 1], [1, 1, 1, 1, 0]], bool)
    np.testing.assert_array_equal(common.settle_step(ok), [4, 1, 6])


def test_cell_entries_count_moves_into_the_cell_only(results):
    from btlt_ppl.envs.grid import GridWorld

    world = GridWorld(3, 3)
    cell = lambda x, y: world.encode(x, y, 0) * world.num_actions  # noqa: E731
    pairs = np.array([cell(0, 0), cell(1, 0), cell(1, 0), cell(0, 0), cell(1, 0)])
    np.testing.assert_array_equal(common.cell_entries(world, pairs, (1, 0)), [1, 0, 0, 1, 0])


def test_unknown_profile_and_unknown_size_are_rejected():
    with pytest.raises(ValueError, match="profile must be one of"):
        common.sizes(fig4_task_switching.PROFILES, "huge", {})
    with pytest.raises(ValueError, match="unknown sizes"):
        common.sizes(fig4_task_switching.PROFILES, "tiny", {"num_stepz": 3})


def test_cli_figures_accepts_only_the_quick_and_paper_profiles():
    result = CliRunner().invoke(cli.app, ["figures", "--profile", "tiny"])
    assert result.exit_code == 2
    assert "must be one of ('quick', 'paper')" in result.output


def test_transition_keys_figure_replays_both_keyings_into_ordered_quartiles(results):
    out, paths = results
    ds = load_result(paths["fig_transition_keys"][0])
    assert list(ds.reward_key.values) == ["pair", "transition"]
    q = ds.p_true_quartiles.transpose("quantile", ...).values
    assert np.all((q >= 0) & (q <= 1)) and np.all(np.diff(q, axis=0) >= 0)
    # At slip 0.1 the keyings score different statistics: the replays are not the same.
    pair, transition = (ds.p_true_quartiles.sel(reward_key=k).values for k in ("pair", "transition"))
    assert not np.allclose(pair, transition)


def test_dendrogram_figure_recovers_the_two_centres_and_saves_a_png(results):
    nc, png = results[1]["fig_dendrogram"]
    ds = load_result(nc)
    assert {"fc_linkage", "fc_distance", "tc_linkage", "tc_label", "tc_ari"} <= set(ds.data_vars)
    assert ds.fc_linkage.shape == (ds.sizes["fc_task"] - 1, 4)
    assert png.exists() and png.stat().st_size > 10_000
    assert bool(ds.check_passed.sel(check="dendrogram_two_centres"))
    # Negative control: a claim read from shuffled labels must not reproduce.
    rng = np.random.default_rng(0)
    shuffled = adjusted_rand_index(rng.permutation(ds.tc_label.values), ds.tc_found_label.values)
    worse = ds.assign(tc_ari=((), shuffled))
    assert fig_dendrogram.claims(worse)[0].verdict != "yes"


def test_transfer_figure_honours_its_size_overrides(results):
    _, paths = results
    ds = load_result(paths["fig_transfer"][0])
    assert ds.learning_curve.sizes == {"kind": 2, "target": 4, "agent": 4, "seed": 4, "window": 11}
    assert result_settings(ds)["num_learn_steps"] == 800
    assert "auto_source_rank" in ds.data_vars
    np.testing.assert_array_equal(ds.margin_over_scratch.sel(agent="scratch"), 0.0)
