"""record= keeps every step, every k-th step or the end of the same rollout, bit for bit."""

import jax
import numpy as np
import pytest

from btlt_ppl.envs.suites import four_corner_suite
from btlt_ppl.learning.library import build_library
from btlt_ppl.learning.rollout import run_localization

NUM_STEPS, NUM_SEEDS, EVERY = 60, 3, 15
PROBS = ("btlt", "trivial_bayes", "generative")


@pytest.fixture(scope="module")
def library():
    suite = four_corner_suite(num_tasks=3, slip=0.05, key=3, width=3, height=3)
    return build_library(suite, samples_per_pair=50, key=jax.random.key(0))


@pytest.fixture(scope="module")
def runs(library):
    # Task switching: the actions depend on the localizer's state, so equal
    # records also mean the three modes walked the same trajectory.
    def run(**record):
        return run_localization(
            library, None, 1, NUM_STEPS, NUM_SEEDS, policy="task_switching", key=jax.random.key(5), **record
        )

    return run(), run(record="thinned", record_every=EVERY), run(record="final")


def test_thinned_record_is_every_kth_step_of_the_full_one(runs):
    full, thinned, _ = runs
    np.testing.assert_array_equal(thinned.step, np.arange(EVERY, NUM_STEPS + 1, EVERY))
    for name in full.data_vars:
        np.testing.assert_array_equal(thinned[name], full[name].sel(step=thinned.step), err_msg=name)


def test_final_record_is_the_last_step_of_the_full_one(runs):
    full, _, final = runs
    assert "step" not in final.dims
    for name in full.data_vars:
        np.testing.assert_array_equal(final[name], full[name].isel(step=-1), err_msg=name)


def first_step_of_final_answer(best):
    """Brute force over the recorded argmaxes ``[seed, step]``: the first step (1-based) of the final run."""
    out = []
    for row in best:
        t = len(row)
        while t > 1 and row[t - 2] == row[-1]:
            t -= 1
        out.append(t)
    return np.array(out)


def test_settle_steps_equal_a_brute_force_scan_of_the_full_record(runs):
    full, _, final = runs
    for name in PROBS:
        best = full[name].argmax("task").values
        np.testing.assert_array_equal(final[f"settle_step_{name}"], first_step_of_final_answer(best), err_msg=name)
    np.testing.assert_array_equal(final["settle_step_mse"], first_step_of_final_answer(full["mse_best"].values))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"record": "some"}, "record must be one of"),
        ({"record": "thinned", "record_every": 7}, "record_every must be an integer"),
        ({"record": "thinned", "record_every": 0}, "record_every must be an integer"),
        ({"record": "thinned", "record_every": 2.0}, "record_every must be an integer"),
    ],
)
def test_bad_record_arguments_are_refused(library, kwargs, match):
    with pytest.raises(ValueError, match=match):
        run_localization(library, None, 1, NUM_STEPS, 2, key=jax.random.key(0), **kwargs)


@pytest.mark.parametrize("record", ["full", "final"])
@pytest.mark.parametrize("methods", [("btlt",), ("mse", "generative")])
def test_a_method_computed_alone_gives_the_numbers_it_gives_beside_the_others(library, runs, record, methods):
    # Reference: the all-methods rollout of the same keys. Dropping methods
    # removes their sums from the compiled loop, so this holds only if what
    # is kept is computed by the same operations: bit for bit, at XLA's
    # default level too (tests/test_compile_levels.py).
    full, _, final = runs
    alone = run_localization(
        library, None, 1, NUM_STEPS, NUM_SEEDS, policy="task_switching", key=jax.random.key(5),
        record=record, methods=methods,
    )
    both = full if record == "full" else final
    names = [n for n in alone.data_vars]
    assert names and set(names) <= set(both.data_vars)
    assert ("btlt" in names) == ("btlt" in methods) and ("trivial_bayes" not in names)
    for name in names:
        np.testing.assert_array_equal(alone[name], both[name], err_msg=name)


def test_a_method_left_out_is_not_computed(library):
    # The compiled final-record loop of BTLT alone holds fewer logarithms than
    # the one of all four methods: XLA removed the others' running sums (at
    # the time of writing, for the benchmark's 14-task library, 580 against
    # 728 HLO lines with a log, of 8,185 against 9,404 lines).
    from btlt_ppl.learning import rollout

    loc = rollout.make_localizer(library)
    params, _ = rollout._target_params(library, library.world, 0)
    keys = jax.random.split(jax.random.key(0), 2)

    def size(methods):
        lowered = rollout._batched_scan.lower(
            keys, world=library.world, params=params, localizer=loc, q_values=jax.numpy.asarray(library.q_values),
            num_steps=10, policy="random", epsilon=0.1, reward_key="pair", record="final", record_every=1,
            active=None, methods=methods,
        )
        return sum("log" in line for line in lowered.compile().as_text().splitlines())

    assert size(("btlt",)) < size(rollout.METHODS)
