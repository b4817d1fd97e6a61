"""The ``btlt`` command line (Typer)."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import jax
import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__)


@app.callback()
def main() -> None:
    """btlt_ppl: Bayesian Task Localization, validated."""
    # The validation suites compare with closed forms to tight tolerances.
    jax.config.update("jax_enable_x64", True)


def _conjugacy_result(seed: int):
    from btlt_ppl.validation.conjugacy import run_conjugacy

    return run_conjugacy(seed)


def _exit_on_failure(result) -> None:
    from btlt_ppl.validation._result import failed_checks

    failed = failed_checks(result)
    if failed:
        typer.echo(f"FAILED: {', '.join(failed)}", err=True)
        raise typer.Exit(1)


@app.command()
def conjugacy(
    seed: int = typer.Option(0, help="Seeds the datasets and the NUTS chains."),
    out: Path | None = typer.Option(None, help="Folder to write conjugacy.nc into."),
) -> None:
    """Check the closed-form posterior against NUTS; exit 1 when a check fails."""
    from btlt_ppl.validation._result import format_result, save_result

    result = _conjugacy_result(seed)
    typer.echo(format_result(result))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        save_result(result, out / "conjugacy.nc")
    _exit_on_failure(result)


@app.command()
def report(
    out: Path = typer.Option(Path("report"), help="Report folder to create."),
    seed: int = typer.Option(0, help="Seeds every suite."),
    force: bool = typer.Option(False, help="Replace an existing report folder."),
) -> None:
    """Write the validation report (for now the conjugacy suite) into OUT; exit 1 when a check fails.

    The folder is built beside OUT and renamed into place, so OUT is either
    the old report or the complete new one, never a half-written mix.
    """
    from btlt_ppl.validation._result import format_result, save_result

    if out.exists() and not force:
        typer.echo(f"{out} exists; pass --force to replace it", err=True)
        raise typer.Exit(2)
    result = _conjugacy_result(seed)
    table = format_result(result)
    typer.echo(table)
    out.parent.mkdir(parents=True, exist_ok=True)
    build = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    build.chmod(0o755)  # mkdtemp makes it private; a report is meant to be read
    save_result(result, build / "conjugacy.nc")
    (build / "index.md").write_text(
        f"# btlt_ppl validation report\n\nseed {seed}\n\n## Conjugacy (exact vs NUTS)\n\n```\n{table}\n```\n"
    )
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old.", dir=out.parent))
        os.replace(out, old / out.name)
        os.replace(build, out)
        shutil.rmtree(old)
    else:
        os.replace(build, out)
    typer.echo(f"report written to {out}")
    _exit_on_failure(result)
