"""The suite contract and the registry of the report's suites.

A validation suite is a module that follows :class:`Suite`: a ``TITLE``, its
``SIZES`` per profile, ``run(profile, seed, progress, **options)`` returning a
labelled result (:mod:`btlt_ppl.validation.results`), ``plot(result)`` drawing
figures from the saved result only, and ``describe(result)`` saying what the
numbers show. :data:`SUITES` lists them in report order, with the options each
``run`` accepts; the report and the CLI read this table.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType
from typing import Protocol

from btlt_ppl.validation.sizes import PROFILES

__all__ = ["PROFILES", "SUITES", "Suite", "SuiteEntry", "entry", "load"]


class Suite(Protocol):
    """What a suite module provides (checked by :func:`load`)."""

    TITLE: str
    SIZES: dict

    def run(self, profile: str, seed: int = 0, progress: bool = True, **options): ...

    def plot(self, result) -> dict: ...

    def describe(self, result) -> str: ...


@dataclass(frozen=True)
class SuiteEntry:
    """One row of the registry.

    Parameters
    ----------
    name : str
        The suite's name in the report and on the command line.
    module : str
        The module that implements :class:`Suite`.
    reward_key : bool
        Its ``run`` takes ``reward_key`` (the keying of the library it localizes with).
    runner : bool
        Its ``run`` takes ``runner``, a :class:`~btlt_ppl.validation.sweeps.SweepRunner`.
    """

    name: str
    module: str
    reward_key: bool = False
    runner: bool = False

    def options(self, *, reward_key: str, runner) -> dict:
        """The keyword options of this suite's ``run``, from the report's settings."""
        out = {}
        if self.reward_key:
            out["reward_key"] = reward_key
        if self.runner:
            out["runner"] = runner
        return out


#: The report's suites, in report order.
SUITES = (
    SuiteEntry("conjugacy", "btlt_ppl.validation.conjugacy"),
    SuiteEntry("sbc", "btlt_ppl.validation.sbc", runner=True),
    SuiteEntry("slip", "btlt_ppl.validation.slip", runner=True),
    SuiteEntry("thresholds", "btlt_ppl.validation.thresholds", runner=True),
    SuiteEntry("calibration", "btlt_ppl.validation.calibration", reward_key=True),
    SuiteEntry("similarity", "btlt_ppl.validation.similarity"),
    SuiteEntry("novelty", "btlt_ppl.validation.novelty"),
    SuiteEntry("transfer", "btlt_ppl.validation.transfer"),
    SuiteEntry("tracking", "btlt_ppl.validation.tracking"),
    SuiteEntry("active", "btlt_ppl.validation.active"),
)


def entry(name: str, suites=SUITES) -> SuiteEntry:
    """The registry row named ``name``, or ``ValueError`` listing the names."""
    for row in suites:
        if row.name == name:
            return row
    raise ValueError(f"unknown suite {name!r}; choose from {[row.name for row in suites]}")


def load(row: SuiteEntry) -> ModuleType:
    """Import the suite module of ``row`` and check that it follows :class:`Suite`."""
    module = importlib.import_module(row.module)
    missing = [a for a in ("TITLE", "SIZES", "run", "plot", "describe") if not hasattr(module, a)]
    if missing:
        raise TypeError(f"suite {row.name!r} ({row.module}) lacks {', '.join(missing)} of the suite contract")
    absent = [p for p in PROFILES if p not in module.SIZES]
    if absent:
        raise TypeError(f"suite {row.name!r} ({row.module}) has no SIZES for profile(s) {absent}")
    return module
