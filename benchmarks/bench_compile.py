"""Where a cold ``btlt report`` spends its compile time, suite by suite; prints one JSON object.

Runs :func:`btlt_ppl.report.build.build_report` in this process, with an empty
persistent compilation cache (a fresh temporary folder unless ``--cache`` names
one, removed at the end), and charges every JAX compile event (``jax.monitoring``: tracing,
lowering to MLIR, XLA's backend compile) to the suite whose lane thread raised
it. Events on other threads (figures, worker threads of a rollout) are charged
to ``other:<thread prefix>``. Per suite it reports the wall seconds of its
``run``, and the seconds and count of each compile phase; ``total`` sums them,
``backend_share_of_cpu`` divides the backend compile by the process's CPU
seconds.

Stop 30 (quick profile, idle, seed 0): 296 s by the report's clock, 547 s of
CPU, 348 s of it XLA's backend compile over 1,178 programs; the README's "a
faster report" lists the suites.

Usage: ``python benchmarks/bench_compile.py [--profile quick] [--suite NAME ...] [--lanes N] [--cache DIR]
[--out PATH]``.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import resource
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

#: The compile phases of ``jax.monitoring``'s duration events, by their short names.
PHASES = {
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "backend",
}


def charge(events, spans) -> dict:
    """``{suite: {phase: seconds, phase_count: n}}`` of ``events`` ``(time, thread, event, seconds)``.

    An event belongs to the suite whose span ``(suite, thread, start, end)`` on
    the same thread holds its time, else to ``other:<thread prefix>``.
    """
    out = collections.defaultdict(collections.Counter)
    for when, thread, event, seconds in events:
        phase = PHASES.get(event)
        if phase is None:
            continue
        owner = f"other:{thread.split('_')[0]}"
        for suite, span_thread, start, end in spans:
            if span_thread == thread and start <= when <= end:
                owner = suite
                break
        out[owner][phase] += seconds
        out[owner][f"{phase}_count"] += 1
    return {name: dict(counts) for name, counts in out.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profile", default="quick", choices=("tiny", "quick", "paper"))
    parser.add_argument("--suite", action="append", help="only these suites (repeat); default every suite")
    parser.add_argument("--lanes", type=int, default=None, help="suites at once (default: the report's)")
    parser.add_argument("--cache", type=Path, help="compilation cache folder (default: a fresh empty one)")
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    args = parser.parse_args()
    cache = args.cache or Path(tempfile.mkdtemp(prefix="btlt-bench-compile-cache."))
    os.environ["JAX_COMPILATION_CACHE_DIR"] = str(cache)

    import jax
    import jax.monitoring
    from gauge import host, python_gauge

    from btlt_ppl import cli
    from btlt_ppl.learning.files import atomic_write
    from btlt_ppl.report import build

    # The CLI's own set-up: float64, and its compilation cache (here $JAX_COMPILATION_CACHE_DIR) and threshold.
    cli.main(no_cache=False)

    events, spans = [], []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, seconds, **_: events.append((time.perf_counter(), threading.current_thread().name, event, seconds))
    )
    compute_suite = build._compute_suite

    def timed_suite(row, *rest, **options):
        start = time.perf_counter()
        try:
            return compute_suite(row, *rest, **options)
        finally:
            spans.append((row.name, threading.current_thread().name, start, time.perf_counter()))

    build._compute_suite = timed_suite
    folder = Path(tempfile.mkdtemp(prefix="btlt-bench-compile."))
    try:
        start = time.perf_counter()
        build.build_report(folder / "report", profile=args.profile, suites=args.suite, progress=False, lanes=args.lanes)
        wall = time.perf_counter() - start
        usage = resource.getrusage(resource.RUSAGE_SELF)
        summary = json.loads((folder / "report" / "summary.json").read_text())
    finally:
        shutil.rmtree(folder, ignore_errors=True)
        if args.cache is None:
            shutil.rmtree(cache, ignore_errors=True)
    charged = charge(events, spans)
    suites = {}
    for name, _, begin, end in sorted(spans, key=lambda s: s[2]):
        suites[name] = {"run_seconds": end - begin, **charged.pop(name, {})}
    suites.update(charged)
    total = collections.Counter()
    for counts in suites.values():
        total.update({k: v for k, v in counts.items() if k != "run_seconds"})
    cpu = usage.ru_utime + usage.ru_stime
    result = {
        "profile": args.profile,
        "lanes": build._check_lanes(args.lanes),
        "cache": str(args.cache) if args.cache else "fresh (removed)",
        "wall_seconds": wall,
        "report_clock_seconds": summary["total_wall_seconds"],
        "cpu_seconds": cpu,
        "passed": summary["passed"],
        "suites": suites,
        "total": dict(total),
        "backend_share_of_cpu": total["backend"] / cpu if cpu else float("nan"),
        "python_gauge_seconds": python_gauge(),
        **host(),
        "python": sys.version.split()[0],
        "jax": jax.__version__,
    }
    text = json.dumps(result, indent=2)
    if args.out is not None:
        atomic_write(args.out, lambda tmp: tmp.write_text(text + "\n"))
    print(text)


if __name__ == "__main__":
    main()
