"""The tracking filter's update writes one key's row of the runs' statistics per reward, O(n_tasks + num_runs)."""

import jax.numpy as jnp
import numpy as np
import pytest
from compiled_scan import scan_body_copies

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


def copies(tracker):
    """The ``[keys, runs]`` buffer copies in the compiled scan of 16 ``Tracker.update`` steps."""
    xs = (jnp.zeros(16, jnp.int32), jnp.zeros(16, tracker.tables.loc.dtype))
    return scan_body_copies(tracker.update, tracker.init(), xs, (NUM_KEYS, NUM_RUNS))


def test_compiled_scan_of_update_copies_no_runs_statistics_buffer(tracker):
    assert copies(tracker) == []


def test_the_copy_check_catches_the_rows_read_after_the_write(tracker, monkeypatch):
    # Planted: the key's rows read straight from the buffers, as before stop 42. XLA then
    # re-reads them after the in-place write and copies every [keys, runs] buffer at each
    # step (a float32 single-agent update at 256 runs and 3,200 keys ran 16 times slower).
    def unbarriered(state, key):
        return RewardStats(*(x[key] for x in state.run_stats)), state.stats_entry[key]

    monkeypatch.setattr(Tracker, "_key_rows", staticmethod(unbarriered))
    assert copies(tracker)
