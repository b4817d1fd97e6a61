"""NumPyro loaded whole, also where ArviZ has made it a lazy module.

``import arviz`` (arviz_base's ``io_numpyro``) puts ``numpyro`` into
``sys.modules`` as a :class:`importlib.util.LazyLoader` module. A later
``import numpyro.distributions`` then loads the package but leaves its
submodules unbound as attributes (``numpyro.distributions.distribution``,
``.continuous``, ...), and every NUTS run over a constrained site fails in
``numpyro.factor`` with ``AttributeError: module 'numpyro.distributions' has
no attribute 'distribution'`` (NumPyro 0.22, arviz-base 1.3). Measured:
``import arviz; import numpyro.distributions`` leaves 12 submodules unbound.
:func:`load` loads NumPyro now and binds every loaded submodule to its
parent, as an import does; importing this module calls it, and
``import btlt_ppl`` imports it before anything that imports NumPyro
(``tests/test_numpyro_import.py``).
"""

from __future__ import annotations

import sys


def load() -> None:
    """Load ``numpyro`` if it is lazy, and bind each loaded ``numpyro.*`` submodule to its parent package."""
    import numpyro

    numpyro.__version__  # noqa: B018  (an attribute read executes a lazy module)
    for name, module in list(sys.modules.items()):  # a snapshot: hasattr may import
        parent, _, child = name.rpartition(".")
        if name.startswith("numpyro.") and module is not None and parent in sys.modules:
            if not hasattr(sys.modules[parent], child):
                setattr(sys.modules[parent], child, module)


load()
