"""results.json, eig --json, sweep.json and mpc --json validate against their schemas in docs/schemas/,
and infinite values are written the one documented way: the string "inf" (null is "not computed")."""

import json
import math
from pathlib import Path

import control
import numpy as np
import pytest

jsonschema = pytest.importorskip("jsonschema")
from referencing import Registry, Resource   # noqa: E402  (a dependency of jsonschema)

import locodesign as ld   # noqa: E402
from locodesign.cli import main   # noqa: E402
from locodesign.report.results import from_json, jsonable   # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
SCHEMAS = {p.name: json.loads(p.read_text()) for p in (ROOT / "docs" / "schemas").glob("*.schema.json")}
REGISTRY = Registry().with_resources([(s["$id"], Resource.from_contents(s)) for s in SCHEMAS.values()])


def validate(instance, schema: str) -> None:
    jsonschema.Draft202012Validator(SCHEMAS[schema], registry=REGISTRY).validate(instance)


def test_the_schemas_are_valid_json_schemas():
    assert set(SCHEMAS) == {"results.schema.json", "sweep.schema.json", "mpc.schema.json"}
    for schema in SCHEMAS.values():
        jsonschema.Draft202012Validator.check_schema(schema)


def test_results_json_of_the_paper_validates_and_writes_an_infinite_margin_as_inf(tmp_path):
    out = tmp_path / "paper"
    assert main(["compare", str(PROBLEMS / "paper.toml"), "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    validate(results, "results.schema.json")
    # The paper's plant (M1 = 50 kg engine, M2 = 25 kg car) as the report needs it to be written again.
    assert results["problem"]["plant"]["masses"] == [50.0, 25.0] and results["problem"]["file"] == "paper.toml"
    paper = next(d for d in results["designs"] if d["name"] == "paper-gain")
    # Reference: python-control finds no -180 deg crossing of the loop g v1 (its gain margin is inf).
    plant = ld.load_problem(PROBLEMS / "paper.toml").plant
    gm = control.stability_margins(control.ss(plant.A, plant.B, paper["details"]["gain"] * plant.C, 0))[0]
    assert math.isinf(gm)
    assert paper["metrics"]["gain_margin_db"] == "inf"
    assert from_json(paper["metrics"])["gain_margin_db"] == math.inf
    # null stays "not defined": the damping of the rigid-body mode.
    rigid = [row for row in results["open_loop"]["eigen"] if row["kind"] == "rigid-body"]
    assert rigid and all(row["damping"] is None for row in rigid)


def test_an_infeasible_design_and_eig_json_validate(tmp_path, capsys):
    out = tmp_path / "infeasible"
    assert main(["compare", str(PROBLEMS / "infeasible.toml"), "--out", str(out)]) == 1
    results = json.loads((out / "results.json").read_text())
    validate(results, "results.schema.json")
    assert {d["status"] for d in results["designs"]} & {"infeasible", "failed"}
    capsys.readouterr()
    assert main(["eig", str(PROBLEMS / "output-feedback.toml"), "--design", "lqg", "--json"]) == 0
    eig = json.loads(capsys.readouterr().out)
    validate(eig, "results.schema.json")
    assert {row["origin"] for row in eig["designs"][0]["eigen"]} == {"plant", "controller"}


@pytest.mark.slow
def test_sweep_json_validates(tmp_path):
    text = (PROBLEMS / "robust-box.toml").read_text().split("[sweep]")[0]
    problem = tmp_path / "small.toml"
    problem.write_text(text + "[sweep]\nmu = { min = 0.001, max = 0.01, n = 4 }\nk = { min = 2.5, max = 10.0, n = 3 }\n"
                       "samples = 5\n")
    out = tmp_path / "sweep"
    assert main(["sweep", str(problem), "--out", str(out), "--workers", "1"]) == 0
    sweep = json.loads((out / "sweep.json").read_text())
    validate(sweep, "sweep.schema.json")
    assert np.asarray(sweep["designs"]["lqr"]["spectral_abscissa"]).shape == (4, 3)


@pytest.mark.parametrize("problem, design", [("force-limited.toml", "speed-mpc-robust"),
                                             ("distributed-power.toml", None)])
def test_mpc_json_validates(tmp_path, problem, design):
    out = tmp_path / "run.json"
    args = ["mpc", str(PROBLEMS / problem), "--json", str(out)] + (["--design", design] if design else [])
    assert main(args) == 0
    run = json.loads(out.read_text())
    validate(run, "mpc.schema.json")
    assert len(run["t"]) == len(run["x"]) == len(run["F"])


def test_the_schemas_reject_what_the_contract_does_not_allow():
    good = jsonable({"open_loop": {"eigen": []}, "designs": [
        {"name": "a", "method": "lqr", "status": "ok", "K": [[1.0, 2.0]], "eigen": None, "certificate": None,
         "solver": None, "message": "", "metrics": {"gain_margin_db": math.inf, "failed": math.nan}}]})
    validate(good, "results.schema.json")
    for bad in ({"gain_margin_db": "Infinity"}, {"gain_margin_db": "nan"}):
        broken = json.loads(json.dumps(good))
        broken["designs"][0]["metrics"] = bad
        with pytest.raises(jsonschema.ValidationError):
            validate(broken, "results.schema.json")
    missing = json.loads(json.dumps(good))
    del missing["designs"][0]["K"]
    with pytest.raises(jsonschema.ValidationError):
        validate(missing, "results.schema.json")


def test_a_stopped_mpc_run_validates(tmp_path):
    text = (PROBLEMS / "force-limited.toml").read_text().split("# -- regulation")[0]
    text += ('[[design]]\nname = "hard"\nmethod = "mpc"\ndt = 0.1\nhorizon = 20\nF_max = 20.0\n'
             'deflection_max = 0.1\ndeflection_soft = false\nQ = [10.0, 1.0, 10.0, 1.0]\nR = 0.01\n'
             '[simulation]\nt_final = 5.0\nx0 = [0.5, 0.2, -0.5, -0.2]\n')
    path = tmp_path / "hard.toml"
    path.write_text(text)
    out = tmp_path / "run.json"
    assert main(["mpc", str(path), "--design", "hard", "--json", str(out)]) == 1
    run = json.loads(out.read_text())
    validate(run, "mpc.schema.json")
    assert run["failed_step"] == 0 and run["F"] == [None]
