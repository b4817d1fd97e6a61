"""Cost of one anytime update against the number of tasks and of keys; prints JSON, writes a plot.

``Localizer.update`` inside a jitted ``lax.scan`` of ``--updates`` random
(key, reward) pairs, float32, best of ``--repeats`` timed runs after one
compiling run
(the Kahan and plain variants of one size interleaved, so that their ratio
comes from one run):

- against tasks: 14, 100, 1,000, 10,000 tasks at 3,200 keys (the four-corner
  world's pairs); O(n_tasks) means a cost linear in the tasks;
- against keys: 1,000 to 1,000,000 keys at 14 tasks, with the Kahan
  compensation on (the float32 default) and off; O(n_tasks) means a flat
  cost.

Usage: ``python benchmarks/bench_scaling.py [--updates N] [--repeats R] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from common import random_library
from gauge import host

from btlt_ppl.inference import Localizer, across_library_prior
from btlt_ppl.learning.files import atomic_write

TASKS = (14, 100, 1_000, 10_000)
KEYS = (1_000, 10_000, 100_000, 1_000_000)


def make_localizer(num_tasks: int, num_keys: int, compensated: bool, seed: int = 0) -> Localizer:
    library = random_library(num_tasks, num_keys, jnp.float32, seed)
    return Localizer.build(library, across_library_prior(library), compensated=compensated)


@jax.jit
def run(localizer, pairs, rewards):
    def body(state, x):
        return localizer.update(state, *x), None

    return jax.lax.scan(body, localizer.init(), (pairs, rewards))[0]


def seconds_per_update(num_tasks: int, num_keys: int, compensated, num_updates: int, repeats: int):
    """Best seconds per update of each of ``compensated`` (a tuple of bools), timed interleaved on one key and reward stream.

    Each repeat times every variant once, in turn, so that a slow spell of
    the machine hits all of them alike and their ratio is measured in one run.
    """
    key_pair, key_reward = jax.random.split(jax.random.key(0))
    pairs = jax.random.randint(key_pair, (num_updates,), 0, num_keys)
    rewards = jax.random.normal(key_reward, (num_updates,), jnp.float32)
    localizers = [make_localizer(num_tasks, num_keys, c) for c in compensated]
    for localizer in localizers:
        jax.block_until_ready(run(localizer, pairs, rewards))
    times = [[] for _ in localizers]
    for _ in range(repeats):
        for localizer, spent in zip(localizers, times):
            start = time.perf_counter()
            jax.block_until_ready(run(localizer, pairs, rewards))
            spent.append(time.perf_counter() - start)
    return [min(spent) / num_updates for spent in times]


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_tasks, ax_keys) = plt.subplots(1, 2, figsize=(9, 3.5), constrained_layout=True)
    tasks = result["tasks"]
    ax_tasks.loglog(tasks["num_tasks"], np.array(tasks["us_per_update"]), "o-")
    ax_tasks.set(xlabel="library tasks", ylabel="µs per update", title=f"{tasks['num_keys']:,} keys")
    keys = result["keys"]
    for label, name in (("Kahan (float32 default)", "us_per_update"), ("plain sums", "us_per_update_plain")):
        ax_keys.loglog(keys["num_keys"], np.array(keys[name]), "o-", label=label)
    ax_keys.set(xlabel="keys", ylabel="µs per update", title=f"{keys['num_tasks']} tasks")
    ax_keys.set_ylim(top=max(max(keys["us_per_update"]), max(keys["us_per_update_plain"])) * 10)
    ax_keys.legend()
    fig.suptitle("Anytime Localizer.update, float32, " + result["device"])
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    args = parser.parse_args()
    per_task = [seconds_per_update(n, 3200, (True,), args.updates, args.repeats)[0] for n in TASKS]
    per_key, per_key_plain = zip(*(seconds_per_update(14, n, (True, False), args.updates, args.repeats) for n in KEYS))
    result = {
        "benchmark": "scaling",
        "dtype": "float32",
        "updates": args.updates,
        "tasks": {
            "num_keys": 3200,
            "num_tasks": list(TASKS),
            "us_per_update": [1e6 * t for t in per_task],
            "updates_per_s": [1 / t for t in per_task],
        },
        "keys": {
            "num_tasks": 14,
            "num_keys": list(KEYS),
            "us_per_update": [1e6 * t for t in per_key],
            "us_per_update_plain": [1e6 * t for t in per_key_plain],
            "compensation_cost": [a / b for a, b in zip(per_key, per_key_plain)],
            "max_over_min": max(per_key) / min(per_key),
        },
        "device": str(jax.devices()[0]),
        **host(),
        "jax": jax.__version__,
    }
    text = json.dumps(result, indent=2) + "\n"
    atomic_write(args.out / "scaling.json", lambda tmp: tmp.write_text(text))
    plot(result, args.out / "scaling.png")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
