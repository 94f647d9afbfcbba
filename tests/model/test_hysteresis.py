"""HEM (Eqs. 5–7): the defining properties of the hysteresis operator."""

import numpy as np
import pytest
from scipy import integrate
from scipy.stats import norm

from rtctl.config import default_config
from rtctl.model.hysteresis import HEM


@pytest.fixture(scope="module")
def hem():
    return HEM.from_config(default_config().hysteresis, points=48)


def test_incremental_step_matches_the_vectorized_kernel(hem):
    rng = np.random.default_rng(7)
    state = hem.demagnetized()
    xi_ref = state.xi.copy()
    for H in rng.uniform(-30e3, 30e3, 300):
        M, state = hem.step(state, H)
        xi_ref = hem.reference_step(xi_ref, H)
        assert np.array_equal(state.xi, xi_ref)
        assert state.xi_sum == int(xi_ref.sum())
        assert M == pytest.approx(hem.chi_m * H + hem.MR_A_per_m * xi_ref.mean(), abs=1e-6)


def test_trajectory_equals_repeated_steps(hem):
    H = 13e3 * np.sin(np.linspace(0, 6 * np.pi, 400)) * np.linspace(1, 0.3, 400)
    M_traj, s_traj = hem.trajectory(hem.demagnetized(), H)
    state = hem.demagnetized()
    for k, h in enumerate(H):
        M, state = hem.step(state, h)
        assert M == M_traj[k]
    assert np.array_equal(state.xi, s_traj.xi)


def test_minor_loops_close_return_point_memory(hem):
    _, state = hem.trajectory(hem.demagnetized(), [13e3, -13e3, 2e3])
    for lo, hi in [(-4e3, 8e3), (-9e3, 5e3), (0.0, 11e3)]:
        M_a, a = hem.trajectory(state, [hi])
        M_b, b = hem.trajectory(state, [hi, lo, hi])
        assert np.array_equal(a.xi, b.xi) and M_b[-1] == M_a[-1]
        _, c = hem.trajectory(state, [hi, lo])
        _, d = hem.trajectory(state, [hi, lo, hi, lo])
        assert np.array_equal(c.xi, d.xi)
        assert M_b[1] < M_b[0]                  # the loop is open in between


def test_wiping_out(hem):
    _, state = hem.trajectory(hem.demagnetized(), [13e3, -13e3])
    _, direct = hem.trajectory(state, [10e3])
    _, wiped = hem.trajectory(state, [4e3, -5e3, 7e3, 1e3, 10e3])
    assert np.array_equal(direct.xi, wiped.xi)


def test_branches_are_monotone_and_steeper_than_reversible(hem):
    _, state = hem.trajectory(hem.demagnetized(), [-20e3])
    H = np.linspace(-20e3, 20e3, 801)
    M, _ = hem.trajectory(state, H)
    assert np.all(np.diff(M) >= 0)
    assert np.all(np.diff(M) >= hem.chi_m * np.diff(H) - 1e-9)


def test_major_loop_is_odd_symmetric():
    hem = HEM.from_config(default_config().hysteresis, points=64)
    Hm = 13e3
    _, state = hem.trajectory(hem.demagnetized(), [Hm, -Hm, Hm, -Hm])
    H = np.linspace(-Hm, Hm, 121)
    up, _ = hem.trajectory(state, H)
    _, top = hem.trajectory(state, [Hm])
    down, _ = hem.trajectory(top, H[::-1])
    # M_up(H) = -M_down(-H): both arrays are indexed by the same H order reversed.
    assert np.allclose(up, -down, atol=2 * hem.step_magnetization_A_per_m)


def _loop_branch_closed_form(H, Hm, cfg):
    """M_irr/M_R on the ascending major-loop branch from −Hm, by quadrature of Eq. 7.

    Ascending at H after −Hm: ξ = +1 if H_I ≥ H_c − H; else −1 if H_I ≤ H_m − H_c; the rest
    (never switched) keep the demagnetized orientation sign(H_I).
    """
    b, c, Hbar = cfg.b, cfg.c, cfg.Hc
    sigma, mu = np.sqrt(2) * c, 2 * c * c

    def inner(s):
        Hc = Hbar * np.exp(s)
        up = Hc - H                       # H_I above this switched up
        dn = min(Hm - Hc, up)             # H_I below this switched down
        p_up = norm.sf(up / b)
        p_dn = norm.cdf(dn / b)
        lo, hi = dn, up                   # untouched interval keeps sign(H_I)
        pos = max(norm.cdf(hi / b) - norm.cdf(max(lo, 0.0) / b), 0.0) if hi > 0 else 0.0
        neg = max(norm.cdf(min(hi, 0.0) / b) - norm.cdf(lo / b), 0.0) if lo < 0 else 0.0
        return (p_up - p_dn + pos - neg) * norm.pdf(s, mu, sigma)

    val, _ = integrate.quad(inner, mu - 9 * sigma, mu + 9 * sigma, limit=200)
    return val


def test_loop_amplitude_at_13_kA_per_m_matches_the_density_integral():
    cfg = default_config().hysteresis
    hem = HEM.from_config(cfg, points=256)
    Hm = 13e3
    _, state = hem.trajectory(hem.demagnetized(), [-Hm])
    for H in (-Hm, 0.0, Hm):
        M, _ = hem.trajectory(state, [H])
        irr = (M[0] - hem.chi_m * H) / hem.MR_A_per_m
        assert irr == pytest.approx(_loop_branch_closed_form(H, Hm, cfg), abs=5e-3)
    amp = (hem.trajectory(state, [Hm])[0][0] - hem.trajectory(state, [-Hm])[0][0])
    closed = (2 * hem.chi_m * Hm + hem.MR_A_per_m * (
        _loop_branch_closed_form(Hm, Hm, cfg) - _loop_branch_closed_form(-Hm, Hm, cfg)))
    assert amp == pytest.approx(closed, rel=1e-3)


def test_tangent_susceptibility_is_the_secant_of_the_branch(hem):
    _, state = hem.trajectory(hem.demagnetized(), [-13e3, 2e3])
    chi = hem.tangent_susceptibility(state, +1, probe_A_per_m=500.0)
    M0 = hem.magnetization(state)
    M1, _ = hem.step(state, 2e3 + 500.0)
    assert chi == pytest.approx((M1 - M0) / 500.0)
    assert chi > hem.chi_m
    # right after a reversal only the reversible part responds (no hysteron switches)
    _, top = hem.trajectory(state, [8e3])
    assert hem.tangent_susceptibility(top, -1, 200.0) == pytest.approx(hem.chi_m)


def test_quadrature_is_normalized_and_symmetric():
    hem = HEM.from_config(default_config().hysteresis, points=32)
    assert hem.HI_nodes_A_per_m.sum() == pytest.approx(0.0, abs=1e-6)
    assert hem.magnetization(hem.demagnetized()) == pytest.approx(0.0)
    M_big, _ = hem.step(hem.demagnetized(), 1e6)
    assert M_big == pytest.approx(hem.chi_m * 1e6 + hem.MR_A_per_m, rel=1e-12)
    remanence = hem.magnetization(hem.saturated(+1))
    assert 0 < remanence < hem.MR_A_per_m
    assert hem.magnetization(hem.saturated(-1)) == pytest.approx(-remanence)
