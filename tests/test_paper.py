"""The paper's designs reproduced (docs/paper.md)."""

import numpy as np
import pytest

import locodesign as ld


def test_max_damping_gain(paper_problem):
    d = ld.run_design(paper_problem.plant, paper_problem.design_spec("max-damping"))
    gain, zeta = d.details["gain"], d.details["damping"]
    # Independent check: a brute-force scan of numpy eigenvalues over gains 0..200 in steps of 1e-3.
    p = paper_problem.plant
    gains = np.arange(0, 200, 1e-3)
    eig = np.linalg.eigvals(p.A[None] - gains[:, None, None] * (p.B @ p.C)[None])
    osc = np.abs(eig.imag) > 1e-9
    z = np.where(osc, -np.cos(np.angle(eig)), 1.0).min(axis=1)
    assert gain == pytest.approx(gains[np.argmax(z)], abs=2e-3)
    assert zeta == pytest.approx(z.max(), abs=1e-9)
    assert gain == pytest.approx(30.632, abs=1e-3) and zeta == pytest.approx(0.129483, abs=1e-6)
    assert d.certificate.passed


def test_paper_gain_is_within_one_percent_of_max_damping(paper_problem):
    # The paper's 30.5 "for minimum overshoot" sits near the damping optimum (flat there).
    d = ld.run_design(paper_problem.plant, paper_problem.design_spec("max-damping"))
    assert abs(30.5 - d.details["gain"]) / d.details["gain"] < 0.01


def test_readme_api_example(paper_problem):
    design = ld.run_design(paper_problem.plant, paper_problem.design_spec("max-damping"))
    ev = ld.evaluate(design, t_final=60.0)
    rows = ev.modal.rows()
    assert rows[0]["kind"] == "rigid-body" and rows[0]["damping"] is None
    cl = design.closed_loop(output="coupler_deflection")
    import control

    assert np.allclose(np.sort_complex(control.poles(cl)), np.sort_complex(np.linalg.eigvals(design.closed_loop_A())))
