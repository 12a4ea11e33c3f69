from pathlib import Path
"""Hostile input (issue 10): mutated problem files through the command line, in-process.

Hypothesis mutates problems/paper.toml (cheap designs only): it deletes keys,
retypes values, puts in nan / inf / 0 / 1e300 / 1e-300, huge arrays and odd
strings (newlines, Markdown, ``$``), or scales a number by up to 1e6 either
way (valid but extreme plants and gains, where memory and time ran away), and
runs ``eig`` on them, and ``compare`` on scaled ones (mostly valid, so the
whole evaluation and report run).
Whatever the input: the exit status is 0, 1 or 2, no exception escapes
``main``, stderr has at most one ``error:`` line of bounded length, and the
output directory is complete or absent.  Derandomised, so CI is reproducible;
the whole file takes well under 30 s on two cores.
"""

import base64
import contextlib
import io
import json
import math
import tomllib

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st


from locodesign.cli import main
from locodesign.limits import MAX_ERROR_CHARS

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"

BASE = tomllib.loads((PROBLEMS / "paper.toml").read_text())
BASE["design"].append({"name": "place", "method": "place",
                       "poles": ["-0.35+0.357j", "-0.35-0.357j", -0.5, -0.6]})
BASE.pop("sweep")   # cheap: compare without the robustness grid (a sweep is mutated back in below)
SWEEP = {"mu": {"min": 0.001, "max": 0.01, "n": 3}, "k": {"min": 2.5, "max": 10.0, "n": 3}}
# compare draws seven figures per run: three designs keep it near a second
COMPARED = dict(BASE, design=[d for d in BASE["design"] if d["name"] in ("paper-gain", "lqr", "place")])

ODD_STRINGS = ["", "x\n![leak](/etc/hostname)\ny", "x ![leak](/etc/hostname) y", "a\x1b[31mred", "$\\frobnicate$", "[bold]red[/]", "[/]", "x[/bold]", "<script>", "a|b", "_hidden",
               "25", "true", "nan", "-0.3+0.4j", "é\u202e", "x" * 600]
VALUES = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e300, -1e300, 1e-300, -1.0, 0, 1, -1, 2 ** 62,
                     True, False, [], {}, [1.0], [[1.0, 2.0], [3.0]], [0.1] * 1500, [0.0] * 4]),
    st.sampled_from(ODD_STRINGS),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(min_value=-(2 ** 63), max_value=2 ** 63 - 1),
)


def paths(value, prefix=()):
    """Every (path, value) inside a parsed TOML document."""
    yield prefix, value
    if isinstance(value, dict):
        for k, v in value.items():
            yield from paths(v, prefix + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from paths(v, prefix + (i,))


@st.composite
def mutated(draw, actions=("scale", "set", "scale", "set", "delete"), base=BASE):
    doc = json.loads(json.dumps(base))
    if draw(st.booleans()):
        doc["sweep"] = json.loads(json.dumps(SWEEP))
    for _ in range(draw(st.integers(1, 3))):
        spots = [p for p, v in paths(doc) if p and (actions != ("scale",) or isinstance(v, (int, float)))]
        path = draw(st.sampled_from(spots))
        parent = doc
        for part in path[:-1]:
            parent = parent[part]
        action = draw(st.sampled_from(actions))
        value = parent[path[-1]]
        if action == "delete":
            del parent[path[-1]]
        elif action == "scale" and isinstance(value, (int, float)) and not isinstance(value, bool):
            parent[path[-1]] = value * draw(st.sampled_from([1e-6, 1e-3, 0.1, 10.0, 1e3, 1e6, -1.0, 0.0]))
        else:
            parent[path[-1]] = draw(VALUES)
    return doc


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v)   # JSON's escapes are TOML basic-string escapes
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}" for k, x in v.items()) + "}"


def toml_text(doc) -> str:
    return "\n".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in doc.items()) + "\n"


def run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)   # an exception escaping main fails the test here
    return code, err.getvalue()


def check_outcome(code, err, out_dir, tmp):
    assert code in (0, 1, 2), err
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err
    assert len([line for line in lines if line.startswith("error:")]) <= 1, err
    if code == 2:
        assert len(lines) == 1 and lines[0].startswith("error: ") and len(lines[0]) <= MAX_ERROR_CHARS + 400, err
    if out_dir is not None:
        if code == 2:
            assert not out_dir.exists()
        else:
            assert {"results.json", "report.md", "report.html"} <= {p.name for p in out_dir.iterdir()}
        assert not [p for p in tmp.iterdir() if p.name.startswith(".")], "a temporary directory was left behind"


FUZZ = settings(max_examples=70, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@FUZZ
@given(doc=mutated())
def test_mutated_problem_files_never_crash(tmp_path_factory, doc):
    check_command(tmp_path_factory, doc, "eig")


@settings(FUZZ, max_examples=4)
@given(doc=mutated(actions=("scale",), base=COMPARED))
def test_scaled_problem_files_are_compared_or_refused(tmp_path_factory, doc):
    check_command(tmp_path_factory, doc, "compare")


def check_command(tmp_path_factory, doc, command):
    tmp = tmp_path_factory.mktemp("fuzz")
    path = tmp / "problem.toml"
    path.write_text(toml_text(doc))
    out_dir = tmp / "out" if command == "compare" else None
    argv = ["eig", str(path)] if command == "eig" else ["compare", str(path), "--out", str(out_dir)]
    code, err = run(argv)
    check_outcome(code, err, out_dir, tmp)


@settings(max_examples=25, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(argv=st.lists(st.sampled_from(["eig", "compare", "mpc", "sweep", "--out", "", "/", "--design", "nope",
                                      "--digits", "0", "-1", "17", "--json", "--workers", "--scheduler",
                                      "inproc://x", "--mu", "nan", "{paper}", "{missing}"]), max_size=6))
def test_command_line_misuse_never_crashes(tmp_path_factory, argv):
    tmp = tmp_path_factory.mktemp("argv")
    argv = [a.format(paper=PROBLEMS / "infeasible.toml", missing=tmp / "nope.toml") for a in argv]
    if argv[:1] in (["compare"], ["sweep"], ["mpc"]) and "--out" not in argv and "--json" not in argv:
        return   # a real run of a shipped problem: covered by the other tests, too slow here
    if "--out" in argv:
        i = argv.index("--out")
        if i + 1 < len(argv) and argv[i + 1] not in ("", "/"):
            return   # would run the whole problem into a real directory
    if "--json" in argv and argv[:1] == ["mpc"]:
        return
    code, err = run(argv)
    assert code in (0, 1, 2, 130), err
    assert "Traceback" not in err and len([x for x in err.splitlines() if x.startswith("error:")]) <= 1


LEAKS = ["x ![leak]({path}) y", "![x]({path})", "<img src=\"{path}\">", "[a]({path})", "![leak]({relative})",
         "$![m]({path})$", "![leak](file://{path})"]


def test_a_report_never_contains_a_file_named_in_the_problem(tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("TOPSECRET-6f1c2a9e-do-not-embed\n")
    work = tmp_path / "work"
    work.mkdir()
    (work / "secret.txt").write_bytes(secret.read_bytes())   # where "../secret.txt" from the output lands
    names = [t.format(path=secret, relative="../secret.txt") for t in LEAKS]
    names = [" ".join(names[i::3]) for i in range(3)]   # three designs carry every leak
    designs = [{"name": n, "method": "output-feedback", "gain": 30.5 + i} for i, n in enumerate(names)]
    designs.append({"name": LEAKS[0].format(path=secret) + " lqr", "method": "lqr", "Q": [10.0, 1.0, 10.0, 1.0],
                    "R": 0.01})
    problem = work / "![leak](secret.txt).toml"   # the file name is problem-file text too (the report's title)
    problem.write_text(toml_text({"plant": BASE["plant"], "design": designs}))
    out = work / "out"
    code, err = run(["compare", str(problem), "--out", str(out)])
    assert code == 0, err
    blob = base64.b64encode(secret.read_bytes()).decode()
    for report in ("report.md", "report.html"):
        text = (out / report).read_text()
        assert "TOPSECRET" not in text and blob not in text and blob[:16] not in text
    assert "data:image/png;base64," in (out / "report.html").read_text()
