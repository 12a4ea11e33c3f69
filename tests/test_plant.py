"""The model: the paper's matrices (5), trains, the affine split and ZOH."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from locodesign import Plant, ProblemError


def paper_matrices(M1=50.0, M2=25.0, k=5.0, mu=0.002, g=9.8):
    # Paper, matrix (5) (DESIGN.md: equation (3) drops an X1; (5) is right).
    A = np.array([[0, 1, 0, 0], [-k / M1, -mu * g, k / M1, 0], [0, 0, 0, 1], [k / M2, 0, -k / M2, -mu * g]])
    B = np.array([[0], [1 / M1], [0], [0]])
    C = np.array([[0, 1, 0, 0]])
    return A, B, C, np.zeros((1, 1))


def test_paper_plant_equals_matrix_5_exactly():
    p = Plant.paper()
    A, B, C, D = paper_matrices()
    assert np.array_equal(p.A, A) and np.array_equal(p.B, B)
    assert np.array_equal(p.C, C) and np.array_equal(p.D, D)
    assert p.state_names == ("x1", "v1", "x2", "v2")


def test_two_unit_train_is_the_paper_plant():
    t = Plant.train(2, engine_mass=50.0, car_mass=25.0, k=5.0, mu=0.002, g=9.8)
    A, B, C, D = paper_matrices()
    assert np.array_equal(t.A, A) and np.array_equal(t.B, B) and np.array_equal(t.C, C)


@given(st.floats(1, 1e5), st.floats(1, 1e5), st.floats(1e-3, 1e6), st.floats(0, 0.5), st.floats(1, 20))
@settings(max_examples=50, deadline=None)
def test_any_two_mass_plant_matches_the_formula(M1, M2, k, mu, g):
    p = Plant((M1, M2), (k,), mu, g)
    A, B, _, _ = paper_matrices(M1, M2, k, mu, g)
    assert np.array_equal(p.A, A) and np.array_equal(p.B, B)


def test_matrices_are_read_only():
    with pytest.raises(ValueError):
        Plant.paper().A[0, 0] = 1.0


def test_outputs():
    p = Plant.paper()
    assert np.array_equal(p.output_matrix("coupler_deflection"), [[1, 0, -1, 0]])
    assert np.array_equal(p.output_matrix("v2"), [[0, 0, 0, 1]])
    with pytest.raises(ProblemError, match="unknown output"):
        p.output_matrix("speed")


def test_train_structure():
    t = Plant((60.0, 20.0, 30.0, 25.0), (4.0, 5.0, 6.0), 0.003, 9.8, (0.1, 0.2, 0.3), powered=(0, 2))
    assert t.A.shape == (8, 8) and t.B.shape == (8, 2)
    # Rigid-body motion (all positions equal, at rest) is an equilibrium: A [1,0,1,0,...] = 0.
    rigid = np.tile([1.0, 0.0], 4)
    assert np.allclose(t.A @ rigid, 0, atol=1e-15)
    # Momentum balance: couplings are internal, so sum_i M_i a_i = -mu g sum_i M_i v_i.
    v = np.array([0.0, 1.0, 0.0, 2.0, 0.0, 3.0, 0.0, 4.0])
    a = (t.A @ v)[1::2]
    assert np.isclose(np.dot(t.masses, a), -0.003 * 9.8 * np.dot(t.masses, v[1::2]), rtol=1e-12)
    assert t.B[5, 1] == 1 / 30.0 and t.B[1, 0] == 1 / 60.0


@given(st.integers(2, 12), st.floats(0, 0.05), st.floats(0.1, 50))
@settings(max_examples=30, deadline=None)
def test_affine_split_is_exact(n, mu, k):
    t = Plant.train(n, k=1.0, mu=0.001)
    A0, A_mu, A_k = t.affine_split()
    direct = t.with_parameters(mu=mu, k=k).A
    assert np.allclose(A0 + mu * A_mu + k * A_k, direct, rtol=1e-14, atol=1e-15)
    assert np.allclose(t.A_at(np.array([mu]), np.array([k]))[0], direct, rtol=1e-14, atol=1e-15)


def test_zoh_matches_scipy_cont2discrete():
    from scipy.signal import cont2discrete

    p = Plant.paper()
    Ad, Bd = p.discretize(0.1)
    Ad_ref, Bd_ref, *_ = cont2discrete((p.A, p.B, p.C, p.D), 0.1, method="zoh")
    assert np.allclose(Ad, Ad_ref, rtol=1e-12, atol=1e-14) and np.allclose(Bd, Bd_ref, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("kwargs, key", [
    (dict(masses=(50.0, -1.0)), "plant.masses"), (dict(stiffness=(0.0,)), "plant.k"),
    (dict(mu=-0.1), "plant.mu"), (dict(g=0.0), "plant.g"), (dict(powered=(3,)), "plant.powered"),
])
def test_non_physical_plants_are_refused(kwargs, key):
    with pytest.raises(ProblemError) as e:
        Plant(**kwargs)
    assert e.value.key == key


def test_to_control_round_trip():
    import control

    sys = Plant.paper().state_space("v1").to_control()
    assert isinstance(sys, control.StateSpace) and sys.nstates == 4
    assert np.array_equal(sys.A, Plant.paper().A)
