"""pytest plugin: reproducible per-test seeds and a switch between small and full sizes.

Registered through the ``pytest11`` entry point, so installing ``btlt_ppl``
makes it available (load it by hand with ``-p btlt_ppl.testing.plugin``).

Options
-------
``--btlt-full``
    Run calibration tests at full size (``btlt_size(small, large)`` returns
    ``large``); without it they run small, for a quick suite.
``--btlt-seed N``
    Base seed (default 0) mixed into every test's seed, to re-run a suite
    on fresh random numbers.

Fixtures
--------
``btlt_seed``
    An ``int`` in ``[0, 2**31)`` from the base seed and the test's node id:
    the same test gets the same seed on every run and in any order or
    selection, and different tests get independent ones.
``btlt_key``
    ``jax.random.key(btlt_seed)``.
``btlt_rng``
    ``numpy.random.default_rng(btlt_seed)``.
``btlt_full``
    Whether ``--btlt-full`` was given.
``btlt_size``
    ``btlt_size(small, large)``: ``large`` under ``--btlt-full``, else ``small``.
"""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

__all__ = ["btlt_full", "btlt_key", "btlt_rng", "btlt_seed", "btlt_size", "node_seed"]


def node_seed(node_id: str, base_seed: int = 0) -> int:
    """The seed of a test: the first 31 bits of ``sha256(f"{base_seed}:{node_id}")``.

    A cryptographic hash rather than :func:`hash`, whose value changes between
    interpreter runs (``PYTHONHASHSEED``).
    """
    digest = hashlib.sha256(f"{base_seed}:{node_id}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFF_FFFF


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("btlt_ppl", "btlt_ppl calibration tests")
    group.addoption(
        "--btlt-full",
        action="store_true",
        default=False,
        help="run btlt_ppl calibration tests at full size (btlt_size returns its large value)",
    )
    group.addoption(
        "--btlt-seed",
        type=int,
        default=0,
        help="base seed mixed into every test's btlt_seed / btlt_key (default 0)",
    )


def pytest_report_header(config: pytest.Config) -> str:
    size = "full" if config.getoption("btlt_full") else "small"
    return f"btlt_ppl: {size} sizes, base seed {config.getoption('btlt_seed')}"


@pytest.fixture
def btlt_seed(request: pytest.FixtureRequest) -> int:
    """A reproducible seed derived from the base seed and the test's node id."""
    return node_seed(request.node.nodeid, request.config.getoption("btlt_seed"))


@pytest.fixture
def btlt_key(btlt_seed: int):
    """``jax.random.key(btlt_seed)``: a typed JAX key unique to this test."""
    # Imported here, not at module level: the plugin loads in every pytest run
    # of an environment with btlt_ppl installed, and importing JAX costs seconds.
    import jax

    return jax.random.key(btlt_seed)


@pytest.fixture
def btlt_rng(btlt_seed: int) -> np.random.Generator:
    """``numpy.random.default_rng(btlt_seed)``."""
    return np.random.default_rng(btlt_seed)


@pytest.fixture
def btlt_full(request: pytest.FixtureRequest) -> bool:
    """Whether ``--btlt-full`` was given."""
    return bool(request.config.getoption("btlt_full"))


@pytest.fixture
def btlt_size(btlt_full: bool):
    """``size(small, large)``: ``large`` under ``--btlt-full``, else ``small``."""

    def size(small, large):
        return large if btlt_full else small

    return size
