"""One lock for NumPyro's effect handlers.

NumPyro keeps its handler stack in one module-level list, shared by every
thread: two threads that run or trace models at once push their handlers onto
the same stack and see each other's sample sites (``AssertionError: all sites
must have unique names``). ``btlt report`` computes two suites at once on
threads (``--lanes``), so every entry point of ``btlt_ppl.models`` (and of
``btlt_ppl.validation.task_identity``) that runs NumPyro's handlers (MCMC,
``log_density``) holds :data:`HANDLER_LOCK`. Inside a ``jit`` or ``vmap`` the
lock is held while the model is traced, not while the compiled program runs.
"""

from __future__ import annotations

import threading

__all__ = ["HANDLER_LOCK"]

#: Re-entrant, so a locked call may call another.
HANDLER_LOCK = threading.RLock()
