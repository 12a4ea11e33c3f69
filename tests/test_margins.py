"""Loop margins (issue 9): every crossing on the whole frequency axis, no grid.

The reference is python-control's ``control.stability_margins`` of
``control.ss(A, B, K, 0)``: an independent method (it converts the loop to a
transfer function and takes the real roots of polynomials in w), with the
same choice of margin -- the gain margin nearest 1 in ``|log|`` among the
crossings of the negative real axis (those where ``L`` is real and positive
are dropped, as ours), the phase margin smallest in magnitude among the gain
crossovers.  Its conventions: the gain margin is a ratio, ``inf`` with ``wpc``
nan when there is no phase crossover; the phase margin lies in [-180, 180)
(ours in (-180, 180]: they differ only at exactly +-180).  Its polynomials
lose accuracy on larger trains (a 10-unit train already moves its phase
margin in the 5th digit), so it is compared on small models only.  Where the
definitions differ (a pole of ``L`` on the imaginary axis: python-control
returns a roundoff-sized gain margin there) only what is comparable is
compared.
"""

import numpy as np
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st


import locodesign as ld
from locodesign.analysis.riccati import riccati_gain
from locodesign.analysis.frequency import _Loop, default_omega, frequency_response, loop_margins
from locodesign.problem import LqrSpec, PlaceSpec

PROBLEMS = Path(__file__).resolve().parents[1] / "problems"

control = pytest.importorskip("control")

RTOL = 1e-7   # agreement with python-control asked for: 1e-6 or better (measured: a few 1e-12 at most)


def reference(A, B, K):
    """python-control's ``(gm, pm, wpc, wgc)`` of the loop ``K (sI - A)^-1 B``."""
    gm, pm, _, wpc, wgc, _ = control.stability_margins(control.ss(A, B, K, 0))
    return float(gm), float(pm), float(wpc), float(wgc)


def assert_matches_python_control(A, B, K, rtol=RTOL):
    m = loop_margins(A, B, K)
    gm, pm, wpc, wgc = reference(A, B, K)
    # assert_allclose takes inf == inf and nan == nan (no crossing on either side) as equal.
    np.testing.assert_allclose(m.gain_margin, gm, rtol=rtol, err_msg="gain margin")
    np.testing.assert_allclose(m.phase_crossover, wpc, rtol=rtol, err_msg="phase crossover")
    np.testing.assert_allclose(m.phase_margin_deg, pm, rtol=rtol, err_msg="phase margin")
    np.testing.assert_allclose(m.gain_crossover, wgc, rtol=rtol, err_msg="gain crossover")
    return m


def paper_design(spec):
    return ld.run_design(ld.Plant.paper(), spec)


@pytest.fixture(scope="module")
def hinf_robust():
    problem = ld.load_problem(PROBLEMS / "robust-box.toml")
    design = ld.run_design(problem.plant, problem.design_spec("hinf-robust"), problem.box)
    assert design.status == "ok"
    return problem.plant, design.K


# -- python-control on the designs of the project ---------------------------------------

@pytest.mark.parametrize("poles", [["-50", "-51", "-52+1j", "-52-1j"], ["-40+5j", "-40-5j", "-60", "-45"]])
def test_place_with_fast_poles_matches_python_control(poles):
    # Crossover far above the plant's modes (0.55 rad/s): the case a grid around them misses.
    d = paper_design(PlaceSpec(name="fast", method="place", poles=poles))
    m = assert_matches_python_control(d.plant.A, d.plant.B, d.K)
    assert m.gain_crossover > default_omega(d.plant.A, 4000)[-1]


@pytest.mark.parametrize("Q, R", [([10.0, 1.0, 10.0, 1.0], 0.01), ([1.0, 1.0, 1.0, 1.0], 1.0), ([100.0, 0.0, 0.0, 0.0], 1e-4)])
def test_lqr_matches_python_control(Q, R):
    d = paper_design(LqrSpec(name="lqr", method="lqr", Q=Q, R=R))
    m = assert_matches_python_control(d.plant.A, d.plant.B, d.K)
    # An LQR loop has a phase margin of at least 60 deg (Kalman's inequality |1 + L(jw)| >= 1).
    assert m.phase_margin_deg >= 60.0


@pytest.mark.parametrize("gain", [30.5, -30.5, 300.0])
def test_paper_output_gain_matches_python_control(gain):
    # K = gain * C with C = v1: the paper's speed loop (and its sign-flipped, unstable twin).
    p = ld.Plant.paper()
    assert_matches_python_control(p.A, p.B, gain * p.C)


def test_three_unit_train_matches_python_control():
    p = ld.Plant.train(3)
    K, _ = riccati_gain(p.A, p.B, np.eye(6), np.array([[0.01]]))
    assert_matches_python_control(p.A, p.B, K)
    assert_matches_python_control(p.A, p.B, 30.5 * p.C)


def test_hinf_robust_matches_python_control(hinf_robust):
    plant, K = hinf_robust
    m = assert_matches_python_control(plant.A, plant.B, K)
    # Sanity check against the numbers quoted in issue 9 (python-control's, to the digits quoted).
    assert m.phase_margin_deg == pytest.approx(88.83, abs=0.005)
    assert m.gain_crossover == pytest.approx(94.01, abs=0.005)


def test_dc_phase_crossover_is_one_over_the_dc_gain():
    # F = +g v1 (positive feedback): L(0) = -g / (mu g0 (M1 + M2)), the friction-limited speed,
    # real and negative, so the loop crosses -180 deg at w = 0 (closed form; python-control too).
    p = ld.Plant.paper()
    gain = 0.5 * 0.002 * 9.8 * 75.0
    m = assert_matches_python_control(p.A, p.B, -gain * p.C)
    assert m.phase_crossover == 0.0
    assert m.gain_margin == pytest.approx(2.0, rel=1e-12)


def test_double_integrator_starts_at_minus_180():
    # Without friction the plant has a double integrator; with position feedback L ~ k/s^2 at
    # DC: -180 deg with infinite gain, a crossing at w = 0 with factor 0 (the limit of
    # 1/|L(jw)|).  python-control returns the roundoff image of that 0 (about 1e-29 at a
    # nonzero wpc): its phase margin and crossover are compared, and its gain margin is tiny.
    p = ld.Plant.paper().with_parameters(mu=0.0)
    K = np.array([[2.0, 20.0, 0.0, 0.0]])
    m = loop_margins(p.A, p.B, K)
    gm, pm, wpc, wgc = reference(p.A, p.B, K)
    assert (m.gain_margin, m.gain_margin_db, m.phase_crossover) == (0.0, -np.inf, 0.0)
    assert gm < 1e-12
    assert m.phase_margin_deg == pytest.approx(pm, rel=RTOL)
    assert m.gain_crossover == pytest.approx(wgc, rel=RTOL)


# -- no grid -------------------------------------------------------------------------------

@pytest.mark.parametrize("omega", [np.logspace(-2, 2, 7), np.logspace(-3, 0, 50), np.array([0.1, 0.2])],
                         ids=["coarse", "stops-below-crossover", "two-points"])
def test_omega_does_not_change_the_answer(hinf_robust, omega):
    plant, K = hinf_robust
    expected = loop_margins(plant.A, plant.B, K)
    with pytest.warns(DeprecationWarning, match="ignores omega"):
        assert loop_margins(plant.A, plant.B, K, omega) == expected


def test_hinf_gain_crossover_lies_beyond_the_old_grid(hinf_robust):
    # Issue 9: the old grid (two decades above the fastest mode) ended at 54.77 rad/s.
    plant, K = hinf_robust
    assert default_omega(plant.A, 4000)[-1] == pytest.approx(np.sqrt(0.3) * 100, rel=1e-12)
    assert loop_margins(plant.A, plant.B, K).gain_crossover > 94.0


def test_schur_evaluation_is_the_frequency_response(hinf_robust):
    plant, K = hinf_robust
    w = np.logspace(-3, 3, 13)
    direct = frequency_response(plant.A, plant.B, K, w)[:, 0, 0]
    # Both are backward stable: they differ by roundoff times cond(jwI - A), ~ 1/w near the
    # rigid-body pole (1e-12 at w = 1e-3).
    assert np.allclose(_Loop(np.asarray(plant.A), np.asarray(plant.B), K)(w), direct, rtol=1e-10, atol=0)


# -- random stable plants ------------------------------------------------------------------

@st.composite
def stable_loops(draw):
    """A dense random plant made stable with decay rate ``decay``, and a random gain.

    Hypothesis draws the size, the seed of numpy's generator (dense Gaussian
    matrices, which Hypothesis' own arrays would fill mostly with zeros), the
    decay rate (down to 0.01 1/s: lightly damped modes, several crossings) and
    the loop gain (0.1 to 100).
    """
    n = draw(st.integers(2, 6))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    decay = draw(st.floats(0.01, 1.0))
    gain = 10.0 ** draw(st.floats(-1.0, 2.0))
    M = rng.standard_normal((n, n))
    A = M - (np.linalg.eigvals(M).real.max() + decay) * np.eye(n)
    return A, rng.standard_normal((n, 1)), gain * rng.standard_normal((1, n))


@settings(derandomize=True, deadline=None, max_examples=40)
@given(stable_loops())
def test_random_stable_loops_match_python_control(loop):
    assert_matches_python_control(*loop)


# -- inputs and size -----------------------------------------------------------------------

def test_no_loop_and_several_inputs_give_nan():
    p = ld.Plant.paper()
    two = ld.Plant.train(2, powered=(0, 1))
    for m in (loop_margins(p.A, p.B, None), loop_margins(p.A, p.B, np.zeros((1, 4))),
              loop_margins(two.A, two.B, np.ones((2, 4)))):
        assert np.all(np.isnan([m.gain_margin, m.gain_margin_db, m.phase_margin_deg, m.phase_crossover,
                                m.gain_crossover]))


@pytest.mark.parametrize("B, K, message", [(np.ones((3, 1)), np.ones((1, 4)), "B has 3 rows, expected 4"),
                                           (np.ones((4, 1)), np.ones((1, 3)), r"K has shape \(1, 3\), expected \(1, 4\)"),
                                           (np.ones((4, 1)), np.full((1, 4), np.nan), "K has non-finite")])
def test_bad_shapes_name_the_matrix(B, K, message):
    with pytest.raises(ValueError, match=message):
        loop_margins(ld.Plant.paper().A, B, K)


@pytest.mark.parametrize("units", [10, pytest.param(100, marks=pytest.mark.slow)])
def test_long_train_crossing_is_exact(units):
    # Up to 200 states (python-control's polynomials are no reference there): the crossing is
    # checked on the direct frequency response (a batched solve, no Schur form).  The cost,
    # about 0.4 s for 200 states with one BLAS thread, is measured outside the tests.
    p = ld.Plant.train(units)
    A, B = np.asarray(p.A), np.asarray(p.B)
    K, _ = riccati_gain(A, B, np.eye(2 * units), np.array([[0.01]]))
    m = loop_margins(A, B, K)
    L = frequency_response(A, B, K, [m.gain_crossover])[0, 0, 0]
    assert abs(L) == pytest.approx(1.0, abs=1e-9)
    assert m.phase_margin_deg == pytest.approx(np.degrees(np.angle(L)) + 180.0, abs=1e-9)
    assert m.phase_margin_deg >= 60.0   # LQR (Kalman's inequality)
