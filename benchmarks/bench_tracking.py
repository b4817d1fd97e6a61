"""Throughput of the task-tracking filter; prints one JSON object.

Measured as the best of ``--repeats`` timed runs after one compiling run:
``Tracker.update`` inside ``lax.scan``, one agent, 3,200 transition-sized keys,
at 14 and 1,000 library tasks, with 512 novel runs kept (``Tracker.build``'s
default and the tracking suite's setting), with 256 (the default until stop 46),
with 8, and without the novel task,
in float32 and float64 (updates per second).

Usage: ``python benchmarks/bench_tracking.py [--steps N] [--repeats R]``.
"""

from __future__ import annotations

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
from common import random_library
from gauge import host

from btlt_ppl.inference.tracking import Tracker

NUM_KEYS = 3200


def make_tracker(num_tasks: int, num_runs: int, dtype, seed: int = 0) -> Tracker:
    return Tracker.build(random_library(num_tasks, NUM_KEYS, dtype, seed), 1e-3, num_runs=num_runs)


@jax.jit
def run(tracker, keys, rewards):
    def body(state, x):
        return tracker.update(state, *x), None

    return jax.lax.scan(body, tracker.init(), (keys, rewards))[0].log_evidence


def best_seconds(fn, *args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return min(times)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(1)
    keys = jnp.asarray(rng.integers(0, NUM_KEYS, args.steps), jnp.int32)
    results = {}
    for dtype in (jnp.float32, jnp.float64):
        rewards = jnp.asarray(rng.normal(0, 1, args.steps), dtype)
        for num_tasks in (14, 1000):
            for num_runs in (512, 256, 8, 0):
                tracker = make_tracker(num_tasks, num_runs, dtype)
                seconds = best_seconds(run, tracker, keys, rewards, repeats=args.repeats)
                name = f"{jnp.dtype(dtype).name}/tasks_{num_tasks}/runs_{num_runs}"
                results[name] = {"updates_per_second": args.steps / seconds, "seconds": seconds}
    out = {
        "benchmark": "tracking_filter",
        "steps": args.steps,
        "num_keys": NUM_KEYS,
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0]),
        **host(),
        "results": results,
    }
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
