"""SweepHEM: a whole run of fields at once equals the one-by-one HEM."""

from __future__ import annotations

import numpy as np
import pytest

from plant_sim.hem_sweep import SweepHEM, _monotone_runs


@pytest.mark.parametrize("points, chunk", [(16, 1), (64, 16), (64, 7), (128, 16)])
def test_sweep_equals_stepwise_trajectory(points, chunk):
    hem = SweepHEM(15.0, 3.7e4, 3.3e3, 0.65, 1.5e4, points)
    rng = np.random.default_rng(points + chunk)
    H = np.cumsum(rng.normal(0.0, 900.0, 3000))
    H[500:520] = H[499]                    # flat stretch: zero increments
    M_ref, end_ref = hem.trajectory(hem.demagnetized(), H)
    state, got = hem.demagnetized(), []
    for k in range(0, H.size, chunk):
        sums, state = hem.sweep(state, H[k:k + chunk])
        got.append(hem.chi_m * H[k:k + chunk] + hem.MR_A_per_m * sums / hem.n_hysterons)
    np.testing.assert_array_equal(np.concatenate(got), M_ref)
    assert np.array_equal(state.xi, end_ref.xi) and state.xi_sum == end_ref.xi_sum
    assert state.H_A_per_m == end_ref.H_A_per_m


def test_sweep_is_pure_and_monotone_promise_agrees():
    hem = SweepHEM(15.0, 3.7e4, 3.3e3, 0.65, 1.5e4, 64)
    st = hem.demagnetized()
    xi_before = st.xi.copy()
    up = np.linspace(0.0, 9000.0, 16)
    a, sa = hem.sweep(st, up)
    b, sb = hem.sweep(st, up, monotone=True)
    assert np.array_equal(st.xi, xi_before)
    assert np.array_equal(a, b) and np.array_equal(sa.xi, sb.xi)
    down = np.linspace(9000.0, -9000.0, 16)
    c, sc = hem.sweep(sa, down)
    d, sd = hem.sweep(sa, down, monotone=True)
    assert np.array_equal(c, d) and sc.xi_sum == sd.xi_sum


def test_monotone_runs_split():
    assert _monotone_runs(0.0, [1.0, 2.0, 2.0, 1.0, 0.5, 3.0]) == (
        (0, 3, 1), (3, 5, -1), (5, 6, 1))
    assert _monotone_runs(0.0, [0.0, 0.0]) == ((0, 2, 1),)
