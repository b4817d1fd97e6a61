"""The ``btlt`` command line (Typer)."""

from __future__ import annotations

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help=__doc__)


@app.callback()
def main() -> None:
    """btlt_ppl: Bayesian Task Localization, validated."""
