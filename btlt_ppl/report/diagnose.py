r"""Verdicts of a saved report, read back from its results alone (``btlt diagnose``).

A report folder holds ``results.nc`` (one DataTree, a group per suite), the
per-suite ``<suite>.nc`` files and ``summary.json``. :func:`diagnose` reads the
checks from the netCDF results, not from the summary: every labelled node's
``check_passed`` and, where the suite recorded them, ``check_value`` and
``check_threshold`` (:func:`btlt_ppl.validation.results.make_result`). A failed
check is then reported with its distance from the bound,

.. math::

    \Delta = v - t, \qquad \rho = v / t,

for value :math:`v` and threshold :math:`t`. Checks that record no margin but
are named ``<var>_below_<t>`` or ``<var>_above_<t>`` (``z_below_4``,
``ess_above_400``, ``r_hat_below_1_01``; an underscore after the first digit
is a decimal point) are measured on the node's variable ``<var>``: its largest
value for ``below`` (largest :math:`|z|` for ``z``), its smallest for
``above``. The verdicts are compared with ``summary.json``; a disagreement is
reported, since it means the folder was changed after it was written.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import xarray as xr

__all__ = ["CheckVerdict", "Diagnosis", "diagnose", "format_diagnosis"]

RESULTS_FILE = "results.nc"
SUMMARY_FILE = "summary.json"

_BOUND_NAME = re.compile(r"^(?P<var>[a-z][a-z_0-9]*?)_(?P<side>below|above)_(?P<bound>\d+(?:_\d+)?)$")


@dataclass(frozen=True)
class CheckVerdict:
    """One check of a saved report.

    Parameters
    ----------
    suite : str
        The suite's name.
    check : str
        ``node/check`` path inside the suite (as in ``summary.json``).
    passed : bool
        The saved verdict.
    value, threshold : float
        The compared number and its bound (NaN when unknown).
    detail : str
        How the value was found, or why it is unknown.
    """

    suite: str
    check: str
    passed: bool
    value: float
    threshold: float
    detail: str


@dataclass(frozen=True)
class Diagnosis:
    """Every check of a report, and where the saved summary disagrees."""

    report: str
    verdicts: tuple[CheckVerdict, ...]
    mismatches: tuple[str, ...]

    @property
    def passed(self) -> bool:
        """Every check holds and the summary agrees with the results."""
        return all(v.passed for v in self.verdicts) and not self.mismatches

    def to_json(self) -> dict:
        """Machine output: ``passed``, ``mismatches`` and every verdict (NaN as None)."""

        def clean(x):
            return None if isinstance(x, float) and math.isnan(x) else x

        return {
            "report": self.report,
            "passed": self.passed,
            "num_checks": len(self.verdicts),
            "num_failed": sum(not v.passed for v in self.verdicts),
            "mismatches": list(self.mismatches),
            "checks": [{k: clean(x) for k, x in asdict(v).items()} for v in self.verdicts],
        }


def _named_margin(ds: xr.Dataset, check: str) -> tuple[float, float, str]:
    match = _BOUND_NAME.match(check)
    if match is None or match["var"] not in ds.data_vars:
        return math.nan, math.nan, "no margin recorded"
    values = np.asarray(ds[match["var"]].values, dtype=float)
    threshold = float(match["bound"].replace("_", ".", 1))
    if match["var"] == "z":
        values = np.abs(values)
    value = float(np.nanmax(values) if match["side"] == "below" else np.nanmin(values))
    which = "largest" if match["side"] == "below" else "smallest"
    label = "|z|" if match["var"] == "z" else match["var"]
    return value, threshold, f"{which} {label}, bound from the check's name"


def _node_verdicts(suite: str, path: str, ds: xr.Dataset) -> list[CheckVerdict]:
    prefix = "" if path in ("", ".", "/") else path.strip("/") + "/"
    out = []
    for i, (check, ok) in enumerate(zip(ds["check"].values, ds["check_passed"].values)):
        check = str(check)
        value = float(ds["check_value"].values[i]) if "check_value" in ds else math.nan
        threshold = float(ds["check_threshold"].values[i]) if "check_threshold" in ds else math.nan
        detail = "recorded by the suite"
        if math.isnan(value):
            value, threshold, detail = _named_margin(ds, check)
        out.append(CheckVerdict(suite, prefix + check, bool(ok), value, threshold, detail))
    return out


def _suite_trees(folder: Path, names) -> dict[str, xr.DataTree]:
    from btlt_ppl.validation.results import load_result

    combined = folder / RESULTS_FILE
    if combined.exists():
        with xr.open_datatree(combined, engine="h5netcdf") as tree:
            tree = tree.load()
        return {name: tree[name] for name in tree.children}
    trees = {}
    for name in names:
        path = folder / f"{name}.nc"
        if path.exists():
            result = load_result(path)
            trees[name] = result if isinstance(result, xr.DataTree) else xr.DataTree(result)
    return trees


def diagnose(report_dir) -> Diagnosis:
    """Read every check of the report in ``report_dir`` from its saved results.

    Parameters
    ----------
    report_dir : path
        A folder written by :func:`btlt_ppl.report.build_report`.

    Returns
    -------
    Diagnosis

    Raises
    ------
    ValueError
        When ``report_dir`` is not a folder, or holds neither ``results.nc``
        nor any ``<suite>.nc`` named in its ``summary.json``.
    """
    folder = Path(report_dir)
    if not folder.is_dir():
        raise ValueError(f"report_dir must be a report folder; {folder} is not a folder")
    summary_path = folder / SUMMARY_FILE
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {"suites": {}}
    trees = _suite_trees(folder, summary.get("suites", {}))
    if not trees:
        raise ValueError(f"{folder} holds no {RESULTS_FILE} and no suite results named in its {SUMMARY_FILE}")
    from btlt_ppl.validation.results import result_nodes

    verdicts = []
    for suite, tree in trees.items():
        root = tree.path.rstrip("/")
        for path, ds in result_nodes(tree):
            # Paths inside the suite, as the report records them, not inside results.nc.
            verdicts += _node_verdicts(suite, path.removeprefix(root), ds)
    mismatches = []
    seen = {(v.suite, v.check): v.passed for v in verdicts}
    for suite, entry in summary.get("suites", {}).items():
        for check, ok in entry.get("checks", {}).items():
            got = seen.get((suite, check))
            if got is None:
                mismatches.append(f"{suite}/{check} is in {SUMMARY_FILE} but not in the results")
            elif got != bool(ok):
                mismatches.append(
                    f"{suite}/{check}: {SUMMARY_FILE} says {'pass' if ok else 'FAIL'}, "
                    f"the results say {'pass' if got else 'FAIL'}"
                )
    return Diagnosis(str(folder), tuple(verdicts), tuple(mismatches))


def _how_far(v: CheckVerdict) -> str:
    if math.isnan(v.value):
        return f"({v.detail})"
    ratio = f", ratio {v.value / v.threshold:.3g}" if v.threshold not in (0.0,) and not math.isnan(v.threshold) else ""
    return f"value {v.value:.4g} against bound {v.threshold:.4g}: off by {v.value - v.threshold:+.4g}{ratio} ({v.detail})"


def format_diagnosis(diagnosis: Diagnosis) -> str:
    """Text in the manner of CmdStan's ``diagnose``: per suite, its verdict, then each failure and by how much."""
    lines = [f"Diagnosing the report in {diagnosis.report}", ""]
    suites = dict.fromkeys(v.suite for v in diagnosis.verdicts)
    for suite in suites:
        own = [v for v in diagnosis.verdicts if v.suite == suite]
        failed = [v for v in own if not v.passed]
        lines.append(f"Checking {suite}...")
        if not failed:
            lines.append(f"  All {len(own)} checks hold.")
        else:
            lines.append(f"  {len(failed)} of {len(own)} checks fail:")
            lines += [f"  FAIL {v.check}: {_how_far(v)}" for v in failed]
        lines.append("")
    lines += [f"Mismatch: {m}" for m in diagnosis.mismatches]
    total = len(diagnosis.verdicts)
    num_failed = sum(not v.passed for v in diagnosis.verdicts)
    lines.append(
        "Processing complete, no problems detected."
        if diagnosis.passed
        else f"Processing complete: {num_failed} of {total} checks fail"
        + (f", {len(diagnosis.mismatches)} disagreements with {SUMMARY_FILE}" if diagnosis.mismatches else "")
        + "."
    )
    return "\n".join(lines)
