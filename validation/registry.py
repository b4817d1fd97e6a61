"""The suite contract and the registry of the report's suites.

A validation suite is a module that follows :class:`Suite`: a ``TITLE``, its
``SIZES`` per profile, ``run(profile, seed, progress, **options)`` returning a
labelled result (:mod:`btlt_ppl.validation.results`), ``plot(result)`` drawing
figures from the saved result only, and ``describe(result)`` saying what the
numbers show. :data:`SUITES` lists them in report order, with the options each
``run`` accepts and its estimated wall time; the report (its progress bar's
ETA) and the CLI (``btlt list``) read this table.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType
from typing import Protocol

from btlt_ppl.validation.sizes import PROFILES

__all__ = ["PROFILES", "PROFILE_SCALE", "SUITES", "Suite", "SuiteEntry", "entry", "load"]

#: Rough wall-time factor of a profile relative to quick (not measured per suite:
#: an order of magnitude for the ETA).
PROFILE_SCALE = {"tiny": 0.2, "quick": 1.0, "paper": 20.0}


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
    quick_seconds : float, optional
        Measured wall seconds of the suite at the quick profile, seed 0, in a
        ``btlt report`` with a warm persistent compilation cache; ``None`` when
        not measured.
    paper_seconds : float, optional
        Measured wall seconds of the suite at the paper profile, seed 0, in a
        cold two-lane ``btlt report --profile paper`` (so with another suite
        beside it); ``None`` when not measured, and the paper estimate is
        then :attr:`quick_seconds` scaled.
    """

    name: str
    module: str
    reward_key: bool = False
    runner: bool = False
    quick_seconds: float | None = None
    paper_seconds: float | None = None

    def estimated_seconds(self, profile: str) -> float | None:
        """:attr:`paper_seconds` for the paper profile where measured, else :attr:`quick_seconds` scaled to ``profile`` by :data:`PROFILE_SCALE`; ``None`` when unmeasured.

        Raises
        ------
        ValueError
            For a profile outside :data:`PROFILES`.
        """
        if profile not in PROFILE_SCALE:
            raise ValueError(f"profile must be one of {PROFILES}; got {profile!r}")
        if profile == "paper" and self.paper_seconds is not None:
            return self.paper_seconds
        return None if self.quick_seconds is None else self.quick_seconds * PROFILE_SCALE[profile]

    def options(self, *, reward_key: str, runner) -> dict:
        """The keyword options of this suite's ``run``, from the report's settings."""
        out = {}
        if self.reward_key:
            out["reward_key"] = reward_key
        if self.runner:
            out["runner"] = runner
        return out


#: The report's suites, in report order. ``quick_seconds``: the warm quick
#: report on an idle 2-core machine, one suite at a time (`btlt report --lanes 1`), each run alone.
#: ``paper_seconds``: one cold `btlt report --profile paper` on that machine, idle, two lanes
#: started longest first (stop 29's last: 17 min 0 s in all), so each beside another suite.
SUITES = (
    SuiteEntry("conjugacy", "btlt_ppl.validation.conjugacy", quick_seconds=7.5, paper_seconds=70.1),
    SuiteEntry("sbc", "btlt_ppl.validation.sbc", runner=True, quick_seconds=10.6, paper_seconds=97.4),
    SuiteEntry("slip", "btlt_ppl.validation.slip", runner=True, quick_seconds=27.7, paper_seconds=140.0),
    SuiteEntry("thresholds", "btlt_ppl.validation.thresholds", runner=True, quick_seconds=18.2, paper_seconds=172.5),
    SuiteEntry("calibration", "btlt_ppl.validation.calibration", reward_key=True, quick_seconds=10.6, paper_seconds=86.1),
    SuiteEntry("similarity", "btlt_ppl.validation.similarity", quick_seconds=3.9, paper_seconds=47.8),
    SuiteEntry("novelty", "btlt_ppl.validation.novelty", quick_seconds=19.2, paper_seconds=262.7),
    SuiteEntry("transfer", "btlt_ppl.validation.transfer", quick_seconds=9.7, paper_seconds=161.4),
    SuiteEntry("tracking", "btlt_ppl.validation.tracking", quick_seconds=28.5, paper_seconds=332.6),
    SuiteEntry("active", "btlt_ppl.validation.active", quick_seconds=22.6, paper_seconds=635.1),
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
