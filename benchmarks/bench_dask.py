"""Throughput of a chunked threshold sweep in-process and on a 2-worker LocalCluster; prints one JSON object.

Measured in one run, on the threshold suite's own sweep
(:mod:`btlt_ppl.validation.thresholds`, ``--runs-per-task`` runs of each of the
14 targets, ``--runs-per-chunk`` runs per chunk, ``--steps`` world steps):

- ``in_process``: the sweep through the default in-process runner, after one
  untimed run that builds the library and compiles the kernels;
- ``local_cluster``: the same sweep on ``--workers`` spawned single-threaded
  workers, after an untimed run that does the same on every worker (startup
  is reported apart, as ``cluster_start_seconds`` and ``cluster_warmup_seconds``);
- ``identical``: whether both results are equal (they must be);
- ``paper_chunk_seconds``: one chunk of the paper profile (8 runs of 20,000
  steps, one target), timed in-process after a compiling call
  (``--no-paper`` skips it).

``paper_estimate`` then estimates the paper-profile threshold suite on a
32-worker cluster: :math:`\\lceil C / W \\rceil` waves of one chunk each, for
:math:`C = 14 \\cdot 32 / 8 = 56` chunks and :math:`W = 32` workers, plus the
per-worker warm-up measured here; the arithmetic is in the output. Other suites
are not chunked yet and are not part of the estimate.

Usage: ``python benchmarks/bench_dask.py [--workers 2] [--runs-per-task 4]
[--runs-per-chunk 2] [--steps 3000] [--no-paper]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np
import xarray as xr

from btlt_ppl.validation import thresholds
from btlt_ppl.validation.sweeps import SweepRunner, dask_client

PAPER = thresholds.SIZES["paper"]
PAPER_WORKERS = 32


class TimedRunner:
    """Wraps a runner and records the wall time and the shape of the last sweep it ran."""

    def __init__(self, runner):
        self.runner = runner
        self.seconds = math.nan
        self.num_chunks = 0

    def __call__(self, sweep):
        start = time.perf_counter()
        result = self.runner(sweep)
        self.seconds = time.perf_counter() - start
        num_settings = 1 if sweep.settings is None else len(sweep.settings)
        self.num_chunks = num_settings * math.ceil(sweep.num_replications / sweep.chunk_size)
        return result


def sweep_seconds(runner, sizes: dict) -> tuple[float, int, xr.Dataset]:
    """``(seconds, chunks, result)`` of the threshold suite's sweep, the suite's own reductions excluded."""
    timed = TimedRunner(runner)
    result = thresholds.run("tiny", progress=False, runner=timed, **sizes)
    return timed.seconds, timed.num_chunks, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--runs-per-task", type=int, default=4)
    parser.add_argument("--runs-per-chunk", type=int, default=2)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--no-paper", action="store_true", help="skip the paper-size chunk")
    args = parser.parse_args()
    sizes = {
        "runs_per_task": args.runs_per_task,
        "runs_per_chunk": args.runs_per_chunk,
        "num_steps": args.steps,
        "budgets": [args.steps],
    }
    num_runs = 14 * args.runs_per_task
    out = {
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
    }

    sweep_seconds(SweepRunner(), sizes)
    local_s, chunks, local = sweep_seconds(SweepRunner(), sizes)
    out["sweep"] = {**sizes, "num_runs": num_runs, "num_chunks": chunks}
    out["in_process"] = {
        "seconds": local_s,
        "runs_per_second": num_runs / local_s,
        "chunk_seconds": local_s / chunks,
    }

    start = time.perf_counter()
    with dask_client(local_workers=args.workers) as client:
        client.wait_for_workers(args.workers)
        out["cluster_start_seconds"] = time.perf_counter() - start
        start = time.perf_counter()
        sweep_seconds(SweepRunner(client=client), sizes)
        out["cluster_warmup_seconds"] = time.perf_counter() - start
        cluster_s, _, cluster = sweep_seconds(SweepRunner(client=client), sizes)
    out["local_cluster"] = {
        "workers": args.workers,
        "seconds": cluster_s,
        "runs_per_second": num_runs / cluster_s,
        "speedup": local_s / cluster_s,
    }
    out["identical"] = local.identical(cluster)

    if not args.no_paper:
        # One chunk of the paper's shape (target task 0); the first call compiles.
        paper = thresholds._check_sizes(thresholds.resolve_sizes(thresholds.SIZES, "paper", {}))
        replications = np.arange(paper["runs_per_chunk"])
        thresholds._task_chunk(0, replications, 0, paper)
        start = time.perf_counter()
        thresholds._task_chunk(0, replications, 0, paper)
        chunk_s = time.perf_counter() - start
        num_chunks = 14 * PAPER["runs_per_task"] // PAPER["runs_per_chunk"]
        waves = math.ceil(num_chunks / PAPER_WORKERS)
        warmup = out["cluster_warmup_seconds"]
        out["paper_chunk_seconds"] = chunk_s
        out["paper_estimate"] = {
            "suite": "thresholds",
            "workers": PAPER_WORKERS,
            "num_chunks": num_chunks,
            "waves": waves,
            "serial_seconds": num_chunks * chunk_s,
            "cluster_seconds": waves * chunk_s + warmup,
            "arithmetic": (
                f"{num_chunks} chunks = 14 tasks x {PAPER['runs_per_task']} runs / {PAPER['runs_per_chunk']} "
                f"per chunk; ceil({num_chunks}/{PAPER_WORKERS}) = {waves} waves x {chunk_s:.1f} s per chunk "
                f"+ {warmup:.1f} s per-worker warm-up (library, compilation) = {waves * chunk_s + warmup:.1f} s, "
                f"against {num_chunks * chunk_s:.1f} s in one process"
            ),
        }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
