"""The report page renders in headless Chromium (Debian's ``chromium``; .ci/run installs it)."""

import shutil
import subprocess

import matplotlib.image
import numpy as np
import pytest

from btlt_ppl import report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install chromium)")
def test_report_page_renders_in_headless_chromium(tmp_path, fake_report_suite):
    fake_report_suite()
    out = tmp_path / "rep"
    report.build_report(out, profile="tiny", progress=False)
    shot = tmp_path / "shot.png"
    # Flags: no sandbox as root, and no background networking on this closed network.
    subprocess.run(
        [
            CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync",
            f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}", "--window-size=1100,1400",
            (out / "index.html").as_uri(),
        ],
        check=True,
        timeout=120,
        capture_output=True,
    )
    pixels = matplotlib.image.imread(shot)
    assert pixels.shape[0] >= 1000 and pixels.shape[1] >= 1000
    # A rendered page has text and a figure: far from one flat colour.
    assert np.std(pixels[..., :3]) > 0.05
