"""Throughput of the anytime localizer; prints one JSON object.

Measured, each as the best of ``--repeats`` timed runs after one compiling run:

- ``anytime``: one agent, 1,000 tasks x 3,200 pairs, ``Localizer.update``
  inside ``lax.scan`` (target: >= 1e5 updates/s);
- ``recompute``: the same agent adding each reward and then recomputing every
  sum from the statistics (``Localizer.recompute``, O(tasks x pairs) per step);
  ``speedup`` is the ratio of the two rates, measured in the same run;
- ``seeds``: the localizer alone as the rollout uses it, 14 tasks x 3,200
  pairs, ``vmap`` over 256 seeds of a 2,000-step scan (agent-steps/s; the
  environment and policy are not included).

Each is run in float32 and float64.

Usage: ``python benchmarks/bench_localizer.py [--steps N] [--repeats R]``.
"""

from __future__ import annotations

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
from common import random_library
from gauge import host

from btlt_ppl.inference import Localizer, across_library_prior


def make_localizer(num_tasks: int, num_pairs: int, dtype, seed: int = 0) -> Localizer:
    library = random_library(num_tasks, num_pairs, dtype, seed)
    return Localizer.build(library, across_library_prior(library))


def best_seconds(fn, *args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return min(times)


def scan_fn(step_fn):
    @jax.jit
    def run(localizer, pairs, rewards):
        def body(state, x):
            return step_fn(localizer, state, *x), None

        return jax.lax.scan(body, localizer.init(), (pairs, rewards))[0]

    return run


def anytime_step(localizer, state, pair, reward):
    return localizer.update(state, pair, reward)


def recompute_step(localizer, state, pair, reward):
    # The update's statistics, then every sum from scratch: what the anytime
    # update replaces.
    return localizer.recompute(localizer.update(state, pair, reward))


def inputs(key, shape, num_pairs, dtype):
    key_pair, key_reward = jax.random.split(key)
    return jax.random.randint(key_pair, shape, 0, num_pairs), jax.random.normal(
        key_reward, shape, dtype
    )


def bench(
    dtype, num_steps: int, num_recompute_steps: int, num_seeds: int, seed_steps: int, repeats: int
) -> dict:
    key_anytime, key_seeds = jax.random.split(jax.random.key(0))
    big = make_localizer(1000, 3200, dtype)
    pairs, rewards = inputs(key_anytime, (num_steps,), big.num_pairs, dtype)
    anytime = num_steps / best_seconds(scan_fn(anytime_step), big, pairs, rewards, repeats=repeats)
    short = (pairs[:num_recompute_steps], rewards[:num_recompute_steps])
    recompute = num_recompute_steps / best_seconds(
        scan_fn(recompute_step), big, *short, repeats=repeats
    )

    small = make_localizer(14, 3200, dtype)
    seed_pairs, seed_rewards = inputs(key_seeds, (num_seeds, seed_steps), small.num_pairs, dtype)
    rollout = scan_fn(anytime_step)
    batched = jax.jit(jax.vmap(rollout, in_axes=(None, 0, 0)))
    seeds = (
        num_seeds
        * seed_steps
        / best_seconds(batched, small, seed_pairs, seed_rewards, repeats=repeats)
    )
    return {
        "anytime_updates_per_s": anytime,
        "recompute_updates_per_s": recompute,
        "speedup": anytime / recompute,
        "seeds_agent_steps_per_s": seeds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000, help="anytime updates per timed run")
    parser.add_argument(
        "--recompute-steps", type=int, default=200, help="full-recompute steps per timed run"
    )
    parser.add_argument("--seeds", type=int, default=256)
    parser.add_argument("--seed-steps", type=int, default=2_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    results = {
        name: bench(
            dtype, args.steps, args.recompute_steps, args.seeds, args.seed_steps, args.repeats
        )
        for name, dtype in (("float32", jnp.float32), ("float64", jnp.float64))
    }
    print(
        json.dumps(
            {
                "benchmark": "localizer",
                "sizes": {
                    "anytime": {
                        "tasks": 1000,
                        "pairs": 3200,
                        "steps": args.steps,
                        "recompute_steps": args.recompute_steps,
                    },
                    "seeds": {
                        "tasks": 14,
                        "pairs": 3200,
                        "seeds": args.seeds,
                        "steps": args.seed_steps,
                    },
                },
                "targets": {"anytime_updates_per_s": 1e5},
                "results": results,
                "device": str(jax.devices()[0]),
                **host(),
                "jax": jax.__version__,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
