"""This tree's rollout against another commit's, in alternated processes, in one sitting; prints one JSON object.

This machine's speed drifts by up to 2 times within minutes, and not alike for
every program: at stop 41 the rollouts ran 1.2 to 1.6 times slower than at
stop 40 while the Python gauge read the same. An absolute figure in
``rollout.json`` therefore compares only with figures of the same sitting.
This script measures the one ratio that does not drift: the same rollout, in
this tree and in ``--commit``'s (a temporary ``git worktree``), each in a
fresh process, the two alternated ``--rounds`` times, so that each round's
two processes share one stretch of the machine's time; the order within a
round alternates too (this tree first in even rounds, ``--commit``'s in odd
ones), so that a steady drift through the sitting biases neither side.

The rollout is ``bench_rollout.py``'s ``pair_final`` run, which every commit
since ``c3a9975`` (which added ``record=``) can run; run at ``8af38d3`` and
``1233755``: the four-corner suite's 14 tasks (10 x 10 grid, slip
0.1, a library of 10,000 samples a pair), 256 seeds x 2,000 steps of random
exploration, all of the commit's default methods, ``record="final"``,
float32, the commit's default ``workers``. Each process compiles it once,
then times ``--repeats`` calls; ``best_ns`` is the fastest call's nanoseconds
per agent-step. ``ratio_per_round`` is the other commit's best over this
tree's, round by round (above 1: this tree is faster), and ``ratio_median``
their median. The commits may differ in what a step computes (a later
commit's fixes): the ratio is what the same call costs, not the same bits.

Usage: ``python benchmarks/bench_against.py --commit REV [--rounds R] [--repeats N]``.
Exit status 2, with a one-line message, when ``REV`` is not a commit of this
repository, its worktree cannot be made, or either tree's rollout fails.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from gauge import host, python_gauge

ROOT = Path(__file__).resolve().parent.parent

#: What each process runs: only the API that every commit since ``c3a9975`` has.
CHILD = """
import json, sys, time
import jax, numpy as np
import btlt_ppl
from btlt_ppl.envs.suites import four_corner_suite
from btlt_ppl.learning.library import build_library
from btlt_ppl.learning.rollout import run_localization

seeds, steps, repeats = (int(x) for x in sys.argv[1:4])
suite = four_corner_suite(num_tasks=14, slip=0.1, key=0)
library = build_library(suite, samples_per_pair=10_000, key=jax.random.key(1))

def run():
    return run_localization(library, None, 0, steps, seeds, key=jax.random.key(2), record="final")

run()  # compiles
times = []
for _ in range(repeats):
    start = time.perf_counter()
    run()
    times.append(time.perf_counter() - start)
per_step = [1e9 * t / (seeds * steps) for t in times]
print(json.dumps({"package": btlt_ppl.__file__, "best_ns": min(per_step), "median_ns": float(np.median(per_step))}))
"""


def _time_tree(tree: Path, seeds: int, steps: int, repeats: int) -> dict:
    """One fresh process that imports ``btlt_ppl`` from ``tree`` and times its rollout."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run(
        # -P: no current folder on sys.path, so that PYTHONPATH comes first.
        [sys.executable, "-P", "-c", CHILD, str(seeds), str(steps), str(repeats)],
        env=env, cwd=tree, capture_output=True, text=True, check=False,
    )
    if done.returncode != 0:
        raise RuntimeError(f"the rollout of {tree} failed:\n{done.stderr[-2000:]}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    # PYTHONPATH must win over the installed (editable) package.
    if not Path(result["package"]).resolve().is_relative_to(tree.resolve()):
        raise RuntimeError(f"{tree}'s process imported btlt_ppl from {result['package']}")
    return result


def _alternate(commit: str, args) -> list:
    """``args.rounds`` rounds of one process of this tree and one of ``commit``'s (in a temporary worktree).

    Even rounds (0, 2, ...) run this tree first, odd rounds ``commit`` first,
    so that a machine that speeds up or slows down through the sitting does
    not favour the side that always runs first; each round's ``first`` says
    which ran first.
    """
    with tempfile.TemporaryDirectory() as tmp:
        other = Path(tmp) / "tree"
        subprocess.run(
            ["git", "worktree", "add", "--detach", "-q", str(other), commit], cwd=ROOT, check=True, capture_output=True
        )
        try:
            rounds = []
            for r in range(args.rounds):
                order = [("this_tree", ROOT), ("commit", other)][:: -1 if r % 2 else 1]
                timed = {side: _time_tree(tree, args.seeds, args.steps, args.repeats) for side, tree in order}
                rounds.append({"first": order[0][0], **timed})
                mine, theirs = timed["this_tree"], timed["commit"]
                print(f"this tree {mine['best_ns']:.1f} ns, {commit} {theirs['best_ns']:.1f} ns an agent-step", file=sys.stderr)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(other)], cwd=ROOT, check=False)
    return rounds


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--commit", required=True, help="the commit to time against (any git revision)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per process")
    parser.add_argument("--seeds", type=int, default=256)
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    for name in ("rounds", "repeats", "seeds", "steps"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be an integer >= 1; got {getattr(args, name)}")
    resolved = subprocess.run(
        ["git", "rev-parse", "--verify", "--short", f"{args.commit}^{{commit}}"],
        cwd=ROOT, capture_output=True, text=True, check=False,
    )
    if resolved.returncode != 0:
        print(f"--commit: {args.commit!r} is not a commit of {ROOT}", file=sys.stderr)
        return 2
    commit = resolved.stdout.strip()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    result = {"this_tree": head, "this_tree_dirty": bool(dirty), "commit": commit, "seeds": args.seeds, "steps": args.steps}
    result.update(host())
    result["python_gauge_seconds"] = python_gauge()
    try:
        rounds = _alternate(commit, args)
    except (RuntimeError, subprocess.CalledProcessError) as err:
        detail = (err.stderr or "").strip() if isinstance(err, subprocess.CalledProcessError) else ""
        print(f"bench_against: {err}{': ' + detail if detail else ''}", file=sys.stderr)
        return 2
    for side in ("this_tree", "commit"):
        result[f"{side}_best_ns"] = [r[side]["best_ns"] for r in rounds]
        result[f"{side}_median_ns"] = [r[side]["median_ns"] for r in rounds]
    result["first_per_round"] = [r["first"] for r in rounds]
    result["ratio_per_round"] = [c / t for c, t in zip(result["commit_best_ns"], result["this_tree_best_ns"])]
    result["ratio_median"] = statistics.median(result["ratio_per_round"])
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
