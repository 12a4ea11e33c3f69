"""The house (issue 11): imports only go down, one registry of methods, every public name documented.

Modelled on python-control's ``docstrings_test.py``: the checks read the package's
own source (ast) and its public names, so a new module or method is checked too.
"""

import ast
import importlib
import importlib.util
import inspect
import json
import pkgutil
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
import pytest

import locodesign as ld
from locodesign.cli import main

PACKAGE = Path(ld.__file__).resolve().parent
PROBLEMS = PACKAGE.parent / "problems"

# Imports go down this list only (DESIGN.md, "Data flows one way"); within a layer, no cycle.
LAYERS = [
    {"cli", "__main__"},
    {"runner", "sweep", "report"},
    {"problem"},
    {"evaluate"},
    {"designs"},
    {"design", "mpc"},
    {"analysis"},
    {"model"},
    {"errors", "limits", "notebook", "threads"},
]
RANK = {unit: i for i, layer in enumerate(LAYERS) for unit in layer}


def module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(path: Path) -> set[str]:
    """Every locodesign module the file imports (at the top or inside functions)."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.startswith("locodesign"):
                if target != "locodesign":   # "from .. import limits" imports limits, not the package's API
                    out.add(target)
                for alias in node.names:   # "from . import limits" imports a module
                    if (PACKAGE.parent / Path(*f"{target}.{alias.name}".split("."))).with_suffix(".py").exists():
                        out.add(f"{target}.{alias.name}")
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("locodesign")}
    return out - {name}


def unit_of(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def import_graph() -> dict[str, set[str]]:
    return {module_name(p): imports_of(p) for p in PACKAGE.rglob("*.py")}


def test_imports_only_go_down_the_layers():
    upward = []
    for module, targets in import_graph().items():
        unit = unit_of(module)
        if unit == "__init__":
            continue   # the top-level package re-exports the public API
        for target in targets:
            other = unit_of(target)
            if other != "__init__" and other != unit and RANK[other] < RANK[unit]:
                upward.append(f"{module} -> {target}")
    assert not upward, "upward imports: " + ", ".join(sorted(upward))


def test_the_import_graph_has_no_cycle():
    graph = import_graph()
    state, cycles = {}, []

    def visit(node, stack):
        state[node] = "open"
        for target in graph.get(node, ()):
            if target not in graph:
                continue
            if state.get(target) == "open":
                cycles.append(" -> ".join(stack[stack.index(target):] + [target]) if target in stack else target)
            elif target not in state:
                visit(target, stack + [target])
        state[node] = "done"

    for node in graph:
        if node not in state:
            visit(node, [node])
    assert not cycles, cycles


def test_no_module_defines_a_top_level_name_twice():
    """A second ``def`` of the same name silently replaces the first (it happened: a root finder's
    sharper error bound was shadowed by the old one left below it)."""
    twice = []
    for path in sorted(PACKAGE.rglob("*.py")):
        seen = set()
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                if node.name in seen:
                    twice.append(f"{module_name(path)}.{node.name}")
                seen.add(node.name)
    assert not twice


def test_design_modules_never_print_plot_read_files_or_import_pydantic():
    for path in list((PACKAGE / "designs").rglob("*.py")) + list((PACKAGE / "mpc").rglob("*.py")):
        tree = ast.parse(path.read_text())
        names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
        modules = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        modules |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert not {"print", "open"} & names, path
        assert not any(m.startswith(("pydantic", "matplotlib", "rich")) for m in modules), path


# -- one registry of methods ----------------------------------------------------------------
def toy_design(plant, spec, box=None):
    """A toy method for the registry test: a fixed velocity gain ``u = -gain * v1``."""
    from locodesign.design import Certificate

    K = spec.gain * plant.output_matrix("v1")
    return ld.Design(name=spec.name, method=spec.method, plant=plant, K=K,
                     certificate=Certificate("eigenvalues", True, {}, 0.0, "toy"))


@pytest.fixture
def toy_method():
    from locodesign.problem.specs import DesignSpec, register, unregister

    class ToySpec(DesignSpec):
        """``toy``: a fixed velocity gain."""

        method: Literal["toy"]
        """The method."""
        gain: float = 40.0
        """The velocity gain, N s/m."""
        design_function: ClassVar = toy_design

    register(ToySpec)
    yield ToySpec
    unregister("toy")


TOY_FILE = """[plant]\nM1 = 50.0\nM2 = 25.0\n[uncertainty]\nmu = [0.001, 0.01]\nk = [2.5, 10.0]
[[design]]\nname = "my-toy"\nmethod = "toy"\ngain = 40.0
[sweep]\nmu = { min = 0.001, max = 0.01, n = 3 }\nk = { min = 2.5, max = 10.0, n = 3 }\n"""


def test_a_toy_method_appears_in_eig_compare_results_and_sweep_with_no_other_edit(toy_method, tmp_path, capsys):
    path = tmp_path / "toy.toml"
    path.write_text(TOY_FILE)
    assert main(["eig", str(path), "--json"]) == 0
    eig = json.loads(capsys.readouterr().out)
    assert eig["designs"][0]["method"] == "toy" and eig["designs"][0]["status"] == "ok"
    out = tmp_path / "out"
    assert main(["compare", str(path), "--out", str(out)]) == 0
    results = json.loads((out / "results.json").read_text())
    design = results["designs"][0]
    assert design["method"] == "toy"
    K = np.array(design["K"])
    assert K == pytest.approx(np.array([[0.0, 40.0, 0.0, 0.0]]))
    assert main(["sweep", str(path), "--out", str(tmp_path / "sweep"), "--workers", "1"]) == 0
    sweep = json.loads((tmp_path / "sweep" / "sweep.json").read_text())
    assert "my-toy" in sweep["designs"] and len(sweep["designs"]["my-toy"]["spectral_abscissa"]) == 3


def test_an_unknown_method_lists_the_registered_ones(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text('[[design]]\nname = "x"\nmethod = "pid"\n')
    assert main(["eig", str(path)]) == 2
    err = capsys.readouterr().err
    from locodesign.problem.specs import methods

    assert all(m in err for m in methods())


def test_a_problem_built_in_python_can_be_swept():
    from locodesign.problem import problem_from_dict
    from locodesign.sweep import run_sweep

    data = {"design": [{"name": "paper", "method": "output-feedback", "gain": 30.5}],
            "sweep": {"mu": {"min": 0.001, "max": 0.01, "n": 3}, "k": {"min": 2.5, "max": 10.0, "n": 2}}}
    problem = problem_from_dict(data)
    assert problem.path is None
    result = run_sweep(problem, workers=1)
    assert result.status == {"paper": "ok"} and result.designs["paper"]["spectral_abscissa"].shape == (3, 2)


# -- documentation --------------------------------------------------------------------------------
def public_modules():
    for info in pkgutil.walk_packages([str(PACKAGE)], "locodesign."):
        if not any(part.startswith("_") for part in info.name.split(".")[1:]):
            yield importlib.import_module(info.name)


def public_names(module):
    names = getattr(module, "__all__", None)
    for name, obj in vars(module).items():
        if name.startswith("_") or (names is not None and name not in names):
            continue
        if (inspect.isfunction(obj) or inspect.isclass(obj)) and obj.__module__ == module.__name__:
            yield name, obj


def test_every_public_module_class_and_function_has_a_docstring():
    missing = []
    for module in public_modules():
        if not (module.__doc__ or "").strip():
            missing.append(module.__name__)
        for name, obj in public_names(module):
            if not (inspect.getdoc(obj) or "").strip() or inspect.getdoc(obj) == inspect.getdoc(object):
                missing.append(f"{module.__name__}.{name}")
    assert not missing, "no docstring: " + ", ".join(missing)


def test_every_problem_file_key_is_documented():
    from locodesign.problem.specs import REGISTRY, SECTIONS, AxisSpec

    missing = []
    for cls in list(SECTIONS.values()) + [AxisSpec] + list(REGISTRY.values()):
        for key, field in cls.model_fields.items():
            if not (field.description or "").strip():
                missing.append(f"{cls.__name__}.{key}")
    assert not missing, "undocumented keys: " + ", ".join(missing)


def test_public_functions_document_their_parameters():
    """numpydoc: a public function of the API with arguments has a Parameters section naming each."""
    missing = []
    for name in ld.__all__:
        obj = getattr(ld, name)
        if not inspect.isfunction(obj):
            continue
        doc = inspect.getdoc(obj) or ""
        for param in inspect.signature(obj).parameters:
            if param not in doc:
                missing.append(f"{name}({param})")
    assert not missing, missing


def test_the_doctests_pass():
    import doctest

    failures = 0
    for module in public_modules():
        failures += doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS).failed
    assert failures == 0


# -- the file contracts ------------------------------------------------------------------------------
def contract() -> dict[str, tuple[set, set]]:
    """docs/usage.md's "Output contracts" block: file -> (required keys, optional keys)."""
    text = (PACKAGE.parent / "docs" / "usage.md").read_text()
    block = text.split("```contract\n", 1)[1].split("```", 1)[0]
    out = {}
    for line in block.strip().splitlines():
        name, keys = line.split(": ", 1)
        keys = [k.strip() for k in keys.split(",")]
        out[name] = ({k for k in keys if not k.endswith("?")}, {k.rstrip("?") for k in keys if k.endswith("?")})
    return out


def assert_keys(actual: set, name: str, spec: dict):
    required, optional = spec[name]
    assert required <= actual, f"{name}: missing {required - actual}"
    assert actual <= required | optional, f"{name}: undocumented {actual - required - optional}"


def test_outputs_follow_the_documented_contract(tmp_path, capsys):
    spec = contract()
    out = tmp_path / "out"
    assert main(["compare", str(PROBLEMS / "paper.toml"), "--out", str(out)]) == 0
    capsys.readouterr()
    results = json.loads((out / "results.json").read_text())
    assert_keys(set(results), "results.json", spec)
    for design in results["designs"]:
        assert_keys(set(design), "results.json designs[]", spec)
    assert main(["eig", str(PROBLEMS / "paper.toml"), "--json"]) == 0
    for design in json.loads(capsys.readouterr().out)["designs"]:
        assert_keys(set(design), "eig --json designs[]", spec)
    run = tmp_path / "run.json"
    assert main(["mpc", str(PROBLEMS / "force-limited.toml"), "--design", "mpc-casadi", "--json", str(run)]) == 0
    assert_keys(set(json.loads(run.read_text())), "mpc --json", spec)
    small = tmp_path / "small.toml"
    small.write_text((PROBLEMS / "paper.toml").read_text().split("[sweep]")[0]
                     + "[sweep]\nmu = { min = 0.001, max = 0.01, n = 2 }\nk = { min = 2.5, max = 10.0, n = 2 }\n")
    assert main(["sweep", str(small), "--out", str(tmp_path / "sweep"), "--workers", "1"]) == 0
    sweep = json.loads((tmp_path / "sweep" / "sweep.json").read_text())
    assert_keys(set(sweep), "sweep.json", spec)
    for entry in sweep["designs"].values():
        assert_keys(set(entry), "sweep.json designs.NAME", spec)
