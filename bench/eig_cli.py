"""Start-up cost of `locodesign eig problems/paper.toml`, against importing numpy + scipy.linalg.

Run:  python bench/eig_cli.py [--repeat 7]
Both commands run as fresh processes in this same run; the figure that matters
is the ratio, which does not depend on how fast this machine is today.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def wall(cmd: list[str], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    baseline = wall([sys.executable, "-c", "import numpy, scipy.linalg"], args.repeat)
    eig = wall([sys.executable, "-m", "locodesign", "eig", str(ROOT / "problems" / "paper.toml")], args.repeat)
    print(f"python -c 'import numpy, scipy.linalg': {baseline:.3f} s (median of {args.repeat})")
    print(f"locodesign eig problems/paper.toml:    {eig:.3f} s  ({eig / baseline:.2f}x)")
    print(json.dumps({"eig_wall_s": round(eig, 4), "numpy_scipy_import_s": round(baseline, 4),
                      "ratio_vs_numpy_scipy": round(eig / baseline, 3)}))


if __name__ == "__main__":
    main()
