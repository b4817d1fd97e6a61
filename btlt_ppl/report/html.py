"""The report page: one self-contained HTML file, figures inline, nothing loaded from the network."""

from __future__ import annotations

import base64
import html
from pathlib import Path

__all__ = ["badge", "render_page"]


_CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222;line-height:1.45}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:left}
.scroll{overflow-x:auto;max-width:100%}
.pass{color:#176f2c;font-weight:600}.fail{color:#b00020;font-weight:600}
pre{background:#f6f8fa;padding:1em;overflow-x:auto;font-size:12px;white-space:pre-wrap}
img{max-width:100%;height:auto;border:1px solid #eee}figure{margin:1em 0}
.read{background:#fffbe6;border-left:4px solid #e6c200;padding:.4em .8em;margin:.3em 0 1.5em;font-size:14px}
.verdict td:first-child{white-space:nowrap}
section{margin-top:2.5em;border-top:2px solid #ddd}
@media (max-width:600px){body{margin:1em auto;font-size:15px}td,th{padding:2px 4px;font-size:13px}h1{font-size:1.4em}}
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
            rows.append(
                f"<tr><td>{esc(o.name)}</td><td><a href='#formula-{esc(o.name)}' title='the formula it tests'>"
                f"{esc(check)}</a></td><td>{badge(ok)}</td></tr>"
            )
    verdict = "".join(
        f"<tr><td><a href='#{esc(o.name)}'>{esc(o.name)}</a></td><td>{badge(o.passed)}</td>"
        f"<td>{sum(o.checks.values())}/{len(o.checks)}</td><td>{o.wall_seconds:.1f} s</td>"
        f"<td>{esc(', '.join(k for k, v in o.checks.items() if not v)) or '&ndash;'}</td></tr>"
        for o in outcomes
    )
    sections = []
    for o in outcomes:
        images = "".join(
            f"<figure><img alt='{esc(f)}' src='data:image/png;base64,"
            f"{base64.b64encode((build / f).read_bytes()).decode()}'><figcaption>{esc(f)}</figcaption></figure>"
            + (f"<p class='read'><b>How to read this.</b> {esc(o.how_to_read[f])}</p>" if f in o.how_to_read else "")
            for f in o.figures
        )
        formula = (
            f"<details id='formula-{esc(o.name)}' open><summary>What the checks test</summary>"
            f"<pre>{esc(o.formula)}</pre></details>"
            if o.formula
            else f"<span id='formula-{esc(o.name)}'></span>"
        )
        sections.append(
            f"<section id='{esc(o.name)}'><h2>{esc(o.title)} {badge(o.passed)}</h2>"
            f"<p>Wall time {o.wall_seconds:.1f} s. Result: group <code>{esc(o.name)}</code> of "
            f"<code>results.nc</code> (also <code>{esc(o.name)}.nc</code>).</p>"
            f"<div class='description'>{o.description}</div>{formula}{images}"
            f"<details><summary>Numbers and checks</summary><pre>{esc(o.table)}</pre></details></section>"
        )
    version_rows = "".join(f"<tr><td>{esc(k)}</td><td>{esc(v)}</td></tr>" for k, v in versions.items())
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>btlt_ppl validation report</title><style>{_CSS}</style></head>
<body><h1>btlt_ppl validation report {badge(passed)}</h1>
<h2>Verdict</h2><div class="scroll"><table class="verdict"><tr><th>suite</th><th>status</th><th>checks passed</th>
<th>wall time</th><th>failing checks</th></tr>{verdict}</table></div>
<p>Profile <b>{esc(profile)}</b>, seed <b>{seed}</b>, library keyed by <b>{esc(reward_key)}</b>
(slip and threshold suites: both keyings), total wall time {total:.1f} s.
Every result is saved beside this page in <code>results.nc</code> (one DataTree, a group per suite:
<code>xarray.open_datatree("results.nc")</code>); <code>summary.json</code> lists every check and
<code>btlt diagnose</code> reads the verdicts back. Each check below links to the formula it tests.</p>
<h2>Every check</h2><div class="scroll"><table><tr><th>suite</th><th>check</th><th>result</th></tr>{"".join(rows)}</table></div>
{"".join(sections)}
<section><h2>Settings and versions</h2><div class="scroll"><table>{version_rows}</table></div></section>
</body></html>
"""
