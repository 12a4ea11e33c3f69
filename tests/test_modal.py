"""The modal table: MATLAB damp semantics; the paper's Tables 2 and 3."""

import numpy as np
import pytest

from locodesign import Plant, modal_table
from locodesign.analysis.modal import rigid_tolerance
from locodesign.report.tables import modal_rows


def fmt3(x):
    return f"{x:.2e}"


# Paper, Table 2 (uncontrolled). The first row prints LAPACK roundoff of an exact 0
# (A [1,0,1,0]' = 0), so it is asserted as a labelled rigid-body mode instead.
TABLE_2 = [("-1.96e-02", "0.00e+00", "1.00e+00", "1.96e-02"),
           ("-9.80e-03", "5.48e-01", "1.79e-02", "5.48e-01"),
           ("-9.80e-03", "-5.48e-01", "1.79e-02", "5.48e-01")]
# Paper, Table 3 (with feedback); reproduced by gains in [29.698, 29.746] (docs/paper.md).
TABLE_3 = [("-6.43e-02", "4.93e-01", "1.29e-01", "4.97e-01"),
           ("-6.43e-02", "-4.93e-01", "1.29e-01", "4.97e-01"),
           ("-5.05e-01", "0.00e+00", "1.00e+00", "5.05e-01")]


def printed(table):
    return [(fmt3(s.real), fmt3(s.imag) if s.imag else "0.00e+00", fmt3(z), fmt3(w))
            for s, z, w, k in zip(table.poles, table.damping, table.frequency, table.kind) if k != "rigid-body"]


def closed_loop(gain):
    p = Plant.paper()
    A = p.A - gain * p.B @ p.C
    return modal_table(np.linalg.eigvals(A), tol=rigid_tolerance(A))


def test_table_2_open_loop_to_every_printed_digit():
    t = closed_loop(0.0)
    assert t.kind[0] == "rigid-body" and t.poles[0] == 0 and np.isnan(t.damping[0])
    assert printed(t) == TABLE_2


@pytest.mark.parametrize("gain", [29.70, 29.72, 29.74])
def test_table_3_with_the_gain_that_reproduces_it(gain):
    t = closed_loop(gain)
    assert t.rigid_body_modes == 1 and printed(t) == TABLE_3


def test_the_stated_gain_30_5_misses_table_3_in_the_third_digit():
    # Documented in docs/paper.md: 30.5 gives -6.42e-02 +/- 4.91e-01i and -5.21e-01.
    assert printed(closed_loop(30.5)) == [("-6.42e-02", "4.91e-01", "1.29e-01", "4.95e-01"),
                                          ("-6.42e-02", "-4.91e-01", "1.29e-01", "4.95e-01"),
                                          ("-5.21e-01", "0.00e+00", "1.00e+00", "5.21e-01")]


def test_unstable_real_pole_gets_damping_minus_one():
    t = modal_table([0.3, -2.0])
    assert t.damping.tolist() == [-1.0, 1.0] and t.kind == ("real", "real")
    assert t.spectral_abscissa == 0.3


def test_damping_and_frequency_match_python_control_damp_values():
    import control

    rng = np.random.default_rng(1)
    A = rng.normal(size=(6, 6))
    sys = control.ss(A, np.ones((6, 1)), np.ones((1, 6)), 0)
    wn, zeta, poles = control.damp(sys, doprint=False)
    t = modal_table(np.linalg.eigvals(A))
    order = np.lexsort((-poles.imag, wn))
    assert np.allclose(t.frequency, wn[order], rtol=1e-12)
    assert np.allclose(t.damping, zeta[order], rtol=1e-12)


def test_discrete_poles_map_through_log_z_over_dt():
    s = np.array([-0.5 + 2j, -0.5 - 2j, -3.0])
    dt = 0.05
    t = modal_table(np.exp(s * dt), dt=dt)
    assert np.allclose(np.sort_complex(t.poles), np.sort_complex(s), rtol=1e-12)
    assert np.isclose(t.damping[0], 0.5 / abs(s[0]), rtol=1e-12)


def test_rows_are_sorted_by_frequency_with_positive_imag_first():
    t = modal_table([-3.0, -0.1 - 1j, -0.1 + 1j, 0.0])
    assert t.kind == ("rigid-body", "oscillatory", "oscillatory", "real")
    assert t.poles[1].imag > 0 > t.poles[2].imag


def test_printed_table_never_disagrees_with_the_data():
    t = closed_loop(30.5)
    for row, data in zip(modal_rows(t), t.rows()):
        if data["kind"] == "rigid-body":
            assert row[1] == "-" and data["damping"] is None
        else:
            assert float(row[1]) == float(fmt3(data["damping"]))
            assert float(row[2]) == float(fmt3(data["frequency"]))
