"""Read a compiled ``lax.scan``: the buffer copies in its loop body (shared by the cost tests of the updates)."""

import re

import jax


def scan_body_copies(step_fn, init, xs, shape) -> list[str]:
    """The ``copy`` instructions of ``shape``-sized buffers in the while body of ``scan(step_fn, init, xs)``, compiled.

    A copy there is a state buffer duplicated at every step, the ``O(size)``
    per update that an in-place scatter should avoid.
    """

    def run(xs):
        return jax.lax.scan(lambda s, x: (step_fn(s, *x), None), init, xs)[0]

    hlo = jax.jit(run).lower(xs).compile().as_text()
    body = re.search(r"while\(.*body=%?([\w.\-]+)", hlo).group(1)
    computation = re.search(rf"^%?{re.escape(body)} .*?^}}", hlo, re.DOTALL | re.MULTILINE).group(0)
    dims = ",".join(str(d) for d in shape)
    return re.findall(rf"= \w+\[{dims}\]\{{[\d,]+\}} copy\(", computation)
