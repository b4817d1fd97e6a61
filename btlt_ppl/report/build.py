"""The statistical validation report: every suite, one self-contained HTML page.

:func:`build_report` runs each suite of :data:`SUITES` at a profile's sizes,
saves its labelled result as netCDF and its figures as PNG, and writes
``index.html`` (summary table of every check, figures inline, settings,
versions, seeds, wall times), ``summary.json`` and ``results.nc``: one
DataTree with a group per suite, so that
``xarray.open_datatree("report/results.nc")`` opens every result at once
(the per-suite ``<suite>.nc`` files hold the same nodes). A suite's MCMC fits
are nodes with ArviZ's ``posterior`` and ``sample_stats`` groups, on which
``arviz.summary`` and ``arviz_plots`` work directly. The folder is assembled in
a temporary directory beside the destination and renamed into place at the
end, so the destination holds either the previous report or the complete new
one: an error or Ctrl-C leaves no partial report.

Every suite module follows one contract: ``SIZES`` (per profile), ``TITLE``,
``run(profile, seed, progress) -> Dataset | DataTree`` with named checks
(:mod:`btlt_ppl.validation.results`), ``plot(result) -> {name: Figure}``
drawing only from the result, and optionally ``describe(result) -> str``.
A suite whose ``run`` takes ``runner`` gets a
:class:`~btlt_ppl.validation.sweeps.SweepRunner`: its sweeps then run on the Dask
cluster of ``scheduler`` or ``dask_local``, and their chunks are stored, as
they finish, in ``.<out>.chunks/`` beside the report, kept until the report is
complete, so that ``resume=True`` after a crash or Ctrl-C recomputes only the
missing chunks. A suite whose ``run`` takes ``reward_key`` gets the report's
``reward_key`` (:mod:`btlt_ppl.envs.keys`): the keying of the library it
localizes with; the slip and threshold suites take none, since they show both
keyings side by side.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

from btlt_ppl.inference.checks import check_count
from btlt_ppl.report.html import render_page
from btlt_ppl.validation.registry import PROFILE_SCALE, PROFILES, SUITES, SuiteEntry, entry, load
from btlt_ppl.validation.results import versions as result_versions

__all__ = [
    "MAX_SEED",
    "PROFILES",
    "PROFILE_SCALE",
    "REPORT_MARKER",
    "RESULTS_FILE",
    "SUITES",
    "ReportError",
    "COMPUTE_LANES",
    "SuiteOutcome",
    "build_report",
    "summary_table",
]

#: The file every report folder carries: ``--force`` replaces only a folder that holds it.
REPORT_MARKER = ".btlt_report"

#: The largest seed: every suite seeds ``jax.random.key`` and NumPy with it.
MAX_SEED = 2**32 - 1


#: The combined results file beside ``index.html``.
RESULTS_FILE = "results.nc"

#: ETA of a suite whose registry row has no measured time.
UNMEASURED_SECONDS = 30.0


class ReportError(ValueError):
    """A report that cannot be written as asked (bad profile, folder exists, unwritable)."""


@dataclass
class SuiteOutcome:
    """What one suite produced."""

    name: str
    title: str
    checks: dict[str, bool]
    wall_seconds: float
    figures: list[str] = field(default_factory=list)
    description: str = ""
    table: str = ""
    how_to_read: dict[str, str] = field(default_factory=dict)
    formula: str = ""

    @property
    def passed(self) -> bool:
        return all(self.checks.values())


def _checks(result) -> dict[str, bool]:
    from btlt_ppl.validation.results import result_nodes

    out = {}
    for path, ds in result_nodes(result):
        prefix = "" if path in ("", ".", "/") else path.strip("/") + "/"
        for name, ok in zip(ds["check"].values, ds["check_passed"].values):
            out[f"{prefix}{name}"] = bool(ok)
    return out


def _check_destination(out: Path, force: bool) -> None:
    resolved = out.resolve()
    if resolved == resolved.parent or Path.cwd().resolve().is_relative_to(resolved):
        raise ReportError(f"--out {out} is the current folder or one above it; name a folder for the report")
    if out.exists() and not out.is_dir():
        raise ReportError(f"{out} exists and is not a folder")
    if out.exists() and not force:
        raise ReportError(f"{out} exists; pass --force to replace it")
    if out.exists() and not (out / REPORT_MARKER).is_file() and any(out.iterdir()):
        raise ReportError(
            f"{out} holds no report (no {REPORT_MARKER} marker): --force replaces only a folder a report wrote"
        )
    parent = resolved.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as err:
        raise ReportError(f"cannot write into {parent}: {err.strerror or err}") from None


#: The packages whose versions the report's summary records.
REPORT_PACKAGES = ("btlt-ppl", "jax", "numpyro", "arviz", "xarray", "numpy", "scipy", "gymnasium")


def _compute_suite(
    row: SuiteEntry,
    profile: str,
    seed: int,
    build: Path,
    progress: bool,
    runner=None,
    reward_key: str = "pair",
) -> tuple[Path, dict[str, bool], float]:
    """Run one suite and save its result: ``(path of <suite>.nc, its checks, run wall seconds)``."""
    from btlt_ppl.validation.results import save_result

    module = load(row)
    start = time.perf_counter()
    options = row.options(reward_key=reward_key, runner=runner)
    result = module.run(profile, seed=seed, progress=progress, **options)
    wall = time.perf_counter() - start
    return save_result(result, build / f"{row.name}.nc"), _checks(result), wall


def _finish_suite(row: SuiteEntry, build: Path, path: Path, checks: dict[str, bool], wall: float) -> SuiteOutcome:
    """Figures, paragraph and table of one saved suite result, drawn from the file alone."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from btlt_ppl.validation.results import format_result, load_result

    module = load(row)
    name = row.name
    saved = load_result(path)
    figures = []
    for fig_name, fig in module.plot(saved).items():
        png = build / "figures" / f"{name}_{fig_name}.png"
        png.parent.mkdir(exist_ok=True)
        fig.savefig(png, dpi=110, bbox_inches="tight")
        plt.close(fig)
        figures.append(str(png.relative_to(build)))
    how_to_read = getattr(module, "HOW_TO_READ", {})
    return SuiteOutcome(
        name=name,
        title=module.TITLE,
        checks=checks,
        wall_seconds=wall,
        figures=figures,
        description=module.describe(saved),
        table=format_result(saved),
        how_to_read={f: how_to_read[n] for f, n in zip(figures, _figure_names(figures, name)) if n in how_to_read},
        formula=_first_formula(module.__doc__ or ""),
    )


#: Suites computed at once by default (threads). A warm quick report keeps
#: about 1.3 of 2 cores busy with one suite at a time, since most of a suite's
#: time is sequential scans; two at a time took 119 and 128 s against 168 s here.
COMPUTE_LANES = 2


def _check_lanes(lanes) -> int:
    if lanes is None:
        return max(1, min(COMPUTE_LANES, os.cpu_count() or 1))
    if isinstance(lanes, bool) or not isinstance(lanes, int) or lanes < 1:
        raise ReportError(f"lanes must be an integer >= 1; got {lanes!r}")
    return lanes


def _run_suites(rows, lanes, overall, estimate, progress, compute, build) -> list[SuiteOutcome]:
    """Compute ``rows`` on ``lanes`` threads, longest first, drawing each on one more thread as it finishes.

    The suites start in decreasing ``estimate`` (seconds; ties keep their
    order), so the longest is not left to run alone at the end (in
    registry order the paper profile's tracking suite, 8 minutes there,
    started last but one and computed its last minutes alone). The
    outcomes come back in the order of ``rows``.

    A suite's figures, paragraph and table are drawn from its saved file on
    one worker thread while suites compute: XLA waits release the GIL, and a
    warm quick report otherwise leaves a core idle for the ~40 s of figures
    and files. The results do not depend on either (each suite's numbers come
    from its own keys; figures only from files). On an error or Ctrl-C the
    suites not yet started are dropped and the running ones are waited for,
    so nothing writes into the folder while it is removed.
    """
    computing = ThreadPoolExecutor(max_workers=lanes, thread_name_prefix="btlt-report-suite")
    drawing = ThreadPoolExecutor(max_workers=1, thread_name_prefix="btlt-report-figures")
    try:
        start_order = sorted(range(len(rows)), key=lambda i: -estimate[rows[i].name])
        computed = {computing.submit(compute, rows[i]): i for i in start_order}
        drawn = {}
        for future in as_completed(computed):
            i = computed[future]
            row = rows[i]
            path, checks, wall = future.result()
            drawn[i] = drawing.submit(_finish_suite, row, build, path, checks, wall)
            overall.update(round(estimate[row.name]))
            if progress:
                overall.write(f"[btlt report] {row.name}: {'pass' if all(checks.values()) else 'FAIL'} in {wall:.1f} s")
        return [drawn[i].result() for i in range(len(rows))]
    finally:
        computing.shutdown(wait=True, cancel_futures=True)
        drawing.shutdown(wait=True, cancel_futures=True)


def _figure_names(figures: list[str], suite: str) -> list[str]:
    """``figures/<suite>_<name>.png`` -> ``<name>``, the key of the suite's ``HOW_TO_READ``."""
    return [Path(f).stem.removeprefix(f"{suite}_") for f in figures]


def _first_formula(doc: str) -> str:
    """The module docstring's first paragraph and its first ``.. math::`` block: what the suite's checks test."""
    import textwrap

    doc = textwrap.dedent(doc)
    paragraphs = [p.strip() for p in doc.split("\n\n")]
    lead = paragraphs[0] if paragraphs else ""
    if ".. math::" not in doc:
        return lead
    block = doc.split(".. math::", 1)[1].split("\n\n")
    body = next((b for b in block if b.strip()), "")
    return f"{lead}\n\n{textwrap.dedent(body).strip()}"


def build_report(
    out,
    profile: str = "quick",
    seed: int = 0,
    force: bool = False,
    suites=None,
    progress: bool = True,
    scheduler: str | None = None,
    dask_local: int | None = None,
    resume: bool = False,
    reward_key: str = "pair",
    lanes: int | None = None,
) -> list[SuiteOutcome]:
    """Run the suites and write the report folder ``out`` atomically.

    Parameters
    ----------
    out : path
        The report folder (``index.html``, ``summary.json``, ``results.nc``,
        ``<suite>.nc``, ``figures/``).
    profile : {"tiny", "quick", "paper"}
        Sizes: ``tiny`` for smoke tests, ``quick`` (default, within 10 minutes
        on 2 cores), ``paper`` (paper-scale).
    seed : int
        Seeds every suite; the same seed gives identical numbers.
    force : bool
        Replace an existing ``out`` that a previous report wrote (it carries
        :data:`REPORT_MARKER`) or that is empty; discard the sweep chunks an
        unfinished run left beside it.
    suites : sequence of str, optional
        A subset of :data:`SUITES` (default all).
    progress : bool
        Show a progress bar over the suites (ETA from the registry rows'
        :meth:`~btlt_ppl.validation.registry.SuiteEntry.estimated_seconds`)
        and each suite's own bars.
    scheduler : str, optional
        Address of a Dask scheduler (``"tcp://host:8786"``) to run the suites'
        sweeps on.
    dask_local : int, optional
        Start a ``LocalCluster`` of that many single-threaded worker processes
        for the sweeps instead. Without either, sweeps run in-process.
    resume : bool
        Reuse the chunks that an interrupted run with the same settings left
        in ``.<out>.chunks/``.
    reward_key : {"pair", "transition"}
        Keying of the library of every suite whose ``run`` takes
        ``reward_key`` (:mod:`btlt_ppl.envs.keys`); recorded in ``summary.json``.
    lanes : int, optional
        How many suites compute at once, each on its own thread, started
        longest first by their estimated seconds (default :data:`COMPUTE_LANES`, at most the number of
        cores; 1 when the sweeps run on Dask). A suite's numbers do not depend
        on it; its wall time, measured while another suite shares the cores,
        does. Ctrl-C stops the report once the suites being computed return.

    Returns
    -------
    list of SuiteOutcome

    Raises
    ------
    ReportError
        For an unknown profile or suite, a seed outside ``[0, 2**32 - 1]``, an
        existing ``out`` without ``force`` (or, with it, one that carries no
        :data:`REPORT_MARKER` and is not empty), the current folder as
        ``out``, an unwritable destination, both ``scheduler`` and
        ``dask_local``, Dask missing for them, an unknown ``reward_key``, or
        ``lanes`` not an integer >= 1; nothing is written then. Also when the finished report cannot be
        moved to ``out``: it is then kept at the folder the message names.
    ChunkStoreError
        From the sweeps' chunk store (:mod:`btlt_ppl.validation.sweeps`): an
        unreadable or different plan on resume, or chunks left by an earlier
        run without ``resume`` or ``force``.
    """
    if profile not in PROFILES:
        raise ReportError(f"profile must be one of {PROFILES}; got {profile!r}")
    known = [row.name for row in SUITES]
    names = known if suites is None else list(suites)
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ReportError(f"unknown suite(s) {unknown}; choose from {known}")
    try:
        seed = check_count("seed", seed, 0, MAX_SEED)
    except ValueError as error:
        raise ReportError(str(error)) from None
    from btlt_ppl.envs.keys import REWARD_KEYS
    from btlt_ppl.validation.sweeps import SweepRunner, dask_client

    if reward_key not in REWARD_KEYS:
        raise ReportError(f"reward_key must be one of {REWARD_KEYS}; got {reward_key!r}")

    lanes = _check_lanes(lanes)
    if scheduler is not None and dask_local is not None:
        raise ReportError("give --scheduler or --dask-local, not both")
    if dask_local is not None:
        try:
            check_count("dask_local", dask_local)
        except ValueError as error:
            raise ReportError(str(error)) from None
    if scheduler is not None or dask_local is not None:
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise ReportError("--scheduler and --dask-local need Dask: pip install 'btlt-ppl[dask]'") from None
    out = Path(out)
    _check_destination(out, force)
    store = out.resolve().parent / f".{out.name}.chunks"
    build = Path(tempfile.mkdtemp(prefix=f".{out.name}.building.", dir=out.resolve().parent))
    try:
        start = time.perf_counter()
        outcomes = []
        from tqdm import tqdm

        estimate = {}
        for name in names:
            seconds = entry(name, SUITES).estimated_seconds(profile)
            estimate[name] = UNMEASURED_SECONDS * PROFILE_SCALE[profile] if seconds is None else seconds
        with dask_client(scheduler, dask_local) as client, tqdm(
            total=round(sum(estimate.values())),
            unit="s",
            desc="btlt report",
            disable=not progress,
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} est. s [{elapsed}<{remaining}]",
        ) as overall:
            runner = SweepRunner(client=client, store=store, resume=resume, progress=progress, force=force)
            num_lanes = 1 if client is not None else lanes
            outcomes = _run_suites(
                [entry(name, SUITES) for name in names], num_lanes, overall, estimate, progress,
                lambda row: _compute_suite(row, profile, int(seed), build, progress, runner, reward_key),
                build,
            )
        _write_results_tree(build, [o.name for o in outcomes])
        total = time.perf_counter() - start
        versions = {"python": platform.python_version(), **result_versions(REPORT_PACKAGES)}
        summary = {
            "profile": profile,
            "seed": int(seed),
            "reward_key": reward_key,
            "passed": all(o.passed for o in outcomes),
            "total_wall_seconds": total,
            "versions": versions,
            "suites": {
                o.name: {
                    "title": o.title,
                    "passed": o.passed,
                    "wall_seconds": o.wall_seconds,
                    "checks": o.checks,
                    "figures": o.figures,
                }
                for o in outcomes
            },
        }
        (build / "summary.json").write_text(json.dumps(summary, indent=2))
        (build / "index.html").write_text(render_page(outcomes, profile, int(seed), versions, build, total, reward_key))
        (build / REPORT_MARKER).write_text(json.dumps({"profile": profile, "seed": int(seed)}) + "\n")
        build.chmod(0o777 & ~_umask())
    except BaseException:
        shutil.rmtree(build, ignore_errors=True)
        raise
    try:
        _replace_dir(build, out)
    except OSError as err:
        raise ReportError(
            f"the report is complete but could not be moved to {out} ({err.strerror or err}); "
            f"it is kept at {build}"
        ) from None
    # Complete: every chunk is merged into its suite's netCDF result.
    shutil.rmtree(store, ignore_errors=True)
    return outcomes


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _write_results_tree(build: Path, names: list[str]) -> Path:
    """``results.nc``: the saved result of every suite as one DataTree, a group per suite."""
    import xarray as xr

    from btlt_ppl.validation.results import load_result, save_result

    groups = {}
    for name in names:
        result = load_result(build / f"{name}.nc")
        groups[name] = result if isinstance(result, xr.DataTree) else xr.DataTree(result)
    return save_result(xr.DataTree(children=groups), build / RESULTS_FILE)


def _replace_dir(build: Path, out: Path) -> None:
    """Move ``build`` to ``out``; an existing ``out`` is swapped out first and removed after.

    When a rename fails the previous ``out`` is put back, no ``.<out>.old.*``
    folder is left and ``build`` stays where it is; the ``OSError`` is re-raised.
    """
    if not out.exists():
        os.replace(build, out)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.resolve().parent))
    try:
        os.replace(out, old / out.name)
    except OSError:
        old.rmdir()
        raise
    try:
        os.replace(build, out)
    except OSError:
        os.replace(old / out.name, out)
        old.rmdir()
        raise
    shutil.rmtree(old, ignore_errors=True)


def summary_table(outcomes: list[SuiteOutcome]) -> str:
    """A Markdown table of the suites (for the terminal and the README)."""
    lines = ["| suite | checks passed | status | wall time |", "|---|---|---|---|"]
    for o in outcomes:
        status = "pass" if o.passed else "FAIL: " + ", ".join(k for k, v in o.checks.items() if not v)
        lines.append(f"| {o.title} | {sum(o.checks.values())}/{len(o.checks)} | {status} | {o.wall_seconds:.1f} s |")
    return "\n".join(lines)

