"""Chunked sweeps: in-process, on a 2-worker LocalCluster, with a killed worker, and resumed.

Every comparison is ``xarray.testing.assert_identical``: the runner promises
bit-identical results, so there is no tolerance.

The test sweep is an exact-SBC-like kernel (normal-gamma data, conjugate
posterior, ranks of the truth among posterior draws) over two prior
strengths. It lives in this module, which the spawned workers import through
``PYTHONPATH``; ``log`` makes every completed chunk append its index to a file,
which counts computations across processes. The kill tests wait on events,
never on sleeps: a completed chunk sets a Dask ``Event`` (``event``) or writes
a byte to a pipe (``notify``), and the test blocks on it, so a loaded runner
only makes them slower, never flaky.
"""

import os
import select
import signal
import subprocess
import sys
import threading
import time
import types
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

from btlt_ppl.inference.normal_gamma import NormalGamma, posterior, reward_stats
from btlt_ppl.validation.sweeps import (
    Chunk,
    Sweep,
    SweepRunner,
    dask_client,
    plan_chunks,
    replication_keys,
    run_sweep,
)

TESTS = Path(__file__).resolve().parent
NUM_OBS, NUM_DRAWS = 5, 19
NUM_REPLICATIONS = 24
#: Bounds every wait on an event: only a hang reaches it. No test relies on how long a step takes (a
#: loaded 2-core runner took 60 s for a spawned driver to import JAX and compile its first chunk).
TIMEOUT = 600


@partial(jax.jit, static_argnames=("num_obs", "num_draws"))
def _ranks(keys, tau, num_obs, num_draws):
    prior = NormalGamma(0.0, tau, 3.0, 2.0)

    def one(key):
        key_lambda, key_mean, key_obs, key_post = jax.random.split(key, 4)
        precision = jax.random.gamma(key_lambda, prior.alpha) / prior.beta
        mean = prior.theta + jax.random.normal(key_mean) / jnp.sqrt(prior.tau * precision)
        rewards = mean + jax.random.normal(key_obs, (num_obs,)) / jnp.sqrt(precision)
        post = posterior(prior, reward_stats(rewards))
        key_l, key_m = jax.random.split(key_post)
        lam = jax.random.gamma(key_l, post.alpha, (num_draws,)) / post.beta
        m = post.theta + jax.random.normal(key_m, (num_draws,)) / jnp.sqrt(post.tau * lam)
        return jnp.sum(m < mean), post.theta

    return jax.vmap(one)(keys)


def sbc_chunk(tau, replications, seed, log=None, delay=0.0, interrupt_at=None, event=None, notify=None):
    """Ranks of M and the posterior mean per replication; log the chunk once computed.

    ``interrupt_at``: raise ``KeyboardInterrupt`` (a Ctrl-C) in the chunk that
    starts at that replication, of the first setting. Once computed, a chunk
    sets the Dask ``Event`` named ``event`` and writes one byte to the file
    descriptor ``notify``.
    """
    if interrupt_at == replications[0] and tau == 0.5:
        raise KeyboardInterrupt
    rank, theta = _ranks(replication_keys(seed, jnp.asarray(replications)), tau, NUM_OBS, NUM_DRAWS)
    time.sleep(delay)
    if log is not None:
        with open(log, "a") as f:
            f.write(f"{tau} {int(replications[0])}\n")
    if event is not None:
        from distributed import Event

        Event(event).set()
    if notify is not None:
        os.write(notify, b"x")
    return xr.Dataset(
        {"rank": ("replication", np.asarray(rank)), "theta": ("replication", np.asarray(theta))},
        attrs={"num_draws": NUM_DRAWS},
    )


def make_sweep(
    chunk_size=8,
    num_replications=NUM_REPLICATIONS,
    log=None,
    delay=0.0,
    seed=3,
    interrupt_at=None,
    event=None,
    notify=None,
):
    return Sweep(
        name="sbc_test",
        chunk_fn=partial(sbc_chunk, log=log, delay=delay, interrupt_at=interrupt_at, event=event, notify=notify),
        num_replications=num_replications,
        chunk_size=chunk_size,
        seed=seed,
        settings=(0.5, 2.0),
        setting_dim="tau",
        config={"num_obs": NUM_OBS, "num_draws": NUM_DRAWS},
    )


def logged(log: Path) -> list[str]:
    return log.read_text().splitlines() if log.exists() else []


@pytest.fixture(scope="module")
def reference():
    return run_sweep(make_sweep(chunk_size=NUM_REPLICATIONS))


@pytest.fixture(scope="module")
def client():
    # Dask is the optional extra btlt-ppl[dask]; the in-process runner needs none of it.
    pytest.importorskip("distributed", reason="the cluster tests need pip install 'btlt-ppl[dask]'")
    path = os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])
    with dask_client(local_workers=2, env={"PYTHONPATH": path}) as client:
        client.wait_for_workers(2, timeout=TIMEOUT)
        yield client


def test_plan_chunks_covers_every_replication_once_and_pads_only_the_last():
    chunks = plan_chunks(10, 4, num_settings=2)
    assert [c.index for c in chunks] == list(range(6))
    assert [(c.setting, c.start, c.num_valid) for c in chunks[:3]] == [
        (0, 0, 4),
        (0, 4, 4),
        (0, 8, 2),
    ]
    assert chunks[3] == Chunk(index=3, setting=1, start=0, num_valid=4)


def test_replication_key_depends_only_on_the_seed_and_its_index():
    whole = jax.random.key_data(replication_keys(3, jnp.arange(10)))
    part = jax.random.key_data(replication_keys(3, jnp.arange(6, 10)))
    np.testing.assert_array_equal(whole[6:], part)
    assert not np.array_equal(whole, jax.random.key_data(replication_keys(4, jnp.arange(10))))


def test_merged_result_is_labelled_by_replication_and_setting(reference):
    assert reference.sizes == {"tau": 2, "replication": NUM_REPLICATIONS}
    np.testing.assert_array_equal(reference.replication, np.arange(NUM_REPLICATIONS))
    assert list(reference.tau.values) == [0.5, 2.0]
    assert reference.attrs == {"num_draws": NUM_DRAWS}
    # Not a constant: the settings and replications really differ.
    assert reference.theta.std() > 0 and not np.array_equal(reference.theta[0], reference.theta[1])


@pytest.mark.parametrize("chunk_size", [5, 8])
def test_result_is_identical_whatever_the_chunking(reference, chunk_size):
    xr.testing.assert_identical(run_sweep(make_sweep(chunk_size=chunk_size)), reference)


def test_stored_result_is_identical_to_the_in_memory_one(reference, tmp_path):
    xr.testing.assert_identical(run_sweep(make_sweep(chunk_size=8), store=tmp_path), reference)
    assert sorted(p.name for p in (tmp_path / "sbc_test").iterdir()) == [f"{i:06d}.nc" for i in range(6)] + [
        "plan.json"
    ]


def test_local_cluster_of_two_workers_equals_in_process_run(client, reference, tmp_path):
    log = tmp_path / "log"
    result = run_sweep(make_sweep(log=log), client=client, store=tmp_path / "chunks")
    xr.testing.assert_identical(result, reference)
    assert sorted(logged(log)) == sorted(set(logged(log))) and len(logged(log)) == 6
    assert len(set(client.run(os.getpid).values())) == 2


def test_killed_worker_is_replaced_and_the_result_is_unchanged(client, reference, tmp_path):
    from distributed import Event

    log, name = tmp_path / "log", f"chunk-done-{tmp_path.name}"
    sweep = make_sweep(chunk_size=4, log=log, delay=0.25, event=name)
    box = {}
    thread = threading.Thread(target=lambda: box.update(result=run_sweep(sweep, client=client)))
    thread.start()
    # Block until a worker has finished a chunk: the cluster is up and computing.
    assert Event(name, client=client).wait(TIMEOUT), "no chunk finished on the cluster"
    victim = next(iter(client.run(os.getpid).values()))
    os.kill(victim, signal.SIGKILL)
    thread.join(TIMEOUT)
    assert not thread.is_alive(), "the sweep did not finish after a worker was killed"
    xr.testing.assert_identical(box["result"], reference)
    assert len(logged(log)) < 2 * 12, "killed worker: far more recomputation than the chunks it held"
    client.wait_for_workers(2, timeout=TIMEOUT)
    assert victim not in client.run(os.getpid).values()


_DRIVER = """
import sys
sys.path.insert(0, {tests!r})
import jax
jax.config.update("jax_enable_x64", True)
from test_distributed import make_sweep
from btlt_ppl.validation.sweeps import run_sweep
run_sweep(make_sweep(chunk_size=4, log={log!r}, delay=0.3, notify={notify}), store={store!r})
"""


def wait_for_bytes(fd: int, count: int) -> None:
    """Block until ``count`` bytes arrive on ``fd`` (each one a computed chunk); fail after TIMEOUT s of silence."""
    received = 0
    while received < count:
        ready, _, _ = select.select([fd], [], [], TIMEOUT)
        assert ready, f"the driver went silent after {received} chunks"
        data = os.read(fd, count - received)
        assert data, f"the driver ended after {received} chunks, before it could be interrupted"
        received += len(data)


def test_killed_driver_resumes_without_recomputing_a_stored_chunk(reference, tmp_path):
    log, store = tmp_path / "log", tmp_path / "chunks"
    read_end, write_end = os.pipe()
    script = _DRIVER.format(tests=str(TESTS), log=str(log), store=str(store), notify=write_end)
    driver = subprocess.Popen([sys.executable, "-c", script], pass_fds=(write_end,))
    os.close(write_end)
    # In-process chunks run in order, each stored before the next starts: the
    # fourth computed chunk means three are on disk.
    wait_for_bytes(read_end, 4)
    driver.send_signal(signal.SIGKILL)
    os.close(read_end)
    driver.wait(TIMEOUT)
    stored = {p.name for p in (store / "sbc_test").glob("*.nc")}
    before = logged(log)
    assert 3 <= len(stored) < 12

    result = run_sweep(make_sweep(chunk_size=4, log=log), store=store, resume=True)
    xr.testing.assert_identical(result, reference)
    resumed = logged(log)[len(before) :]
    assert len(resumed) == 12 - len(stored), "resume recomputed a stored chunk or skipped a missing one"
    # At most the chunk in flight when the driver died is computed twice.
    assert len(set(before) & set(resumed)) <= 1
    assert len(set(before) | set(resumed)) == 12


def test_resume_refuses_a_different_plan(tmp_path):
    run_sweep(make_sweep(num_replications=8), store=tmp_path)
    with pytest.raises(ValueError, match="plan differs in \\['seed'\\]"):
        run_sweep(make_sweep(num_replications=8, seed=4), store=tmp_path, resume=True)


def test_unreadable_chunk_is_recomputed_on_resume(reference, tmp_path):
    log = tmp_path / "log"
    run_sweep(make_sweep(chunk_size=8), store=tmp_path / "s")
    (tmp_path / "s" / "sbc_test" / "000001.nc").write_bytes(b"truncated")
    result = SweepRunner(store=tmp_path / "s", resume=True)(make_sweep(chunk_size=8, log=log))
    xr.testing.assert_identical(result, reference)
    assert logged(log) == ["0.5 8"]


@pytest.mark.parametrize(
    ("change", "error", "match"),
    [
        ({"num_replications": 0}, ValueError, "num_replications must be an integer >= 1"),
        ({"chunk_size": 2.5}, ValueError, "chunk_size must be an integer >= 1"),
        ({"name": "../x"}, ValueError, "sweep name"),
        ({"settings": ()}, ValueError, "settings must be None or a non-empty"),
        ({"chunk_fn": 3}, TypeError, "chunk_fn must be callable"),
    ],
)
def test_bad_sweeps_are_rejected_before_any_chunk_runs(change, error, match):
    with pytest.raises(error, match=match):
        run_sweep(make_sweep()._replace(**change))


def test_resume_without_a_store_and_two_executors_are_rejected():
    with pytest.raises(ValueError, match="needs a store"):
        run_sweep(make_sweep(), resume=True)
    with pytest.raises(ValueError, match="not both"), dask_client("tcp://127.0.0.1:1", 2):
        pass


def test_chunk_of_the_wrong_length_is_reported():
    sweep = make_sweep()._replace(chunk_fn=lambda s, r, seed: xr.Dataset({"x": ("replication", np.zeros(3))}))
    with pytest.raises(ValueError, match="replication of length 8"):
        run_sweep(sweep)


def _sweep_suite(log, interrupt_at=None):
    """A report suite whose ``run`` takes a runner and runs the test sweep through it."""
    from btlt_ppl.validation.results import make_result

    def run(profile, seed=0, progress=True, runner=None):
        ds = runner(make_sweep(chunk_size=4, log=log, interrupt_at=interrupt_at))
        return make_result("sweep", dict(ds.data_vars), {"ran": True}, {}, coords=ds.coords)

    sizes = {profile: {} for profile in ("tiny", "quick", "paper")}
    return types.SimpleNamespace(
        SIZES=sizes, TITLE="sweep", run=run, plot=lambda result: {}, describe=lambda result: "<p>sweep</p>"
    )


def test_interrupted_report_resumes_from_its_chunk_store(reference, tmp_path, monkeypatch):
    from btlt_ppl.report import build as report
    from btlt_ppl.validation.registry import SuiteEntry
    from btlt_ppl.validation.results import load_result

    log, out = tmp_path / "log", tmp_path / "report"
    monkeypatch.setattr(report, "SUITES", (SuiteEntry("sweep", "sweep_suite", runner=True),))
    monkeypatch.setitem(sys.modules, "sweep_suite", _sweep_suite(log, interrupt_at=12))
    with pytest.raises(KeyboardInterrupt):
        report.build_report(out, profile="tiny", progress=False)
    store = tmp_path / ".report.chunks" / "sbc_test"
    assert not out.exists() and len(list(store.glob("*.nc"))) == 3 == len(logged(log))

    monkeypatch.setitem(sys.modules, "sweep_suite", _sweep_suite(log))
    report.build_report(out, profile="tiny", progress=False, resume=True)
    assert len(logged(log)) == 12 and len(set(logged(log))) == 12, "a stored chunk was recomputed"
    assert not store.parent.exists(), "the chunk store outlived the complete report"
    saved = load_result(out / "sweep.nc")
    xr.testing.assert_identical(saved[list(reference.data_vars)].drop_attrs(), reference.drop_attrs())


def test_report_refuses_two_clusters():
    from btlt_ppl.report import ReportError, build_report

    with pytest.raises(ReportError, match="not both"):
        build_report("unused", scheduler="tcp://127.0.0.1:1", dask_local=2)
