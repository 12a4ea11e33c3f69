"""Closed-loop spectra over a sweep grid by root tracking (issue 13): the characteristic polynomial
of every grid point, its roots followed along k from exact eigenvalues and verified by inclusion
disks; reference: numpy's eigvals at every point."""

import numpy as np
import pytest

import locodesign as ld
from locodesign.analysis.spectrum import CharPolyGrid, tracked_roots
from locodesign.model.region import Region
from locodesign.problem import LqrSpec
from locodesign.sweep import modal_metrics_grid, modal_metrics_points


def heavy_train(n_units):
    """The bench's heavy-haul train (bench/trains.py): locomotives at the head and the middle."""
    half = n_units // 2
    masses = [120e3] + [(25e3, 100e3)[i % 2] for i in range(half - 1)] + [120e3] + \
             [(100e3, 25e3)[i % 2] for i in range(n_units - half - 1)]
    return ld.Plant(tuple(masses), (5e6,), 0.002, 9.8, (5e4,), (0, half))


def eig_roots(plant, K, mus, ks):
    M, Kk = np.meshgrid(mus, ks, indexing="ij")
    return np.linalg.eigvals(plant.A_at(M, Kk) - plant.B @ K)


def assert_same_spectra(ours, ref, rtol):
    """Every point's roots equal as sets (optimal matching), relative to the point's largest root."""
    from locodesign.analysis.spectrum import match_poles

    ours, ref = ours.reshape(-1, ours.shape[-1]), ref.reshape(-1, ref.shape[-1])
    worst = max(np.max(np.abs(match_poles(r, o) - r)) / np.abs(r).max() for o, r in zip(ours, ref))
    assert worst < rtol


@pytest.mark.parametrize("n_units", [3, 6, 10])
def test_tracked_roots_are_numpys_eigenvalues_on_a_train_grid(n_units):
    plant = heavy_train(n_units)
    d = ld.run_design(plant, LqrSpec(name="l", method="lqr", R=1e-6))
    mus, ks = np.linspace(0.001, 0.004, 7), np.linspace(4e6, 6e6, 70)
    poly = CharPolyGrid(plant, d.K, (0.001, 0.004), (4e6, 6e6))
    BK = plant.B @ d.K
    roots, fallback = tracked_roots(poly.on_grid(mus, ks), ks,
                                    lambda i, j: np.linalg.eigvals(plant.A_at(mus[i], ks[j]) - BK))
    assert_same_spectra(roots, eig_roots(plant, d.K, mus, ks), 1e-9)
    assert fallback < 0.2 * roots[..., 0].size          # tracked, not eigvals everywhere


@pytest.fixture
def track_small_grids(monkeypatch):
    """The sweep tracks roots from 10^4 points up; these grids are smaller, and must be tracked."""
    monkeypatch.setattr("locodesign.sweep.TRACK_MIN_POINTS", 0)


def test_the_sweep_metrics_by_tracking_equal_the_eigvals_path(track_small_grids):
    plant = heavy_train(10)
    d = ld.run_design(plant, LqrSpec(name="l", method="lqr", R=1e-6))
    region = Region(alpha=0.05, min_damping=0.02)
    mus, ks = np.linspace(0.001, 0.004, 23), np.linspace(4e6, 6e6, 101)
    grid = modal_metrics_grid(plant, d.K, mus, ks, region)
    M, Kk = np.meshgrid(mus, ks, indexing="ij")
    ref = modal_metrics_points(plant, d.K, M.ravel(), Kk.ravel(), region, grid_shape=M.shape)
    np.testing.assert_allclose(grid["spectral_abscissa"], ref["spectral_abscissa"], rtol=1e-9)
    np.testing.assert_allclose(grid["min_damping"], ref["min_damping"], rtol=1e-9)
    # the region's edge passes through this box: both paths put each point on the same side
    assert 0 < ref["in_region"].mean() < 1
    np.testing.assert_array_equal(grid["in_region"], ref["in_region"])


def colliding_family(t):
    """(s + 1)^2 - (0.5 - t) times (s + 3)(s + 4)(s^2 + s + 25): a real pair meets at t = 0.5 and
    leaves the real axis -- a double root, where Newton cannot be verified."""
    out = []
    for ti in t:
        p = np.polymul(np.polymul([1.0, 2.0, 1.0 - (0.5 - ti)], np.polymul([1.0, 3.0], [1.0, 4.0])), [1.0, 1.0, 25.0])
        out.append(p[1:])
    return np.array(out)


def test_a_double_root_on_the_line_takes_the_exact_roots_there():
    t = np.linspace(0.0, 1.0, 201)
    coeffs = colliding_family(t)[None]                          # one line of 201 points
    exact = lambda i, j: np.array([np.roots(np.r_[1.0, coeffs[0, jj]]) for jj in j])
    roots, fallback = tracked_roots(coeffs, t, exact)
    ref = exact(np.zeros(201, int), np.arange(201))
    near = np.abs(t - 0.5) < 0.02
    assert_same_spectra(roots[0, ~near], ref[~near], 1e-12)
    assert_same_spectra(roots[0, near], ref[near], 1e-6)       # np.roots itself: sqrt(eps) at a double root
    assert 7 + 1 <= fallback < 60                               # seeds, and the points around t = 0.5


def test_a_train_whose_polynomials_are_too_ill_conditioned_takes_eigvals_everywhere():
    """20 units: the seeds' exact eigenvalues are not verifiable roots of a degree-40 polynomial in
    floating point, so tracking is refused and every point is numpy's."""
    plant = heavy_train(20)
    d = ld.run_design(plant, LqrSpec(name="l", method="lqr", R=1e-6))
    mus, ks = np.linspace(0.001, 0.004, 3), np.linspace(4e6, 6e6, 40)
    BK = plant.B @ d.K
    coeffs = CharPolyGrid(plant, d.K, (0.001, 0.004), (4e6, 6e6)).on_grid(mus, ks)
    roots, fallback = tracked_roots(coeffs, ks, lambda i, j: np.linalg.eigvals(plant.A_at(mus[i], ks[j]) - BK))
    assert fallback == roots[..., 0].size
    assert_same_spectra(roots, eig_roots(plant, d.K, mus, ks), 1e-13)


def test_polynomials_that_do_not_fit_the_matrices_are_not_tracked():
    """The seeds' exact eigenvalues must be roots of the interpolated polynomials, or nothing is tracked."""
    plant = heavy_train(5)
    d = ld.run_design(plant, LqrSpec(name="l", method="lqr", R=1e-6))
    mus, ks = np.linspace(0.001, 0.004, 3), np.linspace(4e6, 6e6, 64)
    coeffs = CharPolyGrid(plant, d.K, (0.001, 0.004), (4e6, 6e6)).on_grid(mus, ks)
    coeffs[..., -1] *= 1 + 1e-3                                 # a wrong constant term
    BK = plant.B @ d.K
    roots, fallback = tracked_roots(coeffs, ks, lambda i, j: np.linalg.eigvals(plant.A_at(mus[i], ks[j]) - BK))
    assert fallback == roots[..., 0].size
    assert_same_spectra(roots, eig_roots(plant, d.K, mus, ks), 1e-13)


def test_a_family_newton_cannot_follow_gives_up_and_is_still_exact():
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 1.0, 96)
    roots_true = -rng.uniform(0.5, 5.0, (96, 6)) + 1j * rng.uniform(-3, 3, (96, 6))   # no continuity at all
    polys = np.array([np.poly(np.r_[r, r.conj()]).real[1:] for r in roots_true])[None]
    exact = lambda i, j: np.array([np.roots(np.r_[1.0, polys[0, jj]]) for jj in j])
    roots, fallback = tracked_roots(polys, t, exact)
    assert fallback == 96
    assert_same_spectra(roots, exact(np.zeros(96, int), np.arange(96)), 1e-13)


def test_a_stiff_train_whose_polynomials_lose_its_slow_root_is_not_tracked(track_small_grids):
    """Found by an independent check: stiff couplers (10-100 MN/m) on 2-t to 670-t units put the
    interpolated coefficients 3e-5 off at the soft end of the box, so the slowest root (it is the
    spectral abscissa, -0.00338 1/s; mpmath at 50 digits agrees with eigvals to 1e-13) would be 2e-5
    off.  The seeds show that its disk is too wide for the metrics, and eigvals answer."""
    p = ld.Plant((97508.7, 2130.9, 68853.1, 671604.7, 5199.4, 52359.3), (1e7,), 0.002, 9.8, (0.037,), (1, 2, 4, 5))
    K = ld.run_design(p, LqrSpec(name="l", method="lqr", R=2.68e-4)).K
    mus, ks = np.linspace(0.0025, 0.0091, 7), np.geomspace(7.96e6, 1e8, 101)
    M, Kk = np.meshgrid(mus, ks, indexing="ij")
    ref = modal_metrics_points(p, K, M.ravel(), Kk.ravel(), grid_shape=M.shape)
    grid = modal_metrics_grid(p, K, mus, ks)
    for metric in ("spectral_abscissa", "min_damping"):
        np.testing.assert_allclose(grid[metric], ref[metric], rtol=1e-9)


def test_a_mode_crossing_the_rigid_tolerance_is_classified_as_eigvals_classify_it(track_small_grids):
    """Open loop (K = 0) of a 3-unit train with mu g swept across the rigid-mode tolerance: the
    friction mode -mu g is 'moving' above it and rigid below; tracked and eigvals agree everywhere."""
    from locodesign.analysis.modal import rigid_tolerance

    p = ld.Plant((120e3, 25e3, 120e3), (5e6,), 0.002, 9.8, (5e4,), (0, 1))
    K = np.zeros((2, 6))
    tol = rigid_tolerance(p.A)
    mus, ks = np.linspace(0.5, 2.0, 31) * tol / 9.8, np.linspace(4e6, 6e6, 101)
    M, Kk = np.meshgrid(mus, ks, indexing="ij")
    ref = modal_metrics_points(p, K, M.ravel(), Kk.ravel(), grid_shape=M.shape)
    grid = modal_metrics_grid(p, K, mus, ks)
    for metric in ("spectral_abscissa", "min_damping"):
        np.testing.assert_allclose(grid[metric], ref[metric], rtol=1e-9)
