"""Throughput of the JAX grid world against a Python loop over the Gymnasium env.

Prints one JSON object. The JAX figure is batched random-policy rollouts
(``vmap`` over environments, ``lax.scan`` over steps, auto-reset after an
absorbing goal) on the four-corner world, compile time excluded, timed to
``block_until_ready``; the best of ``--repeats`` runs is reported because the
machine is shared and the minimum is the least disturbed. The Python figure is
a plain loop of ``GridWorldEnv.step`` with random actions.

Usage: ``python benchmarks/bench_env.py [--num-envs 1024] [--num-steps 1000] [--x64]``.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from btlt_ppl.envs import GridWorld, GridWorldEnv
from btlt_ppl.learning.agents import random_action


def make_rollout(world, num_envs, num_steps):
    """A jitted function ``key -> total reward`` of ``num_envs x num_steps`` random steps."""

    def one_env(key, params):
        key_reset, key_steps = jax.random.split(key)
        _, state = world.reset(key_reset, params)

        def body(state, key):
            key_action, key_step = jax.random.split(key)
            _, state, reward, _, _ = world.step_auto_reset(
                key_step, state, random_action(key_action), params
            )
            return state, reward

        _, rewards = jax.lax.scan(body, state, jax.random.split(key_steps, num_steps))
        return rewards.sum()

    @jax.jit
    def rollout(key, params):
        return jax.vmap(one_env, (0, None))(jax.random.split(key, num_envs), params).sum()

    return rollout


def time_jax(num_envs, num_steps, repeats):
    world = GridWorld()
    params = world.default_params()
    rollout = make_rollout(world, num_envs, num_steps)
    start = time.perf_counter()
    rollout(jax.random.key(0), params).block_until_ready()
    compile_s = time.perf_counter() - start
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        rollout(jax.random.key(i + 1), params).block_until_ready()
        times.append(time.perf_counter() - start)
    return compile_s, min(times), times


def time_python(num_steps):
    env = GridWorldEnv()
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    env.step(0)  # compile outside the timing
    actions = rng.integers(0, 4, num_steps)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(int(action))
        if terminated or truncated:
            env.reset()
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=1024)
    parser.add_argument("--num-steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--python-steps", type=int, default=3000)
    parser.add_argument("--x64", action="store_true", help="run in float64 (the tests' precision)")
    args = parser.parse_args()
    jax.config.update("jax_enable_x64", args.x64)
    compile_s, best_s, times = time_jax(args.num_envs, args.num_steps, args.repeats)
    python_s = time_python(args.python_steps)
    jax_rate = args.num_envs * args.num_steps / best_s
    python_rate = args.python_steps / python_s
    print(
        json.dumps(
            {
                "backend": jax.default_backend(),
                "x64": bool(jax.config.jax_enable_x64),
                "num_envs": args.num_envs,
                "num_steps": args.num_steps,
                "jax_compile_s": round(compile_s, 3),
                "jax_best_s": round(best_s, 4),
                "jax_times_s": [round(t, 4) for t in times],
                "jax_env_steps_per_s": round(jax_rate),
                "python_steps": args.python_steps,
                "python_env_steps_per_s": round(python_rate, 1),
                "speedup": round(jax_rate / python_rate, 1),
                "target_steps_per_s": 3_000_000,
                "target_speedup": 100,
                "meets_targets": bool(jax_rate >= 3e6 and jax_rate / python_rate >= 100),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
