"""``python -m btlt_ppl``: the ``btlt`` command line."""

from btlt_ppl.cli import app

app(prog_name="btlt")
