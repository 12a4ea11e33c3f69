"""Write the example outputs kept in docs/figures/ again, and screenshots of report.html and
sweep.html as headless Chromium shows them.

Run:  python docs/figures/update.py      (from the repository root; needs chromium for the screenshots)
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from locodesign.cli import main

ROOT = Path(__file__).resolve().parents[2]
FIGURES = ROOT / "docs" / "figures"


def screenshot(html: Path, png: Path, height: int) -> None:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("no chromium: screenshots not taken", file=sys.stderr)
        return
    with tempfile.TemporaryDirectory() as profile:
        subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                        f"--user-data-dir={profile}", f"--window-size=1200,{height}", f"--screenshot={png}",
                        html.as_uri()], check=True, capture_output=True, timeout=120)


def run() -> None:
    paper = FIGURES / "paper"
    assert main(["compare", str(ROOT / "problems" / "paper.toml"), "--out", str(paper)]) == 0
    screenshot(paper / "report.html", FIGURES / "report.png", 2600)
    (paper / "report.html").unlink()    # 1 MB of embedded figures: report.md and the PNGs show the same
    (paper / "timings.json").unlink()   # differs on every run
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "sweep"
        assert main(["sweep", str(ROOT / "problems" / "robust-box.toml"), "--out", str(out)]) == 0
        screenshot(out / "sweep.html", FIGURES / "sweep.png", 2600)
        kept = FIGURES / "robust-box-sweep"
        shutil.rmtree(kept, ignore_errors=True)
        kept.mkdir()
        for name in ["sweep.md", *(p.name for p in out.glob("sweep_*.png"))]:
            shutil.copy(out / name, kept / name)


if __name__ == "__main__":
    run()
