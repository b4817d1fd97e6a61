"""NumPyro's handler stack is one global list: the models' entry points hold one lock while they trace.

``btlt report`` computes two suites at once on threads; without the lock an
SBC suite tracing NUTS beside the conjugacy suite's MCMC failed with
``all sites must have unique names`` (seen in a cold quick report). Each test
holds the lock, starts an entry point on a thread with shapes no other test
compiles (so it must trace), watches NumPyro's handler stack stay empty for
a while (an unlocked call pushes its handlers at once), then lets it finish.
"""

import threading
import time

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.primitives

from btlt_ppl import NormalGamma
from btlt_ppl.models.locks import HANDLER_LOCK
from btlt_ppl.models.normal_gamma import sample_nuts
from btlt_ppl.models.tracking import enumerated_log_evidence

#: Long enough for an unlocked call to have started tracing and pushed handlers:
#: with the lock removed from either entry point, the stack filled within it
#: (both tests failed, measured).
WAIT_S = 1.0


def _waits_for_the_lock(call):
    done, errors = threading.Event(), []

    def target():
        try:
            call()
        except Exception as error:  # reported below, in the test's thread
            errors.append(error)
        done.set()

    with HANDLER_LOCK:
        thread = threading.Thread(target=target)
        thread.start()
        deadline = time.perf_counter() + WAIT_S
        while time.perf_counter() < deadline:
            # The private stack NumPyro's handlers push onto (numpyro.primitives).
            assert not numpyro.primitives._PYRO_STACK, "the call ran NumPyro's handlers while another thread held the lock"
            time.sleep(0.001)
        assert not done.is_set()
    thread.join(120)
    assert done.is_set() and not errors, errors


def test_nuts_waits_for_the_handler_lock():
    prior = NormalGamma(*(jnp.asarray(x) for x in (0.0, 1.0, 2.0, 1.0)))
    reward = jnp.linspace(-1.0, 1.0, 13)
    _waits_for_the_lock(lambda: sample_nuts(jax.random.key(0), prior, reward, num_warmup=5, num_samples=5, num_chains=1))


def test_enumerated_tracking_evidence_waits_for_the_handler_lock():
    library = NormalGamma(*(jnp.asarray(np.full((2, 3), v)) for v in (0.0, 10.0, 30.0, 20.0)))
    novel = NormalGamma(*(jnp.asarray(np.full(3, v)) for v in (0.0, 1.0, 3.0, 2.0)))
    keys, rewards = jnp.asarray([0, 2, 1, 0, 2]), jnp.asarray([0.1, -0.3, 0.2, 0.0, 0.5])
    _waits_for_the_lock(lambda: enumerated_log_evidence(library, novel, keys, rewards, 0.01, jnp.log(jnp.full(3, 1 / 3))))
