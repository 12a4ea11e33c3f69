from pathlib import Path

import pytest
from hypothesis import settings

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"

# The same examples on every machine and every run: a property test that fails, fails for everyone
# (no example database carried between runs, no deadline on a busy machine).
settings.register_profile("locodesign", derandomize=True, database=None, deadline=None)
settings.load_profile("locodesign")


@pytest.fixture
def paper_problem():
    from locodesign import load_problem

    return load_problem(PROBLEMS / "paper.toml")
