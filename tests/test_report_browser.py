"""report.html renders in a real browser with every figure loaded (headless Chromium)."""

import re
import shutil
import subprocess

from pathlib import Path

import pytest

from locodesign.cli import main

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
# After load, count the images that decoded (naturalWidth > 0) and write the tally into the DOM.
PROBE = """<script>window.addEventListener('load', function () {
  var imgs = Array.from(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  var p = document.createElement('pre'); p.id = 'probe'; p.textContent = 'images ' + ok + '/' + imgs.length;
  document.body.appendChild(p);
});</script>"""


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (Debian package 'chromium'; .ci/run "
                                             "installs it): report.html was not opened in a browser")
def test_report_html_renders_with_every_figure(tmp_path):
    out = tmp_path / "report"
    assert main(["compare", str(PROBLEMS / "paper.toml"), "--out", str(out)]) == 0
    html = (out / "report.html").read_text()
    n_figures = html.count("<img ")
    assert n_figures >= 6
    page = tmp_path / "probe.html"
    page.write_text(html.replace("</body>", PROBE + "</body>"))
    profile = tmp_path / "profile"
    proc = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", "--virtual-time-budget=10000",
                           "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120)
    match = re.search(r"images (\d+)/(\d+)", proc.stdout)
    assert match, proc.stderr[-2000:]
    loaded, total = map(int, match.groups())
    assert total == n_figures and loaded == total
