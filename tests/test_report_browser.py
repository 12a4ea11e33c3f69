"""report.html and sweep.html render in a real browser (headless Chromium): every figure decodes and
the page raises no error (a script error or a resource that fails to load)."""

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
# First thing in the page: count every error (uncaught script errors, and in the capture phase
# resources that fail to load), also console.error calls.
CATCH = """<script>window.__errors = [];
window.addEventListener('error', function (e) { window.__errors.push(String(e.message || e.target.src)); }, true);
var __consoleError = console.error;
console.error = function () { window.__errors.push(Array.from(arguments).join(' ')); __consoleError.apply(console, arguments); };
</script>"""
# After load, count the images that decoded (naturalWidth > 0) and write the tally into the DOM.
PROBE = """<script>window.addEventListener('load', function () {
  var imgs = Array.from(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; }).length;
  var p = document.createElement('pre'); p.id = 'probe';
  p.textContent = 'images ' + ok + '/' + imgs.length + ' errors ' + window.__errors.length + ': ' + window.__errors.join(' | ');
  document.body.appendChild(p);
});</script>"""


def open_in_chromium(html: str, tmp_path: Path) -> tuple[int, int, int, str]:
    """``(images loaded, images, errors, what the errors say)`` of ``html`` in headless Chromium."""
    page = tmp_path / "probe.html"
    page.write_text(html.replace("<head>", "<head>" + CATCH, 1).replace("</body>", PROBE + "</body>"))
    proc = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=10000",
                           "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120)
    match = re.search(r"images (\d+)/(\d+) errors (\d+): ([^<]*)", proc.stdout)
    assert match, proc.stderr[-2000:]
    return int(match[1]), int(match[2]), int(match[3]), match[4]


needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (Debian package 'chromium'; "
                                                             ".ci/run installs it): the page was not opened in a browser")


@needs_chromium
def test_report_html_renders_with_every_figure_and_no_error(tmp_path):
    out = tmp_path / "report"
    assert main(["compare", str(PROBLEMS / "paper.toml"), "--out", str(out)]) == 0
    html = (out / "report.html").read_text()
    n_figures = html.count("<img ")
    assert n_figures >= 6
    loaded, total, errors, words = open_in_chromium(html, tmp_path)
    assert total == n_figures and loaded == total
    assert errors == 0, words


@needs_chromium
@pytest.mark.slow
def test_sweep_html_renders_with_every_figure_and_no_error(tmp_path):
    text = (PROBLEMS / "robust-box.toml").read_text().split("[sweep]")[0]
    problem = tmp_path / "small.toml"
    problem.write_text(text + "[sweep]\nmu = { min = 0.001, max = 0.01, n = 5 }\nk = { min = 2.5, max = 10.0, n = 4 }\n")
    out = tmp_path / "sweep"
    assert main(["sweep", str(problem), "--out", str(out), "--workers", "1"]) == 0
    html = (out / "sweep.html").read_text()
    n_figures = html.count("<img ")
    assert n_figures == len(list(out.glob("sweep_*.png"))) >= 5   # one small-multiples figure per metric
    loaded, total, errors, words = open_in_chromium(html, tmp_path)
    assert total == n_figures and loaded == total
    assert errors == 0, words
