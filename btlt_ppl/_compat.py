"""Old import paths of btlt_ppl 0.1, kept for one release with a ``DeprecationWarning``.

The package was split into layers (``btlt_ppl.inference``, ``btlt_ppl.envs``,
``btlt_ppl.learning``, ``btlt_ppl.validation``): ``import btlt_ppl.localize``
and the other 0.1 module paths still work, and return a module holding the
same public names, but warn once that they go away in the next release.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings

#: Old module -> the new modules whose public names it re-exports.
MOVED = {
    "btlt_ppl._checks": ("btlt_ppl.inference.checks",),
    "btlt_ppl.normal_gamma": ("btlt_ppl.inference.normal_gamma",),
    "btlt_ppl.priors": ("btlt_ppl.inference.priors",),
    "btlt_ppl.localize": (
        "btlt_ppl.inference.likelihoods",
        "btlt_ppl.inference.task_posterior",
        "btlt_ppl.inference.novelty",
        "btlt_ppl.inference.localizer",
        "btlt_ppl.inference.priors",
    ),
    "btlt_ppl.similarity": ("btlt_ppl.inference.similarity",),
    "btlt_ppl.keys": ("btlt_ppl.envs.keys", "btlt_ppl.learning.library"),
    "btlt_ppl.library": ("btlt_ppl.learning.library",),
    "btlt_ppl.agents": ("btlt_ppl.learning.agents",),
    "btlt_ppl.rollout": ("btlt_ppl.learning.rollout",),
    "btlt_ppl.transfer": ("btlt_ppl.learning.transfer", "btlt_ppl.inference.similarity"),
    "btlt_ppl.distributed": ("btlt_ppl.validation.sweeps",),
    "btlt_ppl.validation._result": ("btlt_ppl.validation.results",),
    "btlt_ppl.validation._libraries": ("btlt_ppl.validation.libraries",),
    "btlt_ppl.validation._sizes": ("btlt_ppl.validation.sizes",),
}

#: Old module -> {old name: (module, new name)} for names renamed in the move.
RENAMED = {
    "btlt_ppl.normal_gamma": {"expected_variance": ("btlt_ppl.inference.normal_gamma", "variance_mean")},
    "btlt_ppl.localize": {
        "expected_variance": ("btlt_ppl.inference.normal_gamma", "variance_mean"),
        # 0.1's METHODS held the posterior methods only.
        "METHODS": ("btlt_ppl.inference.localizer", "POSTERIOR_METHODS"),
    },
    "btlt_ppl.transfer": {"localize": ("btlt_ppl.learning.rollout", "replay_state")},
}


def _public(module) -> dict:
    names = getattr(module, "__all__", None) or [n for n in vars(module) if not n.startswith("_")]
    return {name: getattr(module, name) for name in names}


class _Loader(importlib.abc.Loader):
    def create_module(self, spec):
        return types.ModuleType(spec.name)

    def exec_module(self, module):
        targets = MOVED[module.__name__]
        warnings.warn(
            f"{module.__name__} is deprecated and goes away in the next release; "
            f"import from {', '.join(targets)}",
            DeprecationWarning,
            stacklevel=2,
        )
        exported = {}
        for target in targets:
            exported.update(_public(importlib.import_module(target)))
        for old, (target, new) in RENAMED.get(module.__name__, {}).items():
            exported[old] = getattr(importlib.import_module(target), new)
        module.__dict__.update(exported)
        module.__all__ = sorted(exported)


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        if fullname in MOVED:
            return importlib.util.spec_from_loader(fullname, _Loader())
        return None


def install() -> None:
    """Put the finder of the old paths in front of the import system (idempotent)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())
