"""The tracking filter's update writes one key's row of the runs' statistics per reward, O(n_tasks + num_runs)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from btlt_ppl.inference.normal_gamma import NormalGamma, RewardStats
from btlt_ppl.inference.tracking import Tracker

# More keys than any other size, so a [keys, runs] buffer is recognised by its shape alone.
NUM_TASKS, NUM_KEYS, NUM_RUNS = 3, 257, 5


@pytest.fixture(scope="module", params=[jnp.float32, jnp.float64], ids=["float32", "float64"])
def tracker(request):
    rng = np.random.default_rng(0)
    shape = (NUM_TASKS, NUM_KEYS)
    library = NormalGamma(rng.normal(0, 1, shape), rng.uniform(2, 20, shape), rng.uniform(2, 10, shape),
                          rng.uniform(1, 5, shape))
    return Tracker.build(NormalGamma(*(jnp.asarray(x, request.param) for x in library)), 0.01, num_runs=NUM_RUNS)


def scan_body_copies(tracker):
    """The ``copy`` instructions of ``[keys, runs]`` buffers in the compiled scan of ``Tracker.update``."""
    keys = jnp.zeros(16, jnp.int32)
    rewards = jnp.zeros(16, tracker.tables.loc.dtype)

    def run(keys, rewards):
        return jax.lax.scan(lambda s, x: (tracker.update(s, *x), None), tracker.init(), (keys, rewards))[0]

    hlo = jax.jit(run).lower(keys, rewards).compile().as_text()
    body = re.search(r"while\(.*body=%?([\w.\-]+)", hlo).group(1)
    computation = re.search(rf"^%?{re.escape(body)} .*?^}}", hlo, re.DOTALL | re.MULTILINE).group(0)
    return re.findall(rf"= \w+\[{NUM_KEYS},{NUM_RUNS}\]\{{[\d,]+\}} copy\(", computation)


def test_compiled_scan_of_update_copies_no_runs_statistics_buffer(tracker):
    assert scan_body_copies(tracker) == []


def test_the_copy_check_catches_the_rows_read_after_the_write(tracker, monkeypatch):
    # Planted: the key's rows read straight from the buffers, as before stop 42. XLA then
    # re-reads them after the in-place write and copies every [keys, runs] buffer at each
    # step (a float32 single-agent update at 256 runs and 3,200 keys ran 16 times slower).
    def unbarriered(self, state, key, run_entry):
        valid = state.stats_entry[key] == run_entry
        return RewardStats(*(jnp.where(valid, x[key], 0.0) for x in state.run_stats))

    monkeypatch.setattr(Tracker, "_run_stats_at", unbarriered)
    assert scan_body_copies(tracker)
