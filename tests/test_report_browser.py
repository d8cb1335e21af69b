"""The HTML report in a real browser: headless Chromium loads it, and every plot decodes to an image.

Chromium comes from Debian (``scripts/test.sh`` installs the package ``chromium``); without it the test skips.
A small script added to a copy of the report writes each image's natural size into the page once it has
loaded, and ``--dump-dom`` prints the page as the browser built it. A control image with a broken PNG proves
that the probe sees a broken image.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from proppant_wf.evidence import calibrate, compare, measurements, report

EXAMPLE = Path(__file__).resolve().parents[1] / "cases" / "studies" / "datasheet_example"
PROBE = """<img id='broken-control' src='data:image/png;base64,iVBORw0KGgoAAAA' style='display:none'>
<script>window.addEventListener('load', function () {
  var out = [];
  for (const im of document.images) { out.push((im.id || 'plot') + '=' + im.naturalWidth + 'x' + im.naturalHeight); }
  var pre = document.createElement('pre'); pre.id = 'probe'; pre.textContent = out.join(' ');
  document.body.appendChild(pre);
});</script>"""


def _chromium() -> str | None:
    for name in (os.environ.get("PWF_CHROMIUM"), "chromium", "chromium-browser", "google-chrome"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def test_the_report_renders_in_headless_chromium_with_every_plot_loaded(tmp_path):
    browser = _chromium()
    if browser is None:
        pytest.skip("Chromium is not installed (scripts/test.sh installs Debian's 'chromium'; or set PWF_CHROMIUM)")
    folder = tmp_path / "study"
    shutil.copytree(EXAMPLE, folder)
    study = measurements.load_study(folder / "datasheet_example.yaml")
    calibrate.calibrate(study, "crushing")
    ledger = calibrate.read_ledger(study)
    page = report.write(study, compare.compare(study), ledger, tmp_path / "report.html").read_text()
    n_plots = page.count("<img ")
    probe = tmp_path / "probe.html"
    probe.write_text(page.replace("</body>", PROBE + "</body>"))
    t0 = time.perf_counter()
    dom = subprocess.run([browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=10000",
                          f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom", probe.as_uri()],
                         capture_output=True, text=True, timeout=120).stdout
    seconds = time.perf_counter() - t0
    found = re.search(r"<pre id=\"probe\">([^<]*)</pre>", dom)
    assert found, f"the page did not finish loading in Chromium ({seconds:.1f} s): {dom[:200]!r}"
    sizes = dict(item.split("=") for item in found.group(1).split() if item.startswith("broken"))
    plots = [item.split("=")[1] for item in found.group(1).split() if item.startswith("plot=")]
    assert sizes == {"broken-control": "0x0"}  # the probe does see a broken image
    assert len(plots) == n_plots >= 4 and all(w != "0" != h for w, h in (p.split("x") for p in plots)), plots
    verdict = re.search(r"<p class=\"verdict\">([^<]+)</p>", dom)
    assert verdict and "reduced chi2" in verdict.group(1)
    assert "Error ledger" in dom and all(entry["version"] in dom for entry in ledger)
    assert seconds < 60
