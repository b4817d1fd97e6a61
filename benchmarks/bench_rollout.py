"""Throughput of the localization rollout, pair-keyed against transition-keyed; prints one JSON object.

One :func:`btlt_ppl.learning.rollout.run_localization` call (issue 4): 256 seeds x
2,000 world steps of random exploration in the four-corner suite's 14 tasks
(10 x 10 grid, slip 0.1), the environment, the target's statistics and the
incremental BTLT, Trivial Bayes, MSE and novelty test in one jitted scan
vmapped over seeds, including the recorded per-step posteriors. Target:
>= 1e6 agent-steps/s. Issue 10: the transition-keyed rollout must stay
within 1.5x the pair-keyed one, so both run here, each the best of
``--repeats`` timed calls after one compiling call, and ``ratio`` is
pair / transition throughput.

Usage: ``python benchmarks/bench_rollout.py [--seeds N] [--steps T] [--repeats R] [--x64]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=256)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--samples-per-pair", type=int, default=10_000)
    parser.add_argument("--x64", action="store_true", help="run in float64 (default float32)")
    args = parser.parse_args()
    jax.config.update("jax_enable_x64", args.x64)

    from btlt_ppl.envs.suites import four_corner_suite
    from btlt_ppl.learning.library import build_library
    from btlt_ppl.learning.rollout import run_localization

    suite = four_corner_suite(num_tasks=14, slip=0.1, key=0)
    result = {
        "seeds": args.seeds,
        "steps": args.steps,
        "num_tasks": 14,
        "dtype": "float64" if args.x64 else "float32",
        "device": str(jax.devices()[0]),
        "machine": platform.machine(),
    }
    for reward_key in ("pair", "transition"):
        library = build_library(
            suite, samples_per_pair=args.samples_per_pair, key=jax.random.key(1), reward_key=reward_key
        )

        def run(library=library):
            return run_localization(library, None, 0, args.steps, args.seeds, key=jax.random.key(2))

        run()
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            run()
            times.append(time.perf_counter() - start)
        result[f"{reward_key}_agent_steps_per_s"] = args.seeds * args.steps / min(times)
        result[f"{reward_key}_num_keys"] = int(library.posterior.theta[0].size)
    result["ratio"] = result["pair_agent_steps_per_s"] / result["transition_agent_steps_per_s"]
    result["within_1_5x"] = result["ratio"] <= 1.5
    result["meets_1e6"] = min(result["pair_agent_steps_per_s"], result["transition_agent_steps_per_s"]) >= 1e6
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
