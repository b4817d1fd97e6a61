"""The ``btlt`` command line (Typer); also ``python -m btlt_ppl``.

Exit codes: 0 success; 1 a validation check failed (the results are still
written); 2 a usage or environment error (bad argument, unwritable or refused
destination, corrupt or mismatched chunk store), with a one-line message and
nothing computed where it could be checked first; 3 an internal error (a bug:
the traceback is printed); 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import functools
import json
import os
import tempfile
import traceback
from pathlib import Path

import jax
import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__)

#: Exit codes of every command (also in ``--help`` and the README).
EXIT_OK, EXIT_CHECK_FAILED, EXIT_USAGE, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
#: The largest ``--seed``: suites seed ``jax.random.key`` and NumPy with it.
MAX_SEED = 2**32 - 1


class UsageError(ValueError):
    """A command-line argument or destination that cannot be used; exit 2."""


def _fail(message: str, code: int) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


def handle_errors(command):
    """Run ``command`` under the exit-code contract of this module's docstring.

    A usage or environment error (:class:`UsageError`, the report's
    ``ReportError``, the chunk store's ``ChunkStoreError``, an ``OSError``) gives
    one line on stderr and exit 2; ``KeyboardInterrupt`` exit 130; any other
    exception its traceback and exit 3, so that exit 1 means a failed check only.
    """

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        from btlt_ppl.report import ReportError
        from btlt_ppl.validation.sweeps import ChunkStoreError

        try:
            return command(*args, **kwargs)
        except typer.Exit:
            raise
        except (UsageError, ReportError, ChunkStoreError) as err:
            raise _fail(str(err), EXIT_USAGE) from None
        except OSError as err:
            where = f" ({err.filename})" if getattr(err, "filename", None) else ""
            raise _fail(f"{err.strerror or err}{where}", EXIT_USAGE) from None
        except KeyboardInterrupt:
            typer.echo("interrupted (finished sweep chunks are kept for --resume)", err=True)
            raise typer.Exit(EXIT_INTERRUPTED) from None
        except Exception:  # noqa: BLE001 (anything else is a bug: exit 3, not 1)
            traceback.print_exc()
            raise _fail("internal error (a bug: please report the traceback above)", EXIT_INTERNAL) from None

    return wrapper


def check_seed(seed) -> int:
    """``seed`` as an int, or :class:`UsageError` unless it lies in ``[0, 2**32 - 1]``."""
    from btlt_ppl.inference.checks import check_count

    try:
        return check_count("--seed", seed, 0, MAX_SEED)
    except ValueError as err:
        raise UsageError(str(err)) from None


def check_choice(name: str, value, allowed) -> str:
    """``value``, or :class:`UsageError` naming the ``allowed`` choices."""
    if value not in tuple(allowed):
        raise UsageError(f"{name} must be one of {tuple(allowed)}; got {value!r}")
    return value


def check_out_folder(out: Path) -> Path:
    """``out`` created if needed and proven writable (a probe file), or :class:`UsageError`; before any computation."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as err:
        raise UsageError(f"--out {out} cannot be written: {err.strerror or err}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out} is not writable")
    return out


#: Every compiled program goes to the persistent cache: a suite compiles hundreds
#: of small ones (NumPyro's and eager ``jax.numpy`` ops, each well under 0.5 s),
#: and reading one back costs a few milliseconds where compiling it again costs
#: a tenth of a second or more; above a threshold they would be recompiled on every run.
CACHE_MIN_COMPILE_SECONDS = 0.0


#: ``mallopt`` settings of :func:`keep_freed_memory`: ``(parameter, value)``,
#: glibc's ``M_ARENA_MAX`` (-8), ``M_MMAP_MAX`` (-4) and ``M_TRIM_THRESHOLD`` (-1).
MALLOC_SETTINGS = ((-8, 1), (-4, 0), (-1, 2**31 - 1))


def keep_freed_memory() -> bool:
    r"""Make glibc's ``malloc`` keep freed memory for reuse; ``False`` where it cannot (no glibc).

    By default each thread allocates from an arena of its own whose heap is
    trimmed when blocks are freed, and blocks over 32 MB are mapped and
    unmapped one by one, so the pages of XLA's large per-call buffers are
    returned to the system and faulted in (and zeroed) again at every call.
    The paper report took 55 million minor page faults that way, about 210 GB
    of pages and most of its 336 s of system time; the threshold suite at the
    paper profile ran in 157 s with 11.1M faults and in 127 s with 0.2M after
    this (the same numbers). One arena, heap blocks only and a 2 GB trim
    threshold keep the pages: call it before the first JAX computation.
    ``btlt report --profile paper`` calls it; compile-bound runs (a cold quick
    report, the tests) are slower with it, so nothing else does.
    ``BTLT_MALLOC=system`` leaves glibc's defaults.
    """
    import ctypes
    import sys

    if not sys.platform.startswith("linux") or os.environ.get("BTLT_MALLOC") == "system":
        return False
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # glibc only: musl's mallopt does nothing
    except (OSError, AttributeError):
        return False
    return all(libc.mallopt(param, value) == 1 for param, value in MALLOC_SETTINGS)


def compilation_cache_dir() -> Path:
    """Where the CLI keeps JAX's persistent compilation cache.

    ``$JAX_COMPILATION_CACHE_DIR`` when set, else ``btlt_ppl/jax`` in the
    user's cache folder (``$XDG_CACHE_HOME``, default ``~/.cache``; on Windows
    ``%LOCALAPPDATA%``).
    """
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.environ.get("LOCALAPPDATA") or Path.home() / ".cache"
    return Path(base) / "btlt_ppl" / "jax"


@app.callback()
def main(
    no_cache: bool = typer.Option(
        False, "--no-cache", help="Do not use JAX's persistent compilation cache (default: on, in the user cache folder)."
    ),
) -> None:
    """btlt_ppl: Bayesian Task Localization, validated."""
    # The validation suites compare with closed forms to tight tolerances.
    jax.config.update("jax_enable_x64", True)
    if not no_cache:
        jax.config.update("jax_compilation_cache_dir", str(compilation_cache_dir()))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_SECONDS)


def _conjugacy_result(seed: int, profile: str = "quick"):
    from btlt_ppl.validation import conjugacy

    return conjugacy.run(profile, seed=seed)


def _exit_on_failure(result) -> None:
    from btlt_ppl.validation.results import failed_checks

    failed = failed_checks(result)
    if failed:
        typer.echo(f"FAILED: {', '.join(failed)}", err=True)
        raise typer.Exit(EXIT_CHECK_FAILED)


@app.command()
@handle_errors
def conjugacy(
    seed: int = typer.Option(0, help="Seeds the datasets and the NUTS chains."),
    out: Path | None = typer.Option(None, help="Folder to write conjugacy.nc into."),
    profile: str = typer.Option("quick", help="MCMC sizes: tiny, quick (default) or paper."),
) -> None:
    """Check the closed-form posterior against NUTS.

    Exit 0 on success, 1 when a check fails, 2 on a bad argument or an
    unwritable --out (checked before computing), 3 on an internal error, 130
    on Ctrl-C.
    """
    from btlt_ppl.validation import conjugacy as suite
    from btlt_ppl.validation.results import format_result, save_result

    check_choice("--profile", profile, suite.SIZES)
    seed = check_seed(seed)
    if out is not None:
        check_out_folder(out)
    result = _conjugacy_result(seed, profile)
    typer.echo(format_result(result))
    if out is not None:
        save_result(result, out / "conjugacy.nc")
    _exit_on_failure(result)


@app.command()
@handle_errors
def figures(
    out: Path = typer.Option(Path("figures"), help="Folder for the results (.nc), PNGs and CLAIMS.md."),
    profile: str = typer.Option("quick", help="Sizes: quick (minutes) or paper (the committed figures)."),
    seed: int = typer.Option(0, help="Seeds the libraries and every run."),
) -> None:
    """Reproduce the paper's figures 3-6, the extra figures and CLAIMS.md into OUT.

    Exit 0 on success, 2 on a bad argument or an unwritable OUT (checked
    before computing), 3 on an internal error, 130 on Ctrl-C.
    """
    from btlt_ppl.paper_figures.claims import reproduce

    check_choice("--profile", profile, ("quick", "paper"))
    seed = check_seed(seed)
    check_out_folder(out)
    seconds = reproduce(profile, seed, out)
    typer.echo(f"figures and CLAIMS.md written to {out} in {sum(seconds.values()):.0f} s")


@app.command()
@handle_errors
def report(
    profile: str = typer.Option("quick", help="Sizes: quick (default, < 10 min), paper (paper scale), tiny (smoke)."),
    out: Path = typer.Option(Path("report"), help="Report folder to create."),
    seed: int = typer.Option(0, help="Seeds every suite; the same seed gives identical numbers."),
    force: bool = typer.Option(False, help="Replace an existing report folder."),
    suite: list[str] = typer.Option(None, help="Run only these suites (repeatable); default all."),
    scheduler: str | None = typer.Option(
        None, metavar="ADDRESS", help="Run the sweeps on this Dask scheduler (tcp://host:8786)."
    ),
    dask_local: int | None = typer.Option(
        None, metavar="N", help="Run the sweeps on a LocalCluster of N single-threaded worker processes."
    ),
    resume: bool = typer.Option(False, help="Reuse the sweep chunks that an interrupted run left beside OUT."),
    reward_key: str = typer.Option(
        "pair",
        help="Key the library statistics of the suites that take one by pair (s, a), the paper's, or by "
        "transition (s, a, s'); the slip and threshold suites show both side by side.",
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars; print only the summary table."),
    lanes: int | None = typer.Option(
        None, metavar="N", help="Suites computed at once, one thread each (default 2, at most the cores; 1 with Dask)."
    ),
) -> None:
    """Run every validation suite and write OUT/index.html, summary.json and the netCDF results.

    Exit 0 when every check passes, 1 when a check fails, 2 when the report
    cannot be written as asked (checked before computing) or the chunk store
    is corrupt or of other settings, 3 on an internal error, 130 on Ctrl-C.
    The folder is built beside OUT and renamed into place: an error or Ctrl-C
    leaves the previous report (or nothing), never a half-written one; if the
    final rename fails, the finished report is kept at the printed path.
    --force replaces only a folder that a report wrote (it carries a
    .btlt_report marker) or an empty one. Sweep
    chunks are kept in .OUT.chunks beside it until the report is complete, so
    --resume recomputes only what an interrupted run had not finished; the
    numbers do not depend on --scheduler, --dask-local, --resume or --lanes.
    """
    from btlt_ppl.report import build_report, summary_table

    # Only at paper scale: a cold quick report, compile-bound, is slower with it
    # (the active suite alone, cold: 68 s with glibc's defaults, 91 s with it).
    if profile == "paper":
        keep_freed_memory()
    try:
        outcomes = build_report(
            out,
            profile=profile,
            seed=check_seed(seed),
            force=force,
            suites=suite or None,
            scheduler=scheduler,
            dask_local=dask_local,
            resume=resume,
            reward_key=reward_key,
            progress=not quiet,
            lanes=lanes,
        )
    except KeyboardInterrupt:
        typer.echo("interrupted: no report written (finished sweep chunks are kept for --resume)", err=True)
        raise typer.Exit(EXIT_INTERRUPTED) from None
    typer.echo(summary_table(outcomes))
    typer.echo(f"report written to {out / 'index.html'}")
    failed = [o.name for o in outcomes if not o.passed]
    if failed:
        typer.echo(f"FAILED suites: {', '.join(failed)}", err=True)
        raise typer.Exit(EXIT_CHECK_FAILED)


@app.command()
@handle_errors
def diagnose(
    report_dir: Path = typer.Argument(..., help="A folder written by btlt report."),
    as_json: bool = typer.Option(False, "--json", help="Machine output: every verdict as JSON."),
) -> None:
    """Print the verdict of every check of a saved report, and by how much each failure missed.

    Read from the report's netCDF results alone (results.nc, else the per-suite
    files), compared with its summary.json. Exit 0 when every check holds, 1
    when one fails or the summary disagrees, 2 when REPORT_DIR is no report.
    """
    from btlt_ppl.report.diagnose import diagnose as read_report
    from btlt_ppl.report.diagnose import format_diagnosis

    try:
        diagnosis = read_report(report_dir)
    except (ValueError, OSError) as err:
        raise UsageError(str(err)) from None
    typer.echo(json.dumps(diagnosis.to_json(), indent=2) if as_json else format_diagnosis(diagnosis))
    if not diagnosis.passed:
        raise typer.Exit(EXIT_CHECK_FAILED)


@app.command(name="list")
@handle_errors
def list_suites() -> None:
    """List the report's suites, their profiles and the estimated wall time of each profile."""
    import importlib

    from btlt_ppl.report import build

    lines = ["| suite | title | profiles | est. tiny | est. quick | est. paper |", "|---|---|---|---|---|---|"]
    total = dict.fromkeys(build.PROFILES, 0.0)
    for row in build.SUITES:
        name = row.name
        module = row.module if not isinstance(row.module, str) else importlib.import_module(row.module)
        cells = []
        for profile in build.PROFILES:
            seconds = row.estimated_seconds(profile)
            total[profile] += seconds or 0.0
            cells.append("?" if seconds is None else f"~{seconds:.0f} s")
        profiles = ", ".join(getattr(module, "SIZES", {}))
        lines.append(f"| {name} | {getattr(module, 'TITLE', name)} | {profiles} | " + " | ".join(cells) + " |")
    lines.append("| all | | | " + " | ".join(f"~{total[p]:.0f} s" for p in build.PROFILES) + " |")
    typer.echo("\n".join(lines))
    typer.echo(
        "Estimates: quick from the registry's measured warm quick run and paper from its measured cold "
        "two-lane paper run (2-core machine); tiny is a rough scaling of quick."
    )
