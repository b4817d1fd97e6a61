"""How fast this machine is now: ``python benchmarks/gauge.py`` prints ``python_gauge 0.512 s`` and the CPU.

Standard library only, so that ``.ci/run`` can print it before the virtual
environment exists; ``bench_rollout.py`` and ``bench_compile.py`` record it
too, and every benchmark records :func:`host`.
"""

from __future__ import annotations

import platform
import time
from pathlib import Path

#: Vector extensions, widest first, of which :func:`cpu_model` names the first the CPU has.
VECTOR_EXTENSIONS = ("avx512f", "avx2", "avx", "sse4_2")


def python_gauge(repeats: int = 3) -> float:
    """Seconds of 10**7 additions in a pure-Python loop, the best of ``repeats``: how fast the machine is now.

    This machine's speed drifts by up to 1.7 times within a day (stop 30: the
    same clean-clone suite took 7 min 22 s, then 12 min 51 s; this gauge read
    0.88-0.90 s in the slow phase, 0.44-1.05 s at stop 31). Benchmarks and
    ``.ci/run`` record it beside their figures, so that runs from different
    hours can be told apart; only figures measured in one run, or beside the
    same gauge, compare.
    """
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        total = 0
        for i in range(10**7):
            total += i
        best = min(best, time.perf_counter() - start)
    return best


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name and its widest vector extension, e.g. ``"AMD EPYC (avx2)"``.

    The pure-Python gauge does not see the vector units that XLA's programs
    use: at stop 35 the gauge and the numpy loop of ``bench_rollout.py`` read
    as at stop 33 (0.65 s, 3.6k steps/s) while the same commit's rollouts ran
    2.1 to 2.4 times slower, on an ``AMD EPYC (avx2)``. Figures from different CPUs
    do not compare, so the benchmarks record this beside them. Outside Linux
    it falls back to :func:`platform.processor`.
    """
    try:
        text = cpuinfo.read_text()
    except OSError:
        return platform.processor() or platform.machine()
    fields = {}
    for line in text.splitlines():
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    flags = set(fields.get("flags", "").split())
    vector = next((name for name in VECTOR_EXTENSIONS if name in flags), "none")
    return f"{fields.get('model name', platform.machine())} ({vector})"


def host() -> dict:
    """What a benchmark's JSON records of the machine: ``machine`` (:func:`platform.machine`) and ``cpu`` (:func:`cpu_model`)."""
    return {"machine": platform.machine(), "cpu": cpu_model()}


if __name__ == "__main__":
    print(f"python_gauge {python_gauge():.3f} s")
    print(f"cpu {cpu_model()}")
