from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"


@pytest.fixture
def paper_problem():
    from locodesign import load_problem

    return load_problem(PROBLEMS / "paper.toml")
