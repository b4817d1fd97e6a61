"""The ``btlt`` command line (Typer)."""

from __future__ import annotations

from pathlib import Path

import jax
import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__)


@app.callback()
def main() -> None:
    """btlt_ppl: Bayesian Task Localization, validated."""
    # The validation suites compare with closed forms to tight tolerances.
    jax.config.update("jax_enable_x64", True)


def _conjugacy_result(seed: int, profile: str = "quick"):
    from btlt_ppl.validation import conjugacy

    return conjugacy.run(profile, seed=seed)


def _exit_on_failure(result) -> None:
    from btlt_ppl.validation.results import failed_checks

    failed = failed_checks(result)
    if failed:
        typer.echo(f"FAILED: {', '.join(failed)}", err=True)
        raise typer.Exit(1)


@app.command()
def conjugacy(
    seed: int = typer.Option(0, help="Seeds the datasets and the NUTS chains."),
    out: Path | None = typer.Option(None, help="Folder to write conjugacy.nc into."),
    profile: str = typer.Option("quick", help="MCMC sizes: tiny, quick (default) or paper."),
) -> None:
    """Check the closed-form posterior against NUTS; exit 1 when a check fails, 2 on a bad profile."""
    from btlt_ppl.validation import conjugacy as suite
    from btlt_ppl.validation.results import format_result, save_result

    if profile not in suite.SIZES:
        typer.echo(f"error: profile must be one of {tuple(suite.SIZES)}; got {profile!r}", err=True)
        raise typer.Exit(2)
    result = _conjugacy_result(seed, profile)
    typer.echo(format_result(result))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        save_result(result, out / "conjugacy.nc")
    _exit_on_failure(result)


@app.command()
def figures(
    out: Path = typer.Option(Path("figures"), help="Folder for the results (.nc), PNGs and CLAIMS.md."),
    profile: str = typer.Option("quick", help="Sizes: quick (minutes) or paper (the committed figures)."),
    seed: int = typer.Option(0, help="Seeds the libraries and every run."),
) -> None:
    """Reproduce the paper's figures 3-6, the extra figures and CLAIMS.md into OUT."""
    from btlt_ppl.paper_figures.claims import reproduce

    if profile not in ("quick", "paper"):
        typer.echo(f"--profile must be quick or paper; got {profile!r}", err=True)
        raise typer.Exit(2)
    seconds = reproduce(profile, seed, out)
    typer.echo(f"figures and CLAIMS.md written to {out} in {sum(seconds.values()):.0f} s")


@app.command()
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
) -> None:
    """Run every validation suite and write OUT/index.html, summary.json and the netCDF results.

    Exit 1 when a check fails, 2 when the report cannot be written as asked.
    The folder is built beside OUT and renamed into place: an error or Ctrl-C
    leaves the previous report (or nothing), never a half-written one. Sweep
    chunks are kept in .OUT.chunks beside it until the report is complete, so
    --resume recomputes only what an interrupted run had not finished; the
    numbers do not depend on --scheduler, --dask-local or --resume.
    """
    from btlt_ppl.report import ReportError, build_report, summary_table

    try:
        outcomes = build_report(
            out,
            profile=profile,
            seed=seed,
            force=force,
            suites=suite or None,
            scheduler=scheduler,
            dask_local=dask_local,
            resume=resume,
            reward_key=reward_key,
        )
    except ReportError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from None
    except KeyboardInterrupt:
        typer.echo("interrupted: no report written (finished sweep chunks are kept for --resume)", err=True)
        raise typer.Exit(130) from None
    typer.echo(summary_table(outcomes))
    typer.echo(f"report written to {out / 'index.html'}")
    failed = [o.name for o in outcomes if not o.passed]
    if failed:
        typer.echo(f"FAILED suites: {', '.join(failed)}", err=True)
        raise typer.Exit(1)
