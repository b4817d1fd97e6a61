"""Throughput of the localization rollout, pair-keyed against transition-keyed; prints one JSON object.

One :func:`btlt_ppl.learning.rollout.run_localization` call (issue 4): 256 seeds x
2,000 world steps of random exploration in the four-corner suite's 14 tasks
(10 x 10 grid, slip 0.1), the environment, the target's statistics and the
incremental BTLT, Trivial Bayes, MSE and novelty test in one jitted scan
vmapped over seeds, including the recorded per-step posteriors. Target:
>= 1e6 agent-steps/s. Issue 10: the transition-keyed rollout must stay
within 1.5x the pair-keyed one, so both run here, each the best of
``--repeats`` timed calls (see below), and ``ratio`` is
pair / transition throughput.

Issue 19, in the same run: the pair-keyed rollout with ``record="final"``
(the last posteriors and each method's settle step, no per-step posteriors)
beside the full record, and a plain per-step numpy loop: one agent on the
exact outcome model of the same task (:func:`~btlt_ppl.envs.exact.reward_outcomes`),
Welford statistics, and BTLT recomputed over every visited pair after each
step, as a reader would first write it. ``--repeats`` rounds each time
the numpy loop and then every rollout once (after one compiling call each),
and each figure is the best of its rounds, so that the machine's drift
reaches every figure alike; ``speedup_vs_numpy_per_round`` lists the
ratio within each round. ``speedup_vs_numpy`` divides the
fastest rollout's agent-steps/s by the numpy loop's: since stop 29 that is
``pair_final_btlt``, the final-record rollout of BTLT alone (``methods=("btlt",)``:
the statistics, BTLT and the novelty test, the numpy loop's work and more);
``all_methods_speedup_vs_numpy`` is the same ratio for the fastest rollout of
all four methods.

The rollouts split the seeds over ``workers`` threads (the CPU cores:
:func:`~btlt_ppl.learning.rollout.default_workers`); ``pair_final_one_worker``
is the final-record rollout on one thread, and ``workers_over_one`` what the
split adds.

``--out benchmarks/rollout.json --change TEXT`` also writes the result to
that file, with the ``history`` list of the file before it and one more
entry: ``TEXT``, the commit, and this run's figures (what the change bought).

Usage: ``python benchmarks/bench_rollout.py [--seeds N] [--steps T] [--repeats R] [--numpy-steps N] [--x64]
[--out PATH --change TEXT]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

import jax
import numpy as np
from gauge import host, python_gauge
from scipy.special import gammaln


def numpy_loop(library, params, num_steps: int, seed: int = 0) -> float:
    """Agent-steps/s of one agent in a plain numpy loop with a full BTLT recompute over visited pairs per step."""
    from btlt_ppl.envs.exact import reward_outcomes

    world = library.world
    outcomes = [np.asarray(x) for x in reward_outcomes(world, params)]
    prob, next_state, reward_mean, reward_std, done = (x.reshape(-1, x.shape[-1]) for x in outcomes)
    theta, _, alpha, beta = (np.asarray(x).reshape(library.num_tasks, -1) for x in library.posterior)
    log_norm = gammaln(alpha + 0.5) - gammaln(alpha) - 0.5 * np.log(2 * np.pi * beta)
    num_actions = prob.shape[0] // world.num_states
    rng = np.random.default_rng(seed)
    count, mean, m2 = (np.zeros(prob.shape[0]) for _ in range(3))
    state = int(rng.integers(world.num_states))
    start = time.perf_counter()
    for _ in range(num_steps):
        pair = state * num_actions + int(rng.integers(num_actions))
        k = int(rng.choice(prob.shape[1], p=prob[pair]))
        reward = reward_mean[pair, k] + reward_std[pair, k] * rng.standard_normal()
        count[pair] += 1
        delta = reward - mean[pair]
        mean[pair] += delta / count[pair]
        m2[pair] += delta * (reward - mean[pair])
        # A reset draws any state (the rollout excludes goal cells): the same cost.
        state = int(rng.integers(world.num_states)) if done[pair, k] else int(next_state[pair, k])
        seen = np.flatnonzero(count)
        n = count[seen]
        log_lik = np.sum(
            log_norm[:, seen]
            + 0.5 * np.log(n)
            - (alpha[:, seen] + 0.5) * np.log1p(n * (mean[seen] - theta[:, seen]) ** 2 / (2 * beta[:, seen])),
            axis=1,
        )
        probs = np.exp(log_lik - log_lik.max())
        probs /= probs.sum()
    return num_steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=256)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--samples-per-pair", type=int, default=10_000)
    parser.add_argument("--numpy-steps", type=int, default=2000, help="steps of the numpy baseline")
    parser.add_argument("--x64", action="store_true", help="run in float64 (default float32)")
    parser.add_argument("--out", type=Path, help="also write the JSON here, keeping the file's history")
    parser.add_argument("--change", help="with --out: what changed since the history's last entry")
    args = parser.parse_args()
    if (args.out is None) != (args.change is None):
        parser.error("--out and --change go together")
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
        **host(),
        "python_gauge_seconds": python_gauge(),
    }
    from btlt_ppl.learning.rollout import default_workers

    result["workers"] = default_workers()
    # ``repeats`` rounds, each timing the numpy loop and then every rollout
    # once, and each figure is the best of its rounds: this machine's speed
    # drifts by up to 2x within minutes (stop 32: a slow phase began after the
    # numpy loop had been timed, and every rollout came out a third slower),
    # and a round-robin lets every figure sample the same stretch of time.
    # Stop 27 saw the numpy loop slowed by what the rollouts left running
    # (2.6-2.8k steps/s after them against 4.4-5.2k alone); stop 33 no
    # longer did: 3.0k-3.7k right after a rollout, 3.6k-3.7k alone.
    libraries = {
        reward_key: build_library(
            suite, samples_per_pair=args.samples_per_pair, key=jax.random.key(1), reward_key=reward_key
        )
        for reward_key in ("pair", "transition")
    }
    # The last run is the fastest configuration on one thread: what the
    # seeds-over-threads split adds.
    # ``btlt``: the final-record rollout computing BTLT alone (with the
    # statistics and the novelty test), the work the numpy loop does.
    all_methods = ("btlt", "trivial_bayes", "generative", "mse")
    runs = (
        ("pair", "full", None, all_methods),
        ("pair", "final", None, all_methods),
        ("transition", "full", None, all_methods),
        ("pair", "final", 1, all_methods),
        ("pair", "final", None, ("btlt",)),
    )
    calls = {}
    for reward_key, record, workers, methods in runs:
        library = libraries[reward_key]

        def run(library=library, record=record, workers=workers, methods=methods):
            return run_localization(
                library, None, 0, args.steps, args.seeds, key=jax.random.key(2), record=record, workers=workers,
                methods=methods,
            )

        name = (reward_key if record == "full" else f"{reward_key}_{record}") + ("_one_worker" if workers else "")
        name += "_btlt" if methods == ("btlt",) else ""
        run()  # compiles
        calls[name] = run
        result[f"{reward_key}_num_keys"] = int(library.posterior.theta[0].size)
    # Seconds per agent-step, one entry per round.
    per_step = {name: [] for name in ("numpy", *calls)}
    for _ in range(args.repeats):
        per_step["numpy"].append(1 / numpy_loop(libraries["pair"], libraries["pair"].task(0), args.numpy_steps))
        for name, run in calls.items():
            start = time.perf_counter()
            run()
            per_step[name].append((time.perf_counter() - start) / (args.seeds * args.steps))
    for name in calls:
        result[f"{name}_agent_steps_per_s"] = 1 / min(per_step[name])
    numpy_speed = 1 / min(per_step["numpy"])
    # The speed-up within each round, of the row ``speedup_vs_numpy`` reads
    # (BTLT alone, final record): how much the best-of figure owes to the
    # round that was fastest for each side.
    result["speedup_vs_numpy_per_round"] = [
        round(loop / rollout, 1) for loop, rollout in zip(per_step["numpy"], per_step["pair_final_btlt"])
    ]
    result["ratio"] = result["pair_agent_steps_per_s"] / result["transition_agent_steps_per_s"]
    result["within_1_5x"] = result["ratio"] <= 1.5
    result["meets_1e6"] = min(result["pair_agent_steps_per_s"], result["transition_agent_steps_per_s"]) >= 1e6
    result["final_over_full"] = result["pair_final_agent_steps_per_s"] / result["pair_agent_steps_per_s"]
    result["workers_over_one"] = result["pair_final_agent_steps_per_s"] / result["pair_final_one_worker_agent_steps_per_s"]
    result["btlt_over_all_methods"] = result["pair_final_btlt_agent_steps_per_s"] / result["pair_final_agent_steps_per_s"]
    every_method = max(result["pair_agent_steps_per_s"], result["pair_final_agent_steps_per_s"])
    fastest = max(every_method, result["pair_final_btlt_agent_steps_per_s"])
    result["numpy_steps"] = args.numpy_steps
    result["numpy_agent_steps_per_s"] = numpy_speed
    result["speedup_vs_numpy"] = fastest / result["numpy_agent_steps_per_s"]
    result["all_methods_speedup_vs_numpy"] = every_method / result["numpy_agent_steps_per_s"]
    result["meets_3e6"] = every_method >= 3e6
    result["meets_1000x_numpy"] = result["speedup_vs_numpy"] >= 1000
    if args.out is not None:
        result["history"] = _history(args.out, args.change, result)
        from btlt_ppl.learning.files import atomic_write

        text = json.dumps(result, indent=2) + "\n"
        atomic_write(args.out, lambda tmp: tmp.write_text(text))
    print(json.dumps(result, indent=2))


#: The figures a history entry keeps, with the decimals it rounds each to.
HISTORY_FIGURES = {
    "pair_agent_steps_per_s": 1,
    "pair_final_agent_steps_per_s": 1,
    "pair_final_one_worker_agent_steps_per_s": 1,
    "transition_agent_steps_per_s": 1,
    "pair_final_btlt_agent_steps_per_s": 1,
    "numpy_agent_steps_per_s": 1,
    "speedup_vs_numpy": 1,
    "python_gauge_seconds": 2,
}


def _history(path: Path, change: str, result: dict) -> list:
    """The ``history`` of the JSON at ``path`` (empty when there is none) and one more entry for this run."""
    history = json.loads(path.read_text()).get("history", []) if path.exists() else []
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent
    ).stdout.strip()
    entry = {"change": change, "commit": commit or "unknown"}
    entry.update({k: round(result[k], digits) for k, digits in HISTORY_FIGURES.items() if k in result})
    return history + [entry]


if __name__ == "__main__":
    main()
