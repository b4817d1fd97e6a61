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


def _check_entries(name: str, x, holds, requirement: str) -> None:
    """Raise ``ValueError`` naming the first concrete entry of ``x`` where ``holds`` fails."""
    value = concrete(x)
    if value is None:
        return
    bad = ~holds(value)
    if bad.any():
        raise ValueError(f"{name} must be {requirement}; got {value[bad].flat[0]!r}{_first_bad(bad)}")


def check_finite(name: str, x) -> None:
    """Raise ``ValueError`` when a concrete ``x`` holds NaN or infinity."""
    _check_entries(name, x, np.isfinite, "finite")


def check_positive(name: str, x) -> None:
    """Raise ``ValueError`` unless every concrete entry of ``x`` is finite and > 0."""
    _check_entries(name, x, lambda v: np.isfinite(v) & (v > 0), "finite and > 0")


def check_nonnegative(name: str, x) -> None:
    """Raise ``ValueError`` unless every concrete entry of ``x`` is finite and >= 0."""
    _check_entries(name, x, lambda v: np.isfinite(v) & (v >= 0), "finite and >= 0")


def check_broadcastable(names: tuple[str, ...], *arrays) -> tuple[int, ...]:
    """Return the broadcast shape of ``arrays`` or name the ones that disagree."""
    shapes = [np.shape(a) for a in arrays]
    try:
        return np.broadcast_shapes(*shapes)
    except ValueError:
        listed = ", ".join(f"{n}{tuple(s)}" for n, s in zip(names, shapes))
        raise ValueError(f"shapes do not broadcast: {listed}") from None


def check_in_open_interval(name: str, x, low: float, high: float, *, elementwise: bool = False) -> None:
    """Raise unless ``low < x < high`` for a concrete ``x``: one real number, or with ``elementwise`` every entry of an array.

    Raises
    ------
    TypeError
        When ``x`` is not one real number (a string, a boolean, a complex
        number, an array without ``elementwise``), or with ``elementwise``
        not an array of real numbers.
    ValueError
        Naming ``name``, the interval and the first entry outside it.
    """
    value = concrete(x)
    if value is None:
        return
    if value.ndim == 0 or not elementwise:
        check_real(name, x)
    elif value.dtype.kind not in "iuf":
        raise TypeError(f"{name} must hold real numbers; got an array of dtype {value.dtype}")
    bad = ~(np.isfinite(value) & (value > low) & (value < high))
    if bad.any():
        got = value if value.ndim == 0 else value[bad].flat[0].item()
        raise ValueError(f"{name} must lie in ({low}, {high}); got {got!r}{_first_bad(bad)}")


def check_count(name: str, value, low: int = 1, high: int | None = None):
    """A concrete ``value`` as an ``int``, or ``ValueError`` unless it is an integer in ``[low, high]``.

    Python and NumPy integers and integer 0-d arrays pass; booleans, floats
    (even integral ones), strings and arrays do not. A tracer is returned
    unchecked.

    Parameters
    ----------
    name : str
        The argument's name, for the message.
    value : int
        The value to check.
    low : int, optional
        Smallest allowed value. Default 1.
    high : int, optional
        Largest allowed value; default unbounded.

    Raises
    ------
    ValueError
        Naming ``name`` and the allowed range.
    """
    allowed = f">= {low}" if high is None else f"in [{low}, {high}]"
    message = f"{name} must be an integer {allowed}; got {value!r}"
    if isinstance(value, (bool, np.bool_, str, bytes)):
        raise ValueError(message)
    if isinstance(value, jax.core.Tracer):
        return value
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):
        raise ValueError(message) from None
    if array.ndim != 0 or not np.issubdtype(array.dtype, np.integer):
        raise ValueError(message)
    if array < low or (high is not None and array > high):
        raise ValueError(message)
    return int(array)


def check_real(name: str, value) -> float:
    """A concrete ``value`` as a ``float``, or ``TypeError`` unless it is one real number.

    Strings, booleans, complex numbers and arrays with more than one entry are
    rejected (a setting is one number). A tracer is returned unchecked.

    Raises
    ------
    TypeError
        Naming ``name`` when ``value`` is not one real number.
    """
    if isinstance(value, jax.core.Tracer):
        return value
    if isinstance(value, (str, bytes, bool, np.bool_)):
        raise TypeError(f"{name} must be a real number; got {type(value).__name__} {value!r}")
    try:
        array = np.asarray(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number; got {type(value).__name__}") from None
    if array.ndim != 0 or not (np.issubdtype(array.dtype, np.integer) or np.issubdtype(array.dtype, np.floating)):
        raise TypeError(
            f"{name} must be a real number (a scalar); got {array.dtype} array of shape {array.shape}"
        )
    return float(array)


def check_index(name: str, x, size: int) -> None:
    """Raise unless every concrete entry of ``x`` is an integer in ``[0, size)``.

    Raises
    ------
    ValueError
        Naming ``name``, the range and the first entry outside it, or the
        dtype when ``x`` does not hold integers.
    """
    value = concrete(x)
    if value is None:
        return
    if not np.issubdtype(value.dtype, np.integer):
        raise ValueError(f"{name} must hold integers in [0, {size}); got dtype {value.dtype}")
    bad = (value < 0) | (value >= size)
    if bad.any():
        raise ValueError(
            f"{name} must lie in [0, {size}); got {value[bad].flat[0]!r}{_first_bad(bad)}"
        )


def check_weight(name: str, x) -> None:
    """Raise ``ValueError`` unless every concrete entry of ``x`` is 0 or 1 (a mask)."""
    value = concrete(x)
    if value is None:
        return
    bad = ~((value == 0) | (value == 1))
    if bad.any():
        raise ValueError(f"{name} must be 0 or 1 (a mask); got {value[bad].flat[0]!r}{_first_bad(bad)}")


def check_choice(name: str, value, allowed: tuple) -> str:
    """``value`` or ``ValueError`` naming the ``allowed`` choices."""
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name} must be one of {allowed}; got {value!r}")
    return value
