"""Eager argument checks for the public boundary.

Every check looks at concrete values only. Inside ``jit``, ``vmap`` or ``scan``
the arguments are tracers and the checks return at once, so they cost nothing in
compiled kernels: validation happens where a user calls the library, before
tracing, and never inside a hot loop.
"""

from __future__ import annotations

import jax
import numpy as np


def concrete(x):
    """Return ``x`` as a NumPy array, or ``None`` when it is a JAX tracer."""
    if isinstance(x, jax.core.Tracer):
        return None
    return np.asarray(x)


def _first_bad(mask: np.ndarray) -> str:
    index = tuple(int(i) for i in np.argwhere(mask)[0])
    return "" if not index else f" at index {index}"


def check_finite(name: str, x) -> None:
    """Raise ``ValueError`` when a concrete ``x`` holds NaN or infinity."""
    value = concrete(x)
    if value is None:
        return
    bad = ~np.isfinite(value)
    if bad.any():
        raise ValueError(
            f"{name} must be finite; got {value[bad].flat[0]!r}{_first_bad(bad)}"
        )


def check_positive(name: str, x) -> None:
    """Raise ``ValueError`` unless every concrete entry of ``x`` is finite and > 0."""
    value = concrete(x)
    if value is None:
        return
    bad = ~(np.isfinite(value) & (value > 0))
    if bad.any():
        raise ValueError(
            f"{name} must be finite and > 0; got {value[bad].flat[0]!r}{_first_bad(bad)}"
        )


def check_nonnegative(name: str, x) -> None:
    """Raise ``ValueError`` unless every concrete entry of ``x`` is finite and >= 0."""
    value = concrete(x)
    if value is None:
        return
    bad = ~(np.isfinite(value) & (value >= 0))
    if bad.any():
        raise ValueError(
            f"{name} must be finite and >= 0; got {value[bad].flat[0]!r}{_first_bad(bad)}"
        )


def check_broadcastable(names: tuple[str, ...], *arrays) -> tuple[int, ...]:
    """Return the broadcast shape of ``arrays`` or name the ones that disagree."""
    shapes = [np.shape(a) for a in arrays]
    try:
        return np.broadcast_shapes(*shapes)
    except ValueError:
        listed = ", ".join(f"{n}{tuple(s)}" for n, s in zip(names, shapes))
        raise ValueError(f"shapes do not broadcast: {listed}") from None


def check_in_open_interval(name: str, x, low: float, high: float) -> None:
    """Raise ``ValueError`` unless ``low < x < high`` for a concrete scalar ``x``."""
    value = concrete(x)
    if value is None:
        return
    if not (np.all(np.isfinite(value)) and np.all(value > low) and np.all(value < high)):
        raise ValueError(f"{name} must lie in ({low}, {high}); got {value!r}")


def check_count(name: str, value, low: int = 1):
    """A concrete ``value`` as an ``int``, or ``ValueError`` unless it is an integer >= ``low``.

    Python and NumPy integers and integer 0-d arrays pass; booleans, floats
    (even integral ones) and arrays do not. A tracer is returned unchecked.
    """
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be an integer >= {low}; got {value!r}")
    array = concrete(value)
    if array is None:
        return value
    if array.ndim != 0 or not np.issubdtype(array.dtype, np.integer) or array < low:
        raise ValueError(f"{name} must be an integer >= {low}; got {value!r}")
    return int(array)


def check_choice(name: str, value, allowed: tuple) -> str:
    """``value`` or ``ValueError`` naming the ``allowed`` choices."""
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}; got {value!r}")
    return value
