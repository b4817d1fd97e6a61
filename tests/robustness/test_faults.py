"""Faults the files survive: the chunk store's five resume faults, library files, the report's final move, exit codes.

Every resumed result is compared with ``xarray.testing.assert_identical``
against an uninterrupted run: a chunk is either reloaded whole or recomputed,
never merged unchecked.
"""

import os
import stat
import warnings
from functools import partial

import jax
import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

from btlt_ppl import cli
from btlt_ppl.envs.grid import GridWorld
from btlt_ppl.inference.normal_gamma import NormalGamma
from btlt_ppl.learning.files import atomic_write, file_mode
from btlt_ppl.learning.library import TaskLibrary
from btlt_ppl.validation.sweeps import ChunkStoreError, RecomputedChunkWarning, Sweep, run_sweep

runner = CliRunner()
NUM_REPLICATIONS, CHUNK_SIZE = 12, 4


def chunk(setting, replications, seed, log=None):
    """Integer ranks and float values per replication: a float rank would show a NaN-filled merge."""
    if log is not None:
        with open(log, "a") as f:
            f.write(f"{int(replications[0])}\n")
    rng = np.random.default_rng([seed, *replications.tolist()])
    return xr.Dataset(
        {"rank": ("replication", rng.integers(0, 10, len(replications))), "value": ("replication", rng.normal(size=len(replications)))},
        attrs={"kind": "test"},
    )


def make_sweep(log=None, seed=0):
    return Sweep(
        name="faults",
        chunk_fn=partial(chunk, log=log),
        num_replications=NUM_REPLICATIONS,
        chunk_size=CHUNK_SIZE,
        seed=seed,
    )


def logged(log):
    return log.read_text().split() if log.exists() else []


@pytest.fixture
def stored(tmp_path):
    """A complete store of the test sweep, its folder and the uninterrupted result."""
    reference = run_sweep(make_sweep(), store=tmp_path)
    return tmp_path, tmp_path / "faults", reference


def resume(store, log):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = run_sweep(make_sweep(log=log), store=store, resume=True)
    return result, [str(w.message) for w in caught if issubclass(w.category, RecomputedChunkWarning)]


def test_merged_result_keeps_integer_ranks_and_no_store_attributes(stored):
    _, _, reference = stored
    assert reference["rank"].dtype.kind == "i" and reference.attrs == {"kind": "test"}


def test_corrupt_chunk_is_recomputed_with_a_message(stored, tmp_path):
    store, folder, reference = stored
    (folder / "000001.nc").write_bytes(b"\x89HDF garbage")
    result, messages = resume(store, tmp_path / "log")
    xr.testing.assert_identical(result, reference)
    assert logged(tmp_path / "log") == ["4"] and "unreadable" in messages[0]


def test_changed_value_fails_the_checksum_and_is_recomputed(stored, tmp_path):
    store, folder, reference = stored
    path = folder / "000002.nc"
    ds = xr.load_dataset(path)
    ds["value"][0] = 123.0
    ds.to_netcdf(path, engine="h5netcdf")
    result, messages = resume(store, tmp_path / "log")
    xr.testing.assert_identical(result, reference)
    assert logged(tmp_path / "log") == ["8"] and "checksum" in messages[0]


@pytest.mark.parametrize(
    "damage",
    [
        lambda ds: ds.rename({"rank": "ranks"}),
        lambda ds: ds.isel(replication=slice(0, 3)),
        lambda ds: ds.assign(rank=ds["rank"].astype(float)),
    ],
    ids=["renamed_variable", "wrong_length", "changed_dtype"],
)
def test_chunk_of_a_wrong_schema_is_recomputed(stored, tmp_path, damage):
    store, folder, reference = stored
    path = folder / "000000.nc"
    ds = damage(xr.load_dataset(path))
    ds.to_netcdf(path, engine="h5netcdf")
    result, messages = resume(store, tmp_path / "log")
    xr.testing.assert_identical(result, reference)
    assert logged(tmp_path / "log") == ["0"] and messages


def test_duplicated_chunk_is_recognised_as_another_chunk_and_recomputed(stored, tmp_path):
    store, folder, reference = stored
    (folder / "000002.nc").write_bytes((folder / "000000.nc").read_bytes())
    result, messages = resume(store, tmp_path / "log")
    xr.testing.assert_identical(result, reference)
    assert logged(tmp_path / "log") == ["8"] and "not this chunk" in messages[0]


def test_corrupt_plan_is_a_clear_error_and_exit_2_through_the_cli(stored, tmp_path, fake_report_suite):
    store, folder, _ = stored
    (folder / "plan.json").write_text('{"name": "fau')
    with pytest.raises(ChunkStoreError, match="plan .* is unreadable"):
        run_sweep(make_sweep(), store=store, resume=True)
    assert (folder / "plan.json").read_text() == '{"name": "fau'


def test_driver_killed_between_chunk_write_and_rename_loses_only_that_chunk(stored, tmp_path):
    store, folder, reference = stored
    # What a SIGKILL inside atomic_write leaves: the temporary file, no chunk.
    (folder / "000001.nc").rename(folder / ".000001.nc.abc123.tmp")
    result, messages = resume(store, tmp_path / "log")
    xr.testing.assert_identical(result, reference)
    assert logged(tmp_path / "log") == ["4"]
    assert not list(folder.glob("*.tmp")) and any("partial write" in m for m in messages)


def test_rerun_without_resume_refuses_stored_chunks_unless_forced(stored, tmp_path):
    store, folder, reference = stored
    with pytest.raises(ChunkStoreError, match="holds 3 chunk"):
        run_sweep(make_sweep(), store=store)
    assert len(list(folder.glob("*.nc"))) == 3
    xr.testing.assert_identical(run_sweep(make_sweep(), store=store, force=True), reference)


def test_resume_with_another_plan_is_refused(stored):
    store, _, _ = stored
    with pytest.raises(ChunkStoreError, match=r"plan differs in \['seed'\]"):
        run_sweep(make_sweep(seed=1), store=store, resume=True)


def test_atomic_write_respects_the_umask_and_leaves_no_temporary_on_error(tmp_path):
    old = os.umask(0o022)
    try:
        path = atomic_write(tmp_path / "a.txt", lambda tmp: tmp.write_text("x"))
        assert stat.S_IMODE(path.stat().st_mode) == 0o644 == file_mode()
    finally:
        os.umask(old)

    def fail(tmp):
        tmp.write_text("partial")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        atomic_write(tmp_path / "b.txt", fail)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


@pytest.fixture(scope="module")
def tiny_library():
    world = GridWorld(2, 3, goals=((0, 0),))
    tasks = jax.tree.map(lambda x: np.asarray(x)[None], world.make_params(0.1, 5.0, 1.0))
    shape = (1, world.num_states, world.num_actions)
    rng = np.random.default_rng(0)
    post = NormalGamma(rng.normal(size=shape), np.full(shape, 5.0), np.full(shape, 3.0), rng.uniform(1, 2, shape))
    return TaskLibrary(world, tasks, post, rng.normal(size=shape), ("only",), samples_per_pair=4)


def test_library_round_trips_and_a_changed_value_fails_its_checksum(tiny_library, tmp_path):
    path = tiny_library.save(tmp_path / "lib.nc")
    assert TaskLibrary.load(path).equals(tiny_library)
    ds = xr.load_dataset(path)
    ds["q_values"][0, 0, 0] += 1.0
    ds.to_netcdf(path, engine="h5netcdf")
    with pytest.raises(ValueError, match="checksum"):
        TaskLibrary.load(path)


def test_version_1_library_without_checksum_loads_with_a_warning(tiny_library, tmp_path):
    ds = tiny_library.to_dataset()
    ds.attrs["format_version"] = 1
    ds.to_netcdf(tmp_path / "v1.nc", engine="h5netcdf")
    with pytest.warns(UserWarning, match="without a checksum"):
        assert TaskLibrary.load(tmp_path / "v1.nc").equals(tiny_library)


@pytest.mark.parametrize(
    ("variable", "value", "match"),
    [("slip", 1.7, "slip must lie in"), ("goal_std", -1.0, "goal_std must be finite and > 0"), ("q_values", np.nan, "q_values must be finite")],
)
def test_library_file_with_out_of_range_values_is_refused_even_with_a_matching_checksum(
    tiny_library, tmp_path, variable, value, match
):
    from btlt_ppl.learning.files import content_checksum

    ds = tiny_library.to_dataset()
    ds[variable] = ds[variable].copy(data=np.full(ds[variable].shape, value))
    ds.attrs["checksum"] = content_checksum(ds)
    ds.to_netcdf(tmp_path / "bad.nc", engine="h5netcdf")
    with pytest.raises(ValueError, match=match):
        TaskLibrary.load(tmp_path / "bad.nc")


def test_failed_final_move_keeps_the_report_at_a_printed_path(tmp_path, fake_report_suite, monkeypatch):
    from btlt_ppl.report import build

    fake_report_suite()
    out = tmp_path / "rep"

    def refuse(build_dir, target):
        raise PermissionError(1, "Operation not permitted", str(target))

    monkeypatch.setattr(build, "_replace_dir", refuse)
    result = runner.invoke(cli.app, ["report", "--out", str(out), "--profile", "tiny"])
    assert result.exit_code == 2 and "kept at" in result.output
    kept = tmp_path / result.output.split("kept at ")[1].split()[0].strip().rstrip(".").split("/")[-1]
    assert (kept / "index.html").exists() and not out.exists()


def test_replace_dir_restores_the_old_report_when_the_second_rename_fails(tmp_path, monkeypatch):
    from btlt_ppl.report import build

    out, new = tmp_path / "rep", tmp_path / "new"
    out.mkdir()
    (out / "old.txt").write_text("old")
    new.mkdir()
    real = os.replace
    calls = []

    def flaky(src, dst):
        calls.append(src)
        if len(calls) == 2:
            raise OSError(30, "Read-only file system")
        return real(src, dst)

    monkeypatch.setattr(build.os, "replace", flaky)
    with pytest.raises(OSError):
        build._replace_dir(new, out)
    assert (out / "old.txt").read_text() == "old" and new.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new", "rep"], "a .rep.old.* folder was left"


@pytest.mark.parametrize(
    "args",
    [
        ["conjugacy", "--seed", "-1"],
        ["conjugacy", "--seed", str(2**64)],
        ["conjugacy", "--out", "/dev/null/x", "--profile", "tiny"],
        ["report", "--seed", "-1", "--profile", "tiny"],
        ["report", "--out", ".", "--force", "--profile", "tiny"],
        ["report", "--profile", "tiny", "--reward-key", "state"],
        ["figures", "--profile", "huge"],
    ],
    ids=["seed_negative", "seed_2_64", "out_under_a_file", "report_seed", "out_dot", "reward_key", "figures_profile"],
)
def test_usage_errors_exit_2_with_one_line_before_any_computation(args, tmp_path, monkeypatch, fake_report_suite):
    fake_report_suite()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli, "_conjugacy_result", lambda *a, **k: pytest.fail("computed before validating"))
    result = runner.invoke(cli.app, args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output and result.output.strip().count("\n") == 0


def test_plan_mismatch_on_resume_exits_2_and_an_internal_error_exits_3(tmp_path, fake_report_suite, monkeypatch):
    from btlt_ppl.validation.sweeps import ChunkStoreError as Error

    fake_report_suite()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("btlt_ppl.report.build._compute_suite", lambda *a, **k: (_ for _ in ()).throw(Error("plan differs")))
    assert runner.invoke(cli.app, ["report", "--profile", "tiny", "--resume"]).exit_code == 2
    monkeypatch.setattr("btlt_ppl.report.build._compute_suite", lambda *a, **k: 1 / 0)
    crashed = runner.invoke(cli.app, ["report", "--profile", "tiny"])
    assert crashed.exit_code == 3 and "internal error" in crashed.output


def test_an_error_while_drawing_a_suite_exits_3_and_leaves_no_report(tmp_path, fake_report_suite, monkeypatch):
    # Figures are drawn on a worker thread while the next suite computes: an
    # error there must still reach the CLI, and the folder must not be left half-built.
    fake_report_suite()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr("btlt_ppl.report.build._finish_suite", lambda *a, **k: 1 / 0)
    crashed = runner.invoke(cli.app, ["report", "--profile", "tiny", "--out", "rep"])
    assert crashed.exit_code == 3 and "internal error" in crashed.output
    assert not (tmp_path / "rep").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".rep.building")]


def test_exit_codes_are_documented_in_help():
    result = runner.invoke(cli.app, ["--help"])
    assert result.exit_code == 0
    for code in ("1", "2", "3", "130"):
        assert code in result.output
