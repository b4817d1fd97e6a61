r"""XLA:CPU lowers JAX's Threefry hash unrolled, as JAX lowers it on every other backend.

Every ``jax.random`` draw of the default PRNG hashes counters with
Threefry-2x32 (Salmon et al., *Parallel random numbers: as easy as 1, 2, 3*,
SC 2011): 20 rounds :math:`x_0 \leftarrow x_0 + x_1,\ x_1 \leftarrow
(x_1 \lll r) \oplus x_0` with the rotations :math:`r` of
:data:`ROTATIONS`, and after every fourth round the key schedule
:math:`k_2 = k_0 \oplus k_1 \oplus \mathtt{0x1BD11BDA}` injected with the
block number. JAX lowers the primitive (``jax.extend.random.threefry2x32_p``)
unrolled on GPU and TPU, and on the CPU as a rolled loop of five blocks of
four rounds, which keeps large programs small. In a rollout those loops are
a large part of the step: a world step draws its action, its outcome, its reward and a
reset start, and each draw and key split is a ``while`` loop of its own
(five trips, each over the chunk's 128 seeds), which XLA fuses with nothing.

:func:`install` registers the unrolled lowering for the CPU. It is the same
``uint32`` arithmetic in the same order, so every key and every draw keeps its
bits (``tests/test_threefry.py`` checks Random123's known answers, and every
kind of draw against JAX's own rolled lowering in a fresh process). Unrolled,
a draw is an elementwise chain that XLA copies into every fusion that reads
it (up to fifteen hashes a step for four draws), so the world and the agents
materialise each draw once
(``jax.lax.optimization_barrier`` in :mod:`btlt_ppl.envs.grid` and
:mod:`btlt_ppl.learning.agents`). Together, on this 2-core machine (stop 32,
256 seeds x 2,000 steps, float32, best of 8): BTLT alone with the final
record steps at 4.1-4.3M agent-steps/s against 2.7-3.1M, all four methods at
3.1-3.2M against 2.2-2.5M, and a 14-task library compiles and runs about a
fifth faster; the quick report's 248 result variables are unchanged bit for bit.

``import btlt_ppl`` calls :func:`install`; it applies to every program the
process lowers afterwards, the user's own too (same bits). Set the
environment variable ``BTLT_THREEFRY=rolled`` before the import to keep JAX's
rolled loop.
"""

from __future__ import annotations

import os

import numpy as np

#: Threefry-2x32's rotation constants: rounds 1-4, 9-12 and 17-20 use the
#: first row, rounds 5-8 and 13-16 the second.
ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
#: The key schedule's parity constant.
PARITY = 0x1BD11BDA
#: ``BTLT_THREEFRY``'s values.
CHOICES = ("unrolled", "rolled")

_installed = False


def _rotate_left(x, d: int):
    return (x << np.uint32(d)) | (x >> np.uint32(32 - d))


def threefry2x32_unrolled(key1, key2, x1, x2):
    """Threefry-2x32 with 20 rounds on ``uint32`` arrays, unrolled: ``(x1, x2)`` hashed under the key ``(key1, key2)``."""
    ks = (key1, key2, key1 ^ key2 ^ np.uint32(PARITY))
    x0, x1 = x1 + ks[0], x2 + ks[1]
    for block in range(5):
        for r in ROTATIONS[block % 2]:
            x0 = x0 + x1
            x1 = _rotate_left(x1, r) ^ x0
        x0 = x0 + ks[(block + 1) % 3]
        x1 = x1 + ks[(block + 2) % 3] + np.uint32(block + 1)
    return x0, x1


def install() -> bool:
    """Register :func:`threefry2x32_unrolled` as the CPU lowering of ``threefry2x32_p``; True when it is in place.

    Idempotent. Does nothing when ``BTLT_THREEFRY`` is ``"rolled"``.

    Raises
    ------
    ValueError
        When ``BTLT_THREEFRY`` is set to something other than ``"unrolled"`` or ``"rolled"``.
    """
    global _installed
    choice = os.environ.get("BTLT_THREEFRY", "unrolled")
    if choice not in CHOICES:
        raise ValueError(f"BTLT_THREEFRY must be one of {CHOICES}; got {choice!r}")
    if choice == "rolled" or _installed:
        return _installed
    from jax.extend.random import threefry2x32_p
    from jax.interpreters import mlir

    # Emitted inline, as the CPU's rolled rule is (JAX emits its unrolled rule
    # out of line elsewhere; on the CPU that was no faster: 3.39-3.46M
    # agent-steps/s against 2.96-3.55M inline, in the noise).
    rule = mlir.lower_fun(threefry2x32_unrolled, multiple_results=True)
    mlir.register_lowering(threefry2x32_p, rule, platform="cpu")
    _installed = True
    return True
