"""The suites' shared libraries: one build per library in a process, however the call is spelled."""

import numpy as np
import pytest

from btlt_ppl.validation import libraries

TINY = dict(num_tasks=2, samples_per_pair=4, width=3, height=3)


@pytest.fixture
def builds(monkeypatch):
    """The ``(suite, samples_per_pair, seed, reward_key)`` of every build; each returns a fresh stand-in library."""
    calls = []
    monkeypatch.setattr(libraries, "_learn", lambda *args: calls.append(args) or object())
    libraries._learned.cache_clear()
    yield calls
    libraries._learned.cache_clear()


def test_spellings_of_one_library_share_one_build(builds):
    first = libraries.four_corner_library(0.01, 2, 4, 0, 3, 3)
    spelled = [
        libraries.four_corner_library(slip=0.01, **TINY),
        libraries.four_corner_library(reward_key="pair", seed=0, **TINY, slip=np.float64(0.01)),
        libraries.four_corner_library(slip=0.01, **{**TINY, "width": np.int64(3)}, seed=0),
    ]
    assert all(lib is first for lib in spelled) and len(builds) == 1
    assert libraries.four_corner_library(slip=0.01, **TINY, reward_key="transition") is not first
    assert libraries.single_goal_library(slip=0.01, **TINY) is not first
    assert libraries.four_corner_library(slip=0.01, **TINY, seed=1) is not first
    assert [b[1:] for b in builds] == [(4, 0, "pair"), (4, 0, "transition"), (4, 0, "pair"), (4, 1, "pair")]
