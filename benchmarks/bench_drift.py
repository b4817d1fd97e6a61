"""float32 anytime sums and posteriors after many updates, against a float64 recompute of the same statistics.

Issue 19's check at full scale: 100 tasks x 100,000 keys, 10^6 updates at
random keys with N(0, 1) rewards, for two libraries (``random``: independent
random tasks, far apart; ``close``: tasks that differ at one key in a
thousand, all near the best), in float32 with the Kahan compensation (the
default) and without. The reference is the float64 ``recompute`` of the
float32 run's own statistics, over the float32 library's numbers and the
float32 run's own across-library and novel-task priors in float64, so it
measures only the accumulation and evaluation in float32. How far fitting
those priors in float32 moves the exact sums is reported apart
(``prior_fit_shift``: the float64 recompute with the priors fitted in
float64, against the reference).

For each method it reports the largest error over tasks of

- the running sum itself (``log_lik_*``, ``sq_dist_mse``), which float32 can
  hold only to half an ulp of ``|S|``;
- what the localizer's answers read: the log posterior
  (``Localizer.posterior``, from the sums' offsets with their Kahan low parts)
  and, for MSE, the distances' offsets from their minimum;
- the same log posterior from the rounded sums alone (the reading before
  ``_offsets``), beside it;

- the log posterior that the float32 ``recompute`` of the same statistics
  reads (``read_error_float32_recompute``), what float32 gives without any
  running sum;
- with the compensation, the localizer's own readings of the float32 sums
  and their low parts, cast to float64 (``held_error``): how exactly the
  state holds them, apart from the float32 rounding of the answer itself.
  For MSE the offsets ``(d_i - m) - c_i`` from the rounded minimum ``m``
  are taken again from their own minimum (``Localizer.distance_offsets``),
  so the smallest distance's low part ``c_j`` cancels, as the posteriors'
  normalisation cancels theirs (until stop 38 it did not: MSE's
  ``held_error`` was that ``c_j``, 0.0027 with random tasks);

over every task, over the tasks within ``NEAR`` nats of the best, and over
the entries a float32 number can hold to 1e-2 nats (``read_error_holdable``:
``|log p| < 2**17``; a log posterior of -900,000, from a task the
data rule out, has a half-ulp of 0.031 in float32 however it is computed).

Writes ``drift.json`` next to this script (or ``--out``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from common import random_library  # noqa: E402
from gauge import host  # noqa: E402

from btlt_ppl import NormalGamma  # noqa: E402
from btlt_ppl.inference import Localizer, across_library_prior, novel_task_prior  # noqa: E402
from btlt_ppl.inference.task_posterior import log_task_posterior  # noqa: E402
from btlt_ppl.learning.files import atomic_write  # noqa: E402
from btlt_ppl.learning.rollout import replay_state  # noqa: E402

#: The width, in nats (or in squared distance for MSE), of "near the best".
NEAR = 1_000.0
#: float32's half-ulp is 2^-7 = 0.0078 nats below 2^17 = 131,072 and 0.0156 or more above it.
HOLDABLE = 2.0**17
METHODS = {"btlt": "log_lik_btlt", "trivial_bayes": "log_lik_trivial", "generative": "log_lik_generative"}


def log_posteriors(localizer, state):
    """Each method's log posterior as the localizer reads it, and from the rounded sums alone; MSE's offsets from the minimum."""
    read = {m: localizer.log_posterior(state, m) for m in METHODS}
    rounded = {m: log_task_posterior(getattr(state, f), localizer.log_prior) for m, f in METHODS.items()}
    novel = jnp.append(state.log_lik_btlt, state.log_lik_novel)
    read["novel"] = localizer.log_novelty_posterior(state)
    rounded["novel"] = log_task_posterior(novel, localizer.log_prior_novel)
    read["mse"] = localizer.distance_offsets(state)
    rounded["mse"] = state.sq_dist_mse - jnp.min(state.sq_dist_mse)
    return read, rounded


def in_float64(tree):
    """``tree`` (a localizer or its state) with every floating-point leaf cast to float64, the rest as they are."""
    return jax.tree.map(lambda x: x.astype(jnp.float64) if jnp.issubdtype(x.dtype, jnp.floating) else x, tree)


def close_library(num_tasks: int, num_keys: int, seed: int = 0) -> NormalGamma:
    """Tasks that all equal task 0 of :func:`random_library` but at about one key in a thousand, float32.

    Their log-likelihoods stay within a few hundred nats of each other, so every
    task is near the best and the posterior turns on the sums' last digits.
    """
    base = random_library(num_tasks, num_keys, jnp.float64, seed)
    differs = np.random.default_rng(seed + 1).random((num_tasks, num_keys)) < 1e-3
    return NormalGamma(*(jnp.asarray(np.where(differs, x, x[:1]), jnp.float32) for x in base))


def measure(library32: NormalGamma, pairs, rewards) -> dict:
    """Errors of the float32 sums and readings, compensated and plain, against the float64 recompute."""
    prior32, novel32 = across_library_prior(library32), novel_task_prior(library32)
    library64 = in_float64(library32)
    # The float32 run's own priors in float64, so that the reference differs only in accumulation and evaluation.
    localizer64 = Localizer.build(library64, in_float64(prior32), novel_prior=in_float64(novel32))
    # The priors fitted in float64 instead: how far fitting them in float32 moves the exact sums (``prior_fit_shift``).
    refit64 = Localizer.build(library64, across_library_prior(library64))
    result = {}
    for compensated in (True, False):
        localizer32 = Localizer.build(library32, prior32, novel_prior=novel32, compensated=compensated)
        start = time.perf_counter()
        state = jax.block_until_ready(replay_state(localizer32, pairs, rewards))
        seconds = time.perf_counter() - start
        stats64 = in_float64(state.stats)
        exact = localizer64.recompute(localizer64.init()._replace(stats=stats64))
        refit = refit64.recompute(refit64.init()._replace(stats=stats64))
        recomputed32 = localizer32.recompute(state)
        read, rounded = log_posteriors(localizer32, state)
        read_recomputed, _ = log_posteriors(localizer32, recomputed32)
        # What the state holds, apart from what a float32 answer can show (a log
        # posterior of -20,000 has a half-ulp of 0.001 in float32): the
        # localizer's own readings of the float32 sums and low parts in float64.
        held = log_posteriors(in_float64(localizer32), in_float64(state))[0] if compensated else None
        reference, _ = log_posteriors(localizer64, exact)
        rows = {}
        for method, field in {**METHODS, "novel": "log_lik_novel", "mse": "sq_dist_mse"}.items():
            exact_sum = np.asarray(getattr(exact, field))
            ref = np.asarray(reference[method])
            # The tasks within NEAR nats of the best (of the smallest distance for MSE): those an answer can turn on.
            near = np.abs(ref) <= NEAR
            # The entries a float32 number holds to 1e-2 nats: |x| < 2^17, where its half-ulp is 2^-7.
            holdable = np.abs(ref) < HOLDABLE

            def error(x, ref, mask=None):
                diff = np.abs(np.asarray(x, np.float64) - np.asarray(ref))
                return float(np.max(diff if mask is None else diff[mask]))

            rows[method] = {
                "largest_abs_sum": float(np.max(np.abs(exact_sum))),
                "sum_error": error(getattr(state, field), exact_sum),
                "sum_error_float32_recompute": error(getattr(recomputed32, field), exact_sum),
                "prior_fit_shift": error(getattr(refit, field), exact_sum),
                "tasks_near_best": int(near.sum()),
                "read_error_near_best": error(read[method], ref, near),
                "rounded_read_error_near_best": error(rounded[method], ref, near),
                "read_error": error(read[method], ref),
                "rounded_read_error": error(rounded[method], ref),
                "read_error_float32_recompute": error(read_recomputed[method], ref),
                "entries_holdable": int(holdable.sum()),
                "read_error_holdable": error(read[method], ref, holdable),
            }
            if held is not None:
                rows[method]["held_error"] = error(held[method], ref)
        result["compensated" if compensated else "plain"] = {"seconds_with_compiling": seconds, "methods": rows}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=int, default=100)
    parser.add_argument("--keys", type=int, default=100_000)
    parser.add_argument("--updates", type=int, default=1_000_000)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    args = parser.parse_args()
    key_pair, key_reward = jax.random.split(jax.random.key(0))
    pairs = jax.random.randint(key_pair, (args.updates,), 0, args.keys)
    rewards = jax.random.normal(key_reward, (args.updates,), jnp.float32)
    result = {"benchmark": "drift", "num_tasks": args.tasks, "num_keys": args.keys, "updates": args.updates}
    result["libraries"] = {
        "random": measure(random_library(args.tasks, args.keys, jnp.float32), pairs, rewards),
        "close": measure(close_library(args.tasks, args.keys), pairs, rewards),
    }
    result.update(device=str(jax.devices()[0]), **host(), jax=jax.__version__)
    text = json.dumps(result, indent=2) + "\n"
    atomic_write(args.out / "drift.json", lambda tmp: tmp.write_text(text))
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
