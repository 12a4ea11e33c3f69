"""The command line: outputs, exit statuses, and bad input (one line, status 2, nothing written)."""

import json
import subprocess
import sys

import pytest

from conftest import PROBLEMS

from locodesign.cli import main

GOOD_PLANT = "[plant]\nM1 = 50.0\nM2 = 25.0\nk = 5.0\nmu = 0.002\ng = 9.8\n"
LQR = '[[design]]\nname = "lqr"\nmethod = "lqr"\nQ = [10.0, 1.0, 10.0, 1.0]\nR = 0.01\n'

BAD_FILES = {
    "negative mass": ("[plant]\nM1 = -50.0\n", "plant.M1"),
    "zero stiffness": ("[plant]\nk = 0.0\n", "plant.k"),
    "negative mu": ("[plant]\nmu = -0.002\n", "plant.mu"),
    "zero g": ("[plant]\ng = 0\n", "plant.g"),
    "unknown top key": (GOOD_PLANT + "[plnat]\nM1 = 1.0\n", "plnat"),
    "unknown plant key": ("[plant]\nM3 = 1.0\n", "plant.M3"),
    "wrong type": ('[plant]\nM1 = "heavy"\n', "plant.M1"),
    "inverted box": (GOOD_PLANT + "[uncertainty]\nmu = [0.01, 0.001]\nk = [2.5, 10.0]\n", "uncertainty.mu"),
    "box of one value": (GOOD_PLANT + "[uncertainty]\nmu = [0.01]\nk = [2.5, 10.0]\n", "uncertainty.mu"),
    "duplicate names": (GOOD_PLANT + LQR + LQR, "design[1].name"),
    "unknown method": (GOOD_PLANT + '[[design]]\nname = "x"\nmethod = "pid"\n', "design[0].method"),
    "unknown design key": (GOOD_PLANT + '[[design]]\nname = "x"\nmethod = "open-loop"\ngain = 3\n', "design[0].gain"),
    "wrong pole count": (GOOD_PLANT + '[[design]]\nname = "p"\nmethod = "place"\npoles = [-1, -2, -3]\n',
                         "design[0].poles"),
    "missing conjugate": (GOOD_PLANT + '[[design]]\nname = "p"\nmethod = "place"\n'
                          'poles = ["-0.3+0.4j", "-0.3+0.4j", -1, -2]\n', "design[0].poles"),
    "Q wrong size": (GOOD_PLANT + '[[design]]\nname = "l"\nmethod = "lqr"\nQ = [1.0, 1.0]\n', "design[0].Q"),
    "R not positive definite": (GOOD_PLANT + '[[design]]\nname = "l"\nmethod = "lqr"\nR = -1.0\n', "design[0].R"),
    "x0 wrong length": (GOOD_PLANT + "[simulation]\nx0 = [1.0, 2.0]\n", "simulation.x0"),
    "not TOML": ("[plant\nM1 = 50\n", "not valid TOML"),
    "robust without box": (GOOD_PLANT + '[[design]]\nname = "r"\nmethod = "lmi-region"\nalpha = 0.1\n'
                           'robust = true\n', "design[0].robust"),
    "missing gain": (GOOD_PLANT + '[[design]]\nname = "o"\nmethod = "output-feedback"\n', "design[0].gain"),
    "impossible force limit": (GOOD_PLANT + '[[design]]\nname = "m"\nmethod = "mpc"\nF_max = 0.5\nv_ref = 10.0\n',
                               "design[0].F_max"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_problem_files_exit_2_with_one_line_naming_the_key(case, tmp_path, capsys):
    text, key = BAD_FILES[case]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out_dir = tmp_path / "out"
    assert main(["compare", str(path), "--out", str(out_dir)]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(path) in lines[0] and key in lines[0], err
    assert not out_dir.exists() and not list(tmp_path.glob(".out.*"))


def test_missing_file_is_bad_input(tmp_path, capsys):
    assert main(["eig", str(tmp_path / "nope.toml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_no_traceback_from_the_console_script(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[plant]\nM2 = -1\n")
    proc = subprocess.run([sys.executable, "-m", "locodesign", "eig", str(path)], capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith(f"error: {path}: plant.M2:")


def test_eig_json_follows_the_contract(capsys):
    assert main(["eig", str(PROBLEMS / "paper.toml"), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert {"open_loop", "designs"} <= set(data)
    paper = next(d for d in data["designs"] if d["name"] == "paper-gain")
    assert paper["status"] == "ok" and paper["K"] == [[0.0, 30.5, 0.0, 0.0]]
    assert set(paper["eigen"][0]) >= {"real", "imag", "damping", "frequency"}
    # Table 2's oscillatory pair, from the JSON itself.
    pair = [e for e in data["open_loop"]["eigen"] if e["kind"] == "oscillatory"]
    assert f"{pair[0]['damping']:.2e}" == "1.79e-02" and f"{pair[0]['frequency']:.2e}" == "5.48e-01"


def test_compare_writes_the_report(tmp_path, capsys):
    out = tmp_path / "report"
    assert main(["compare", str(PROBLEMS / "paper.toml"), "--out", str(out)]) == 0
    for name in ("results.json", "report.md", "report.html", "impulse.png", "bode.png", "root_locus.png",
                 "each_design.png"):
        assert (out / name).stat().st_size > 0
    data = json.loads((out / "results.json").read_text())
    names = [d["name"] for d in data["designs"]]
    assert "max-damping" in names and all(d["status"] == "ok" for d in data["designs"])
    assert all(d["certificate"]["passed"] for d in data["designs"])
    assert "data:image/png;base64," in (out / "report.html").read_text()
    assert "Eigenvalue" in capsys.readouterr().out


def test_compare_is_deterministic(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    main(["compare", str(PROBLEMS / "paper.toml"), "--out", str(a)])
    main(["compare", str(PROBLEMS / "paper.toml"), "--out", str(b)])
    assert (a / "results.json").read_text() == (b / "results.json").read_text()


def test_unknown_design_name_is_bad_input(capsys):
    assert main(["eig", str(PROBLEMS / "paper.toml"), "--design", "nope"]) == 2
    assert "--design" in capsys.readouterr().err


def test_eig_does_not_import_the_heavy_stacks():
    # `locodesign eig` must start fast: no cvxpy, casadi, python-control or matplotlib at start.
    code = ("import sys; from locodesign.cli import main; main(['eig', sys.argv[1]]); "
            "print(sorted(m for m in ('cvxpy', 'casadi', 'control', 'matplotlib') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code, str(PROBLEMS / "paper.toml")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "[]"
