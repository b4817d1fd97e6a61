"""Labelled results shared by every validation suite (posteriordb style).

A result is an :class:`xarray.Dataset`:

- data variables hold the figures of merit (exact value, estimate, MCSE, ...)
  over named dimensions;
- the boolean data variable ``check_passed`` over the dimension ``check``
  holds the named pass/fail checks (``matches_mcmc``, ``r_hat_below_1_01``, ...;
  xarray forbids a data variable named like its dimension, hence the two
  names): ``ds.check_passed.sel(check="matches_mcmc")``;
- optionally ``check_value`` and ``check_threshold`` over ``check``: the
  number each check compares and the bound it compares it with (NaN where a
  check records none), so that a saved result says by how much a check
  passed or failed (``btlt diagnose``);
- ``attrs`` hold ``name`` (the suite and case), ``passed`` (``1`` when every
  check holds, else ``0``), ``settings`` (the inference settings and seed) and
  ``versions`` (of the packages that produced it).

netCDF attributes cannot hold booleans or dictionaries, so ``passed`` is an
int and ``settings`` and ``versions`` are JSON strings (decode them with
:func:`result_settings`). A run of several cases is an :class:`xarray.DataTree`
whose nodes are such Datasets; :func:`all_passed`, :func:`failed_checks`,
:func:`save_result` and :func:`load_result` accept either.
"""

from __future__ import annotations

import json
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import xarray as xr

from btlt_ppl.learning.files import atomic_write

__all__ = [
    "all_passed",
    "failed_checks",
    "format_result",
    "load_result",
    "make_result",
    "result_nodes",
    "result_settings",
    "save_result",
    "VERSIONED",
    "versions",
]

_ENGINE = "h5netcdf"
#: The packages whose versions every result records.
VERSIONED = ("btlt-ppl", "jax", "numpyro", "arviz", "xarray")


def versions(packages=VERSIONED) -> dict[str, str]:
    """The installed version of each of ``packages`` (``"not installed"`` where absent)."""

    def one(package):
        try:
            return version(package)
        except PackageNotFoundError:
            return "not installed"

    return {package: one(package) for package in packages}


def make_result(
    name: str, data_vars: dict, checks: dict[str, bool], settings: dict, coords=None, margins=None
) -> xr.Dataset:
    """Build a labelled result.

    Parameters
    ----------
    name : str
        Suite and case, e.g. ``"conjugacy/normal_gamma/normal"``.
    data_vars, coords : dict
        As for :class:`xarray.Dataset`: ``name -> (dims, values)`` or DataArrays.
    checks : dict of str to bool
        Named pass/fail checks, stored as the boolean variable ``check_passed``.
    settings : dict
        JSON-serialisable settings (seed, sizes, prior, ...).
    margins : dict of str to (float, float), optional
        ``check -> (value, threshold)``: the number a check compares and its
        bound, stored as ``check_value`` and ``check_threshold`` (NaN for the
        checks not named).

    Raises
    ------
    ValueError
        When ``checks`` is empty, ``data_vars`` already uses ``check``,
        ``check_passed``, ``check_value`` or ``check_threshold``, or
        ``margins`` names a check that ``checks`` lacks.
    """
    if not checks:
        raise ValueError("checks must name at least one pass/fail check")
    reserved = {"check", "check_passed", "check_value", "check_threshold"}
    if reserved & set(data_vars):
        raise ValueError(f"data_vars must not use the names {sorted(reserved)}, which hold the checks")
    margins = {} if margins is None else dict(margins)
    unknown = sorted(set(margins) - set(checks))
    if unknown:
        raise ValueError(f"margins name checks {unknown} that checks lacks; checks has {list(checks)}")
    ds = xr.Dataset(data_vars, coords=coords)
    ds["check_passed"] = ("check", np.array([bool(v) for v in checks.values()]))
    if margins:
        nan = (float("nan"), float("nan"))
        ds["check_value"] = ("check", np.array([float(margins.get(c, nan)[0]) for c in checks]))
        ds["check_threshold"] = ("check", np.array([float(margins.get(c, nan)[1]) for c in checks]))
    ds = ds.assign_coords(check=list(checks))
    ds.attrs.update(
        name=name,
        passed=int(all(checks.values())),
        settings=json.dumps(settings, sort_keys=True),
        versions=json.dumps(versions(), sort_keys=True),
    )
    return ds


def result_settings(ds: xr.Dataset) -> dict:
    """The settings of a result, decoded from their JSON attribute."""
    return json.loads(ds.attrs["settings"])


def result_nodes(result):
    """``(path, Dataset)`` for every node of ``result`` that holds checks."""
    if isinstance(result, xr.Dataset):
        return [("", result)]
    return [(node.path, node.to_dataset()) for node in result.subtree if "check_passed" in node.data_vars]


def failed_checks(result) -> list[str]:
    """Names of the checks that fail, prefixed by the node path for a DataTree."""
    return [
        f"{path}:{name}" if path else str(name)
        for path, ds in result_nodes(result)
        for name, ok in zip(ds["check"].values, ds["check_passed"].values)
        if not ok
    ]


def all_passed(result) -> bool:
    """Whether every check of a Dataset or of every node of a DataTree holds."""
    return bool(result_nodes(result)) and not failed_checks(result)


def save_result(result, path) -> Path:
    """Write a Dataset or DataTree to netCDF atomically (:func:`~btlt_ppl.learning.files.atomic_write`).

    A reader never sees a half-written file: the result is written to a
    temporary file in the same folder, fsynced and renamed over ``path``; on
    an error or an interrupt the temporary file is removed and ``path`` is
    left as it was.
    """
    return atomic_write(path, lambda tmp: result.to_netcdf(tmp, engine=_ENGINE))


def load_result(path):
    """Read a result written by :func:`save_result`: a Dataset, or a DataTree when it has groups."""
    with xr.open_datatree(path, engine=_ENGINE) as tree:
        tree = tree.load()
    return tree.to_dataset() if not tree.children else tree


#: Longest one-dimensional table printed; longer ones (per-pair, per-run arrays)
#: are summarised by their size, since they belong in the netCDF, not the text.
MAX_TABLE_ROWS = 40


def _format_dataset(ds: xr.Dataset) -> list[str]:
    lines = [f"== {ds.attrs.get('name', '')} ({'PASS' if ds.attrs.get('passed') else 'FAIL'})"]
    for dim in (d for d in ds.dims if d != "check"):
        names = [v for v in ds.data_vars if ds[v].dims == (dim,)]
        if not names:
            continue
        if ds.sizes[dim] > MAX_TABLE_ROWS:
            lines += [f"  {dim}: {ds.sizes[dim]} entries of {', '.join(names)} (in the netCDF)", ""]
            continue
        header = [dim] + names
        rows = [[str(c)] + [f"{ds[v].values[i]:.6g}" for v in names] for i, c in enumerate(ds[dim].values)]
        widths = [max(len(r[j]) for r in [header] + rows) for j in range(len(header))]
        lines += ["  ".join(cell.rjust(w) for cell, w in zip(row, widths)) for row in [header] + rows]
        lines.append("")
    values = ds["check_value"].values if "check_value" in ds else np.full(ds.sizes["check"], np.nan)
    bounds = ds["check_threshold"].values if "check_threshold" in ds else np.full(ds.sizes["check"], np.nan)
    for name, ok, value, bound in zip(ds["check"].values, ds["check_passed"].values, values, bounds):
        margin = "" if np.isnan(value) else f"  ({value:.4g} vs {bound:.4g})"
        lines.append(f"  [{'x' if ok else ' '}] {name}{margin}")
    return lines


def format_result(result) -> str:
    """A plain-text table of every one-dimensional variable and every check."""
    return "\n".join(line for _, ds in result_nodes(result) for line in _format_dataset(ds) + [""])
