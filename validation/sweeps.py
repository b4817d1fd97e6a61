r"""Chunked sweeps, run in-process or as Dask tasks, resumable from disk.

A *sweep* is a grid of settings times :math:`N` replications. It is split into
chunks of ``chunk_size`` replications of one setting; each chunk is one call of
the sweep's ``chunk_fn`` (one jitted, vmapped kernel of about 100 ms or more,
so that scheduler overhead stays small) that returns an
:class:`xarray.Dataset` over the dimension ``replication``. The chunks are
merged, in chunk order, into one Dataset over ``replication`` (and the
sweep's ``setting_dim``).

Reproducibility. Replication :math:`j` of seed :math:`s` uses the key

.. math::

    k_j = \mathrm{fold\_in}(\mathrm{key}(s), j)

(:func:`replication_keys`), which depends on neither the chunking, nor the
number of workers, nor the order in which chunks finish. The last chunk is
padded to ``chunk_size`` with replications past :math:`N`, computed and
dropped, so every chunk of a sweep has one shape and a worker compiles the
kernel once; with per-replication keys and a vmapped kernel, whose
replications do not interact, the merged result is bit-identical whatever the
executor, the number of workers and (for the kernels tested) the chunk size.

Executors. ``client=None`` runs the chunks one after the other in this
process (the default: no cluster, no Dask import). A
:class:`distributed.Client` (:func:`dask_client`, from a scheduler address or
a :func:`local_cluster` of single-threaded worker processes) runs each chunk
as a Dask task. The JAX pitfalls are avoided: workers are spawned, never
forked after JAX is imported; each runs one thread with XLA's multi-threaded
Eigen off, so the workers of a machine do not fight over its cores; the
driver's float64 setting is applied in every worker before its first
chunk; and ``chunk_fn`` must be an importable module-level function (or a
:func:`functools.partial` of one), pickled by reference, so its ``jit`` cache
survives from chunk to chunk: one compilation per worker.

Fault tolerance and resume. A worker killed in mid-run is restarted by its
nanny and Dask re-runs its chunks; since a chunk's result is a function of its
replications alone, the merged result is unchanged. With ``store``, every chunk
is written to ``store/<sweep>/<index>.nc`` (atomically: a temporary file,
fsynced, then a rename) by the driver as soon as it arrives, beside
``plan.json``, the sweep's plan (written the same way). Each chunk carries its
identity (plan token, index, first replication, length), its schema (every
variable's dims and dtype, coordinates included) and a content checksum.
``resume=True`` reloads a stored chunk only when all of them check out, and
its schema is that of the sweep's other chunks; any other chunk is recomputed,
with a :class:`RecomputedChunkWarning` that says why, and leftover temporary
files are removed. So a crashed or interrupted driver loses at most the
chunks in flight, and nothing is merged unchecked. A store folder holding
chunks is refused without ``resume`` (or ``force``, which discards them), and
an unreadable plan or a plan of other settings raises :class:`ChunkStoreError`.

Dask is an optional dependency (``pip install btlt-ppl[dask]``); only
:func:`local_cluster` and :func:`dask_client` import it.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import warnings
from collections.abc import Callable, Hashable, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np
import xarray as xr

from btlt_ppl.inference.checks import check_count
from btlt_ppl.learning.files import atomic_write, content_checksum

__all__ = [
    "WORKER_ENV",
    "Chunk",
    "ChunkStoreError",
    "RecomputedChunkWarning",
    "Sweep",
    "SweepRunner",
    "dask_client",
    "local_cluster",
    "plan_chunks",
    "replication_keys",
    "run_sweep",
]

#: Environment of spawned workers: one XLA thread (a worker is one core).
#: :func:`local_cluster` adds the driver's own ``XLA_FLAGS`` in front, so
#: that workers compile as the driver does and a chunk's bits do not depend
#: on where it ran.
WORKER_ENV = {
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
    "OMP_NUM_THREADS": "1",
}
_ENGINE = "h5netcdf"
_PLAN = "plan.json"
_CHUNK_ATTR = "btlt_chunk"
_CHECKSUM_ATTR = "btlt_chunk_checksum"


class ChunkStoreError(ValueError):
    """A chunk store that cannot be used as asked: an unreadable or different plan, chunks left without resume."""


class RecomputedChunkWarning(UserWarning):
    """A stored chunk failed a check on resume and is recomputed."""


class Sweep(NamedTuple):
    """A sweep: ``chunk_fn`` over ``settings`` times ``num_replications`` replications.

    Attributes
    ----------
    name : str
        Names the sweep's folder in the chunk store (letters, digits, ``_-.``).
    chunk_fn : callable
        ``chunk_fn(setting, replications, seed) -> xarray.Dataset`` whose
        variables have a leading dimension ``replication`` of
        ``len(replications)``; ``replications`` is an int64 array of global
        replication indices, to be turned into keys with
        :func:`replication_keys`. Must be picklable by reference for Dask (a
        module-level function or a ``functools.partial`` of one).
    num_replications : int
        :math:`N` per setting.
    chunk_size : int
        Replications per chunk.
    seed : int
        The root seed :math:`s`.
    settings : sequence of hashable, optional
        Values passed to ``chunk_fn`` as ``setting``; ``None`` (default) is one
        setting, ``None``, and no setting dimension.
    setting_dim : str
        Dimension (with ``settings`` as coordinate) along which the settings'
        results are concatenated.
    config : dict, optional
        JSON-serialisable configuration of ``chunk_fn`` (sizes, priors, ...),
        recorded in the plan so that a resume with a different configuration
        is refused.
    """

    name: str
    chunk_fn: Callable
    num_replications: int
    chunk_size: int
    seed: int = 0
    settings: Sequence[Hashable] | None = None
    setting_dim: str = "setting"
    config: dict | None = None


class Chunk(NamedTuple):
    """One chunk: ``chunk_size`` replications ``start, start + 1, ...`` of ``settings[setting]``.

    ``num_valid`` of them (fewer only in the last chunk of a setting) are
    kept; the rest pad the chunk to its common shape.
    """

    index: int
    setting: int
    start: int
    num_valid: int


def _check_sweep(sweep: Sweep) -> None:
    if not isinstance(sweep, Sweep):
        raise TypeError(f"sweep must be a Sweep; got {type(sweep).__name__}")
    if (
        not sweep.name
        or not all(c.isalnum() or c in "_-." for c in sweep.name)
        or sweep.name[0] == "."
    ):
        raise ValueError(
            f"sweep name must be non-empty letters, digits and _-. (not a leading .); got {sweep.name!r}"
        )
    if not callable(sweep.chunk_fn):
        raise TypeError(f"chunk_fn must be callable; got {type(sweep.chunk_fn).__name__}")
    check_count("num_replications", sweep.num_replications, 1)
    check_count("chunk_size", sweep.chunk_size, 1)
    check_count("seed", sweep.seed, 0)
    if sweep.settings is not None and len(sweep.settings) == 0:
        raise ValueError("settings must be None or a non-empty sequence")


def plan_chunks(num_replications: int, chunk_size: int, num_settings: int = 1) -> tuple[Chunk, ...]:
    r"""The chunks of a sweep, setting-major: :math:`\lceil N / \text{chunk\_size} \rceil` per setting.

    Raises
    ------
    ValueError
        When a size is not an integer >= 1.
    """
    n = check_count("num_replications", num_replications, 1)
    size = check_count("chunk_size", chunk_size, 1)
    num_settings = check_count("num_settings", num_settings, 1)
    starts = range(0, n, size)
    return tuple(
        Chunk(index=s * len(starts) + c, setting=s, start=start, num_valid=min(size, n - start))
        for s in range(num_settings)
        for c, start in enumerate(starts)
    )


def replication_keys(seed, replications):
    r"""Keys :math:`k_j = \mathrm{fold\_in}(\mathrm{key}(s), j)` of global replication indices ``replications``.

    ``seed`` is an integer :math:`s` or a typed key, used as the root itself
    (a suite folds in its own tag to keep its stream apart from other
    suites'). Jittable. A replication's key is a function of the root and its
    own index only, so no chunking of the replications changes it.
    """
    is_key = jax.dtypes.issubdtype(getattr(seed, "dtype", None), jax.dtypes.prng_key)
    root = seed if is_key else jax.random.key(seed)
    return jax.vmap(lambda j: jax.random.fold_in(root, j))(replications)


def _replications(chunk: Chunk, chunk_size: int) -> np.ndarray:
    return np.arange(chunk.start, chunk.start + chunk_size, dtype=np.int64)


def _compute(sweep: Sweep, chunk: Chunk) -> xr.Dataset:
    setting = None if sweep.settings is None else sweep.settings[chunk.setting]
    replications = _replications(chunk, sweep.chunk_size)
    ds = sweep.chunk_fn(setting, replications, sweep.seed)
    if not isinstance(ds, xr.Dataset) or ds.sizes.get("replication") != sweep.chunk_size:
        raise ValueError(
            f"chunk_fn of sweep {sweep.name!r} must return a Dataset with dimension replication of "
            f"length {sweep.chunk_size}; got {type(ds).__name__} with sizes {dict(getattr(ds, 'sizes', {}))}"
        )
    return ds.isel(replication=slice(0, chunk.num_valid)).assign_coords(
        replication=replications[: chunk.num_valid]
    )


def _compute_on_worker(sweep: Sweep, chunk: Chunk, x64: bool) -> xr.Dataset:
    # A worker process starts in JAX's default precision; give it the driver's.
    jax.config.update("jax_enable_x64", x64)
    return _compute(sweep, chunk)


def _plan(sweep: Sweep) -> dict:
    fn = sweep.chunk_fn
    base = getattr(fn, "func", fn)
    return {
        "name": sweep.name,
        "chunk_fn": f"{getattr(base, '__module__', '')}.{getattr(base, '__qualname__', repr(base))}",
        "num_replications": int(sweep.num_replications),
        "chunk_size": int(sweep.chunk_size),
        "seed": int(sweep.seed),
        "settings": None if sweep.settings is None else [str(s) for s in sweep.settings],
        "config": json.loads(json.dumps(sweep.config or {}, sort_keys=True, default=str)),
    }


def _chunk_path(folder: Path, chunk: Chunk) -> Path:
    return folder / f"{chunk.index:06d}.nc"


def _token(plan: dict) -> str:
    return hashlib.sha1(json.dumps(plan, sort_keys=True).encode()).hexdigest()[:12]


def _schema(ds: xr.Dataset) -> dict:
    """Every variable's (coordinates included) dims and dtype kind and size; the replication length apart."""
    return {
        name: {"dims": list(ds[name].dims), "dtype": ds[name].dtype.str if ds[name].dtype.kind not in "OUS" else "str",
               "shape": [None if d == "replication" else int(n) for d, n in zip(ds[name].dims, ds[name].shape)]}
        for name in sorted(ds.variables)
    }


def _read_plan(plan_file: Path) -> dict:
    try:
        plan = json.loads(plan_file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ChunkStoreError(
            f"the chunk store's plan {plan_file} is unreadable ({err}); "
            "rerun with --force (force=True) to discard its chunks and start afresh"
        ) from None
    if not isinstance(plan, dict):
        raise ChunkStoreError(f"the chunk store's plan {plan_file} is not a JSON object; rerun with --force")
    return plan


def _remove_temporaries(folder: Path) -> None:
    for tmp in folder.glob("*.tmp"):
        warnings.warn(f"removing {tmp}, a partial write of an interrupted run", RecomputedChunkWarning, stacklevel=3)
        tmp.unlink(missing_ok=True)


def _prepare_store(store, sweep: Sweep, resume: bool, force: bool = False) -> Path | None:
    """The sweep's chunk folder, checked for ``resume``; a fresh one otherwise.

    Raises
    ------
    ChunkStoreError
        For ``resume`` without a store, an unreadable plan or one of other
        settings, or (neither ``resume`` nor ``force``) a folder holding chunks.
    """
    if store is None:
        if resume:
            raise ChunkStoreError("resume=True needs a store folder to resume from")
        return None
    folder = Path(store) / sweep.name
    plan = _plan(sweep)
    plan_file = folder / _PLAN
    if resume and plan_file.exists():
        old = _read_plan(plan_file)
        if old != plan:
            changed = sorted(k for k in set(plan) | set(old) if old.get(k) != plan.get(k))
            raise ChunkStoreError(
                f"cannot resume sweep {sweep.name!r} from {folder}: its plan differs in {changed}; "
                "run with the same settings, or with --force (force=True) to start it afresh"
            )
        _remove_temporaries(folder)
        return folder
    if folder.exists() and not force:
        stored = sorted(folder.glob("*.nc"))
        if stored:
            raise ChunkStoreError(
                f"{folder} holds {len(stored)} chunk(s) of an earlier, unfinished run; pass --resume "
                "(resume=True) to reuse them or --force (force=True) to discard them"
            )
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    atomic_write(plan_file, lambda tmp: tmp.write_text(json.dumps(plan, indent=1, sort_keys=True)))
    return folder


def _load_chunk(path: Path, chunk: Chunk, token: str) -> xr.Dataset | None:
    """A stored chunk that passes every check, or ``None`` (with a warning when one was there) to recompute it."""
    if not path.exists():
        return None

    def reject(why: str) -> None:
        warnings.warn(f"recomputing chunk {path}: {why}", RecomputedChunkWarning, stacklevel=3)
        path.unlink(missing_ok=True)

    try:
        ds = xr.load_dataset(path, engine=_ENGINE)
    except Exception as err:  # noqa: BLE001 (h5py/h5netcdf raise many types for a damaged file)
        return reject(f"unreadable ({type(err).__name__}: {err})")
    try:
        meta = json.loads(ds.attrs[_CHUNK_ATTR])
    except (KeyError, TypeError, json.JSONDecodeError):
        return reject("it carries no chunk identity")
    expected = {"token": token, "index": chunk.index, "start": chunk.start, "num_valid": chunk.num_valid}
    wrong = sorted(k for k in expected if meta.get(k) != expected[k])
    if wrong:
        return reject(f"it is not this chunk of this plan ({', '.join(f'{k}={meta.get(k)!r}' for k in wrong)})")
    if ds.attrs.get(_CHECKSUM_ATTR) != content_checksum(ds, _CHECKSUM_ATTR):
        return reject("its content fails the checksum")
    if meta.get("schema") != _schema(ds):
        return reject("its variables, dims or dtypes differ from the schema it was written with")
    replication = ds["replication"].values if "replication" in ds.variables else None
    start = chunk.start
    if replication is None or not np.array_equal(replication, np.arange(start, start + chunk.num_valid)):
        return reject(f"its replications are not {start} .. {start + chunk.num_valid - 1}")
    return _strip(ds)


def _strip(ds: xr.Dataset) -> xr.Dataset:
    """The chunk as ``chunk_fn`` returned it, without the store's attributes."""
    ds.attrs.pop(_CHUNK_ATTR, None)
    ds.attrs.pop(_CHECKSUM_ATTR, None)
    return ds


def _save_chunk(ds: xr.Dataset, path: Path, chunk: Chunk, token: str) -> xr.Dataset:
    """Write ``ds`` atomically with its identity, schema and checksum; return what a resumed run would read back."""
    ds = ds.copy()
    ds.attrs[_CHUNK_ATTR] = json.dumps(
        {"token": token, "index": chunk.index, "start": chunk.start, "num_valid": chunk.num_valid,
         "schema": _schema(ds)}
    )
    ds.attrs[_CHECKSUM_ATTR] = content_checksum(ds, _CHECKSUM_ATTR)
    atomic_write(path, lambda tmp: ds.to_netcdf(tmp, engine=_ENGINE))
    return _strip(xr.load_dataset(path, engine=_ENGINE))


def _check_schemas(sweep: Sweep, chunks: tuple[Chunk, ...], results: dict[int, xr.Dataset]) -> None:
    """Raise unless every chunk has one schema (the merge would otherwise fill with NaN or change dtypes)."""
    reference = _schema(results[chunks[0].index])
    for chunk in chunks:
        ds = results[chunk.index]
        if ds.sizes.get("replication") != chunk.num_valid:
            raise ChunkStoreError(
                f"chunk {chunk.index} of sweep {sweep.name!r} has {ds.sizes.get('replication')} replications, "
                f"not {chunk.num_valid}"
            )
        schema = _schema(ds)
        if schema != reference:
            changed = sorted(k for k in set(schema) | set(reference) if schema.get(k) != reference.get(k))
            raise ChunkStoreError(
                f"chunk {chunk.index} of sweep {sweep.name!r} differs from chunk {chunks[0].index} in {changed}: "
                "chunk_fn returned another schema; rerun with --force (force=True) to recompute every chunk"
            )


def _merge(sweep: Sweep, chunks: tuple[Chunk, ...], results: dict[int, xr.Dataset]) -> xr.Dataset:
    _check_schemas(sweep, chunks, results)
    per_setting = []
    for s in range(1 if sweep.settings is None else len(sweep.settings)):
        parts = [results[c.index] for c in chunks if c.setting == s]
        per_setting.append(xr.concat(parts, dim="replication") if len(parts) > 1 else parts[0])
    if sweep.settings is None:
        return per_setting[0]
    return xr.concat(per_setting, dim=sweep.setting_dim).assign_coords(
        {sweep.setting_dim: list(sweep.settings)}
    )


def run_sweep(
    sweep: Sweep, client=None, store=None, resume: bool = False, progress: bool = False, force: bool = False
) -> xr.Dataset:
    """Run every chunk of ``sweep`` and merge the results in chunk order.

    Parameters
    ----------
    sweep : Sweep
        What to run.
    client : distributed.Client, optional
        Run the chunks as Dask tasks on its cluster; ``None`` (default) runs
        them in this process, in order.
    store : path, optional
        Chunk store: each chunk is written to ``store/<sweep.name>/<index>.nc``
        as it arrives, with its identity, schema and checksum.
    resume : bool
        Reuse the chunks of ``store`` written under the same plan (name,
        chunk function, sizes, seed, settings, config) that pass every check;
        compute only the others.
    progress : bool
        Show a progress bar over the chunks.
    force : bool
        Without ``resume``, discard the chunks an earlier run left in ``store``
        (refused otherwise).

    Returns
    -------
    xarray.Dataset
        The chunks concatenated over ``replication`` (coordinate
        ``0 .. N - 1``), then, with ``settings``, over ``setting_dim``. With a
        store, every chunk is the one read back from its file, so a fresh and a
        resumed run return identical Datasets.

    Raises
    ------
    ChunkStoreError
        For ``resume`` without ``store``, an unreadable stored plan, a resume
        whose plan differs from the stored one, chunks left in ``store``
        without ``resume`` or ``force``, or chunks of different schemas.
    ValueError
        For a malformed sweep or a chunk of the wrong shape.
    TypeError
        When ``sweep`` is not a :class:`Sweep`.
    """
    from tqdm.auto import tqdm

    _check_sweep(sweep)
    num_settings = 1 if sweep.settings is None else len(sweep.settings)
    chunks = plan_chunks(sweep.num_replications, sweep.chunk_size, num_settings)
    folder = _prepare_store(store, sweep, resume, force)
    token = _token(_plan(sweep))
    results = {}
    if folder is not None and resume:
        for chunk in chunks:
            ds = _load_chunk(_chunk_path(folder, chunk), chunk, token)
            if ds is not None:
                results[chunk.index] = ds
    todo = [c for c in chunks if c.index not in results]

    def finish(chunk, ds):
        results[chunk.index] = ds if folder is None else _save_chunk(ds, _chunk_path(folder, chunk), chunk, token)
        bar.update()

    with tqdm(
        total=len(chunks), initial=len(results), desc=sweep.name, disable=not progress
    ) as bar:
        if client is None:
            for chunk in todo:
                finish(chunk, _compute(sweep, chunk))
        else:
            _run_on_client(client, sweep, todo, finish)
    return _merge(sweep, chunks, results)


def _run_on_client(client, sweep: Sweep, todo: list[Chunk], finish) -> None:
    from distributed import as_completed

    x64 = bool(jax.config.jax_enable_x64)
    token = _token(_plan(sweep))
    futures = {
        client.submit(
            _compute_on_worker,
            sweep,
            chunk,
            x64,
            key=f"btlt-{sweep.name}-{token}-{chunk.index}",
            pure=False,
        ): chunk
        for chunk in todo
    }
    try:
        for future in as_completed(futures):
            finish(futures[future], future.result())
            future.release()
    finally:
        # On an error or Ctrl-C, do not leave the cluster computing chunks nobody collects.
        client.cancel([f for f in futures if not f.done()])


def local_cluster(n_workers: int, env: dict | None = None, **kwargs):
    """A ``LocalCluster`` of ``n_workers`` spawned, single-threaded worker processes on loopback.

    Each worker runs under a nanny (which restarts it when it dies) with
    :data:`WORKER_ENV` plus ``env``, its ``XLA_FLAGS`` after this process's
    own (the same compiler settings, hence the same bits as an in-process
    run); ``kwargs`` go to :class:`distributed.LocalCluster`.
    """
    import dask
    from distributed import LocalCluster

    check_count("n_workers", n_workers, 1)
    # Forking a process that has imported JAX can deadlock XLA's threads: spawn.
    with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}):
        return LocalCluster(
            n_workers=int(n_workers),
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            env={**WORKER_ENV, "XLA_FLAGS": _worker_xla_flags(), **(env or {})},
            **kwargs,
        )


def _worker_xla_flags() -> str:
    """:data:`WORKER_ENV`'s ``XLA_FLAGS`` after this process's own."""
    return f"{os.environ.get('XLA_FLAGS', '')} {WORKER_ENV['XLA_FLAGS']}".strip()


@contextmanager
def dask_client(
    scheduler: str | None = None, local_workers: int | None = None, env: dict | None = None
):
    """Yield a ``distributed.Client``, or ``None`` for in-process runs; close what it started.

    ``scheduler`` connects to a running scheduler (``"tcp://host:8786"``);
    ``local_workers`` starts a :func:`local_cluster` of that many workers
    (``env`` adds to their environment); neither yields ``None``.

    Raises
    ------
    ValueError
        When both are given.
    ImportError
        When Dask is not installed (``pip install btlt-ppl[dask]``).
    """
    if scheduler is not None and local_workers is not None:
        raise ValueError("give scheduler or local_workers, not both")
    if scheduler is None and local_workers is None:
        yield None
        return
    try:
        from distributed import Client
    except ImportError as err:
        raise ImportError("Dask is an optional extra: pip install 'btlt-ppl[dask]'") from err
    if scheduler is not None:
        with Client(scheduler) as client:
            yield client
        return
    with local_cluster(local_workers, env=env) as cluster, Client(cluster) as client:
        yield client


class SweepRunner(NamedTuple):
    """How a suite runs its sweeps: ``runner(sweep) -> Dataset`` (:func:`run_sweep` with these options).

    The default runs in-process, keeps nothing on disk and shows no progress.
    """

    client: object = None
    store: Path | None = None
    resume: bool = False
    progress: bool = False
    force: bool = False

    def __call__(self, sweep: Sweep) -> xr.Dataset:
        return run_sweep(sweep, self.client, self.store, self.resume, self.progress, self.force)
