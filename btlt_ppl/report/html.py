"""The report page: one self-contained HTML file, figures inline, nothing loaded from the network."""

from __future__ import annotations

import base64
import html
from pathlib import Path

__all__ = ["badge", "render_page"]


_CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:left}
.pass{color:#176f2c;font-weight:600}.fail{color:#b00020;font-weight:600}
pre{background:#f6f8fa;padding:1em;overflow-x:auto;font-size:12px}img{max-width:100%;border:1px solid #eee}
section{margin-top:2.5em;border-top:2px solid #ddd}
"""


def badge(ok: bool) -> str:
    """A green pass or red FAIL label."""
    return '<span class="pass">pass</span>' if ok else '<span class="fail">FAIL</span>'


def render_page(
    outcomes: list,
    profile: str,
    seed: int,
    versions: dict,
    build: Path,
    total: float,
    reward_key: str = "pair",
) -> str:
    """The self-contained report page: verdicts, per-suite sections with inline figures, versions."""
    esc = html.escape
    passed = all(o.passed for o in outcomes)
    rows = []
    for o in outcomes:
        for check, ok in o.checks.items():
            rows.append(f"<tr><td>{esc(o.name)}</td><td>{esc(check)}</td><td>{badge(ok)}</td></tr>")
    timing = "".join(
        f"<tr><td><a href='#{esc(o.name)}'>{esc(o.title)}</a></td><td>{badge(o.passed)}</td>"
        f"<td>{sum(o.checks.values())}/{len(o.checks)}</td><td>{o.wall_seconds:.1f} s</td></tr>"
        for o in outcomes
    )
    sections = []
    for o in outcomes:
        images = "".join(
            f"<figure><img alt='{esc(f)}' src='data:image/png;base64,"
            f"{base64.b64encode((build / f).read_bytes()).decode()}'><figcaption>{esc(f)}</figcaption></figure>"
            for f in o.figures
        )
        sections.append(
            f"<section id='{esc(o.name)}'><h2>{esc(o.title)} {badge(o.passed)}</h2>"
            f"<p>Wall time {o.wall_seconds:.1f} s. Result: <code>{esc(o.name)}.nc</code>.</p>"
            f"<div class='description'>{o.description}</div>{images}"
            f"<details><summary>Numbers and checks</summary><pre>{esc(o.table)}</pre></details></section>"
        )
    version_rows = "".join(f"<tr><td>{esc(k)}</td><td>{esc(v)}</td></tr>" for k, v in versions.items())
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>btlt_ppl validation report</title><style>{_CSS}</style></head>
<body><h1>btlt_ppl validation report {badge(passed)}</h1>
<p>Profile <b>{esc(profile)}</b>, seed <b>{seed}</b>, library keyed by <b>{esc(reward_key)}</b>
(slip and threshold suites: both keyings), total wall time {total:.1f} s.
Every suite's labelled result is saved beside this page as netCDF; <code>summary.json</code> lists every check.</p>
<h2>Suites</h2><table><tr><th>suite</th><th>status</th><th>checks passed</th><th>wall time</th></tr>{timing}</table>
<h2>Every check</h2><table><tr><th>suite</th><th>check</th><th>result</th></tr>{"".join(rows)}</table>
{"".join(sections)}
<section><h2>Settings and versions</h2><table>{version_rows}</table></section>
</body></html>
"""
