"""The command line: outputs, exit statuses, and bad input (one line, status 2, nothing written)."""

import json
import subprocess
import sys

from pathlib import Path

import pytest


from locodesign.cli import main

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"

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
    "newline in a name": (GOOD_PLANT + '[[design]]\nname = "a\\nb"\nmethod = "open-loop"\n', "design[0].name"),
    "escape in a name": (GOOD_PLANT + '[[design]]\nname = "a\\u001b[31mb"\nmethod = "open-loop"\n', "design[0].name"),
    "missing gain": (GOOD_PLANT + '[[design]]\nname = "o"\nmethod = "output-feedback"\n', "design[0].gain"),
    "impossible force limit": (GOOD_PLANT + '[[design]]\nname = "m"\nmethod = "mpc"\nF_max = 0.5\nv_ref = 10.0\n',
                               "design[0].F_max"),
    # issue 10: inf and nan are refused everywhere (finite floats in every spec)
    "infinite k": ("[plant]\nk = inf\n" + LQR, "plant.k"),
    "infinite mu": ("[plant]\nmu = inf\n" + LQR, "plant.mu"),
    "infinite g": ("[plant]\ng = inf\n" + LQR, "plant.g"),
    "nan in x0": (GOOD_PLANT + LQR + "[simulation]\nx0 = [nan, 0.2, -0.5, -0.2]\n", "simulation.x0[0]"),
    "-inf in an h2 Q": (GOOD_PLANT + '[[design]]\nname = "h"\nmethod = "h2"\nQ = [-inf, 1.0, 1.0, 1.0]\n',
                        "design[0].Q[0]"),
    "infinite t_final": (GOOD_PLANT + LQR + "[simulation]\nt_final = inf\n", "simulation.t_final"),
    "nan gain": (GOOD_PLANT + '[[design]]\nname = "g"\nmethod = "output-feedback"\ngain = nan\n', "design[0].gain"),
    "nan pole string": (GOOD_PLANT + '[[design]]\nname = "p"\nmethod = "place"\npoles = ["nan", -1, -2, -3]\n',
                        "design[0].poles"),
    "nan v_ref": (GOOD_PLANT + '[[design]]\nname = "m"\nmethod = "mpc"\nF_max = 20.0\nv_ref = nan\n',
                  "design[0].v_ref"),
    "infinite sweep max": (GOOD_PLANT + LQR + "[sweep]\nmu = { min = 0.001, max = inf, n = 3 }\n"
                           "k = { min = 2.5, max = 10.0, n = 3 }\n", "sweep.mu.max"),
    # TOML's types are kept: bools and strings are never numbers, numbers never bools
    "boolean mass": ("[plant]\nM1 = true\n" + LQR, "plant.M1"),
    "string mass": ('[plant]\nM2 = "25"\n' + LQR, "plant.M2"),
    "string boolean": (GOOD_PLANT + '[[design]]\nname = "r"\nmethod = "lmi-region"\nalpha = 0.1\nrobust = "true"\n',
                       "design[0].robust"),
    "integer boolean": (GOOD_PLANT + '[[design]]\nname = "r"\nmethod = "lmi-region"\nalpha = 0.1\nrobust = 1\n',
                        "design[0].robust"),
    "ragged Q": (GOOD_PLANT + '[[design]]\nname = "l"\nmethod = "lqr"\nQ = [[1.0, 2.0], [3.0]]\n', "design[0].Q"),
    "negative sweep seed": (GOOD_PLANT + LQR + "[sweep]\nmu = { min = 0.001, max = 0.01, n = 3 }\n"
                            "k = { min = 2.5, max = 10.0, n = 3 }\nsamples = 2\nseed = -1\n", "sweep.seed"),
    "negative robust-place seed": (GOOD_PLANT + "[uncertainty]\nmu = [0.001, 0.01]\nk = [2.5, 10.0]\n"
                                   '[[design]]\nname = "r"\nmethod = "robust-place"\nalpha = 0.1\nmax_gain = 200.0\n'
                                   "seed = -1\n", "design[0].seed"),
    "sweep of a single unit": ("[plant]\nmasses = [50.0]\n[sweep]\nmu = { min = 0.001, max = 0.01, n = 3 }\n"
                               "k = { min = 2.5, max = 10.0, n = 3 }\n", "sweep.k"),
    "absurd gain": (GOOD_PLANT + '[[design]]\nname = "g"\nmethod = "output-feedback"\ngain = 1e300\n',
                    "design[0].gain"),
    "huge pole": (GOOD_PLANT + '[[design]]\nname = "p"\nmethod = "place"\npoles = [1e300, -1, -2, -3]\n',
                  "design[0].poles"),
    # caps (locodesign/limits.py), refused before any work
    "sweep of 10^10 points": (GOOD_PLANT + LQR + "[sweep]\nmu = { min = 0.001, max = 0.01, n = 100000 }\n"
                              "k = { min = 2.5, max = 10.0, n = 100000 }\n", "sweep"),
    "sweep of 3e6 samples": (GOOD_PLANT + LQR + "[sweep]\nmu = { min = 0.001, max = 0.01, n = 3 }\n"
                             "k = { min = 2.5, max = 10.0, n = 3 }\nsamples = 3000000\n", "sweep"),
    "MPC horizon 2000": (GOOD_PLANT + '[[design]]\nname = "m"\nmethod = "mpc"\nF_max = 20.0\nhorizon = 2000\n',
                         "design[0].horizon"),
    "robust MPC run too costly": (GOOD_PLANT + "[uncertainty]\nmu = [0.001, 0.01]\nk = [2.5, 10.0]\n"
                                  '[[design]]\nname = "m"\nmethod = "mpc"\nF_max = 20.0\nhorizon = 200\n'
                                  "robust = true\n", "design[0].horizon"),
    "simulation dt 1e-9": (GOOD_PLANT + LQR + "[simulation]\ndt = 1e-9\n", "simulation.dt"),
    "MPC run of 10^10 steps": (GOOD_PLANT + '[[design]]\nname = "m"\nmethod = "mpc"\nF_max = 20.0\n'
                               "[simulation]\nt_final = 1e9\n", "design[0].dt"),
    "x0 of 5000 entries": (GOOD_PLANT + LQR + "[simulation]\nx0 = [" + ", ".join(["0.1"] * 5000) + "]\n",
                           "simulation.x0"),
    "name of 600 characters": (GOOD_PLANT + '[[design]]\nname = "' + "n" * 600 + '"\nmethod = "lqr"\n',
                               "design[0].name"),
    "train of 101 units": ("[plant]\nmasses = [" + ", ".join(["10.0"] * 101) + "]\n", "plant.masses"),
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
    assert len(lines[0]) < 700 and "Traceback" not in err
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


@pytest.mark.slow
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


# -- issue 10: hostile input ---------------------------------------------------------------
def one_error_line(capsys):
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("content, words", [
    (b"\xff\xfe\x00\x01garbage\x80", "not UTF-8"),
    (b"[plant]\nM1 = 5" + b"0" * (2 << 20) + b"\n", "larger than"),
])
def test_binary_and_oversized_files_are_refused_fast(tmp_path, capsys, content, words):
    import time

    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    start = time.perf_counter()
    assert main(["eig", str(path)]) == 2
    assert time.perf_counter() - start < 5.0
    line = one_error_line(capsys)
    assert str(path) in line and words in line


@pytest.mark.parametrize("argv, key", [
    (["eig", "{paper}", "--digits", "0"], "--digits"),
    (["eig", "{paper}", "--digits", "-1"], "--digits"),
    (["sweep", "{paper}", "--out", "{tmp}/o", "--scheduler", "bogus"], "--scheduler"),
    (["sweep", "{paper}", "--out", "{tmp}/o", "--scheduler", "http://localhost:8786"], "--scheduler"),
    (["sweep", "{paper}", "--out", "{tmp}/o", "--scheduler", "inproc://x"], "--scheduler"),
    (["sweep", "{paper}", "--out", "{tmp}/o", "--workers", "0"], "--workers"),
    (["mpc", "{paper}", "--mu", "inf"], "--mu"),
    (["compare", "{paper}", "--out", ""], "--out"),
    (["compare", "{paper}", "--out", "/"], "--out"),
    (["compare", "{paper}", "--out", "~"], "--out"),
    (["compare", "{paper}", "--out", "{paper}"], "--out"),
    (["mpc", str(PROBLEMS / "force-limited.toml"), "--json", "{tmp}"], "--json"),
    (["mpc", str(PROBLEMS / "force-limited.toml"), "--json", "{tmp}/no/such/dir/run.json"], "--json"),
])
def test_command_line_misuse_is_one_line_and_exit_2(tmp_path, capsys, argv, key):
    import os

    argv = [os.path.expanduser(a.format(paper=PROBLEMS / "paper.toml", tmp=tmp_path)) for a in argv]
    assert main(argv) == 2
    assert key in one_error_line(capsys)
    assert not (tmp_path / "o").exists() and not list(tmp_path.glob(".*"))


def test_a_directory_in_the_way_of_an_output_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "out"
    (out / "results.json").mkdir(parents=True)
    assert main(["compare", str(PROBLEMS / "paper.toml"), "--out", str(out)]) == 2
    assert "results.json" in one_error_line(capsys)
    assert sorted(p.name for p in out.iterdir()) == ["results.json"]


def test_a_read_only_out_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    import tempfile

    def refuse(*args, **kwargs):   # what a read-only mount answers (root ignores permission bits)
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    assert main(["compare", str(PROBLEMS / "paper.toml"), "--out", str(tmp_path / "out")]) == 2
    assert "Read-only file system" in one_error_line(capsys)
    assert list(tmp_path.iterdir()) == []


def test_a_new_run_replaces_the_files_of_an_earlier_one(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "sweep.json").write_text("{}")            # ours, from an earlier sweep: stale
    (out / "sweep_old_design_min_damping.png").write_text("")
    (out / "notes.txt").write_text("mine")           # the user's: kept
    assert main(["compare", str(PROBLEMS / "paper.toml"), "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert "results.json" in names and "notes.txt" in names
    assert "sweep.json" not in names and "sweep_old_design_min_damping.png" not in names
    assert not [n for n in names if n.startswith(".")]


@pytest.mark.parametrize("design", [
    '[[design]]\nname = "too-fast"\nmethod = "lmi-region"\nalpha = 5.0\nmax_frequency = 6.0\nrobust = true\n',
    "",
])
def test_compare_reports_every_status_when_no_design_is_ok(tmp_path, capsys, design):
    path = tmp_path / "p.toml"
    path.write_text(GOOD_PLANT + "[uncertainty]\nmu = [0.001, 0.01]\nk = [2.5, 10.0]\n" + design)
    out = tmp_path / "out"
    assert main(["compare", str(path), "--out", str(out)]) == 1
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err and "error:" not in captured.err
    data = json.loads((out / "results.json").read_text())
    assert all(d["status"] != "ok" and d["message"] for d in data["designs"])
    for d in data["designs"]:
        assert d["name"] in captured.out and d["status"] in captured.out
    assert (out / "report.html").stat().st_size > 0 and not (out / "each_design.png").exists()


def test_a_huge_gain_keeps_the_slow_pair_oscillatory(tmp_path, capsys):
    # gain 1e10 pins the engine; the car still swings at sqrt(k/M2) = 0.447 rad/s with damping
    # mu g / (2 * 0.447) = 0.0219 (closed form), which is not a rigid-body mode.
    path = tmp_path / "gain.toml"
    path.write_text(GOOD_PLANT + '[[design]]\nname = "g"\nmethod = "output-feedback"\ngain = 1e10\n')
    assert main(["eig", str(path), "--json"]) == 0
    eigen = json.loads(capsys.readouterr().out)["designs"][0]["eigen"]
    assert [e["kind"] for e in eigen].count("rigid-body") == 1
    pair = [e for e in eigen if e["kind"] == "oscillatory"]
    assert len(pair) == 2 and pair[0]["damping"] == pytest.approx(0.0098 / 0.4471, rel=1e-3)


def test_a_failed_evaluation_carries_no_passed_certificate():
    from locodesign.design import Certificate, Design
    from locodesign.model.plant import Plant
    from locodesign.runner import _safe_evaluate

    class Broken:   # a controller whose closed-loop run crashes
        v_ref = None
        dt = 0.1

        def task_start(self, x0):
            raise RuntimeError("run crashed")

    d = Design(name="m", method="mpc", plant=Plant.paper(), status="ok", K=[[1.0, 1.0, 1.0, 1.0]],
               certificate=Certificate("mpc", True),
               controller=Broken(), dt=0.1)
    ev = _safe_evaluate(d, {})
    assert ev.status == "failed" and not ev.design.certificate.passed
    assert "run crashed" in ev.design.certificate.notes and "run crashed" in ev.design.message


def test_poles_far_apart_are_not_repeats():
    # Repeats are judged relative to each pole's own size, not the largest pole's:
    # -1e5 beside -1, -2, -3 is no repeat (a 1e-12 * 1e5 tolerance made them "repeated 3 times").
    from locodesign.designs.weights import parse_poles

    assert len(parse_poles([-1e5, -1, -2, -3], 4, 1)) == 4
    with pytest.raises(ValueError, match="repeated 2 times"):
        parse_poles([-1e5, -1, -1, -3], 4, 1)


def test_sigterm_leaves_the_output_directory_as_it_was(tmp_path):
    """Found by fuzzing: `timeout` (SIGTERM) left the staging directory inside DIR; Ctrl-C did not."""
    import signal
    import subprocess
    import sys

    out = tmp_path / "out"
    out.mkdir()
    problem = Path(__file__).parents[1] / "problems" / "heavy-haul.toml"   # minutes of work: still running
    proc = subprocess.Popen([sys.executable, "-m", "locodesign", "compare", str(problem), "--out", str(out)],
                            stderr=subprocess.PIPE, text=True)
    first = proc.stderr.readline()          # the first progress line: the run has started its work
    proc.send_signal(signal.SIGTERM)
    rest = proc.communicate(timeout=120)[1]
    assert first and proc.returncode == 143, (first, rest)
    assert rest.strip().splitlines()[-1] == "error: terminated"
    assert list(out.iterdir()) == [] and not any(p.name.startswith(".out") for p in tmp_path.iterdir())
