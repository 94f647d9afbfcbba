"""Riccati solutions against independent computations (python-control, sparse KKT)."""

import control
import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from rtctl.config import default_config
from rtctl.design.linear import design_linear_lq, linear_tracking_schedule
from rtctl.design.riccati import LQTracker
from rtctl.model.actuator import linear_field_gain_N_per_A_per_m
from rtctl.model.rod import discretize, rod_model

CFG = default_config()


@pytest.fixture(scope="module")
def disc():
    return discretize(rod_model(CFG.plant, 4), CFG.dt_s, "foh")


def test_dare_matches_python_control_dlqr(disc):
    g = linear_field_gain_N_per_A_per_m(CFG.actuator, CFG.plant, CFG.hysteresis)
    lq = design_linear_lq(disc, g, 1e12, 1e-10)
    Qt = lq.q * np.outer(lq.C, lq.C)
    Rt = lq.rho + lq.q * lq.D_u ** 2
    N = (lq.q * lq.C * lq.D_u)[:, None]
    K, S, _ = control.dlqr(lq.Phi, lq.B[:, None], Qt, Rt, N)
    assert np.allclose(K.ravel(), lq.K, rtol=1e-6)
    assert np.allclose(S, lq.Pi, rtol=1e-6, atol=1e-6 * np.abs(S).max())
    eig = np.linalg.eigvals(lq.Phi - np.outer(lq.B, lq.K))
    assert np.all(np.abs(eig) < 1)


def _kkt_solve(Phi, Gamma, C, D, g, c, q, rho, r):
    """Independent solve: the LQ subproblem's full KKT system, assembled and sparse-solved."""
    n, T = Phi.shape[0], g.size - 1
    nv = T * (n + 1)                    # [z_1, u_1, ..., z_T, u_T]
    iz = lambda k: (k - 1) * (n + 1)    # noqa: E731
    H = sp.lil_matrix((nv, nv))
    h = np.zeros(nv)
    E = sp.lil_matrix((T * n, nv))
    d = np.zeros(T * n)
    for k in range(1, T + 1):
        row = np.concatenate([C, [D * g[k]]])
        blk = slice(iz(k), iz(k) + n + 1)
        H[blk, blk] = q[k] * np.outer(row, row) + np.diag([0.0] * n + [rho])
        h[blk] = q[k] * (r[k] - D * c[k]) * row
        E[(k - 1) * n:k * n, iz(k):iz(k) + n] = np.eye(n)
        if k >= 2:
            E[(k - 1) * n:k * n, iz(k - 1):iz(k - 1) + n] = -Phi
            E[(k - 1) * n:k * n, iz(k - 1) + n] = (-Gamma * g[k - 1])[:, None]
        d[(k - 1) * n:k * n] = Gamma * c[k - 1]
    K = sp.bmat([[H, E.T], [E, None]]).tocsc()
    sol = spsolve(K, np.concatenate([h, d]))
    u = np.zeros(T + 1)
    u[1:] = sol[n:nv:n + 1]
    return u


def test_riccati_sweeps_equal_the_kkt_solution(disc):
    Phi, Gam, C, D = disc.standard_form()
    rng = np.random.default_rng(11)
    T = 60
    g = 0.4 + rng.uniform(0, 0.6, T + 1)
    c = rng.normal(0, 50, T + 1)
    r = 50e-6 * (1 - np.cos(np.linspace(0, 4 * np.pi, T + 1)))
    q = np.full(T + 1, 1e12 * disc.dt_s)
    q[-1] += 1e6
    rho = 1e-10 * disc.dt_s
    lq = LQTracker(Phi, Gam, C, D, q, rho)
    u = lq.solve(lq.factor(g), c, r)
    u_kkt = _kkt_solve(Phi, Gam, C, D, g, c, q, rho, r)
    assert np.allclose(u, u_kkt, rtol=1e-7, atol=1e-6 * np.abs(u_kkt).max())


def test_steady_state_tracker_equals_finite_horizon_in_the_interior(disc):
    g = linear_field_gain_N_per_A_per_m(CFG.actuator, CFG.plant, CFG.hysteresis)
    lq = design_linear_lq(disc, g, 1e12, 1e-10)
    T = 400
    t = np.arange(T + 1) * disc.dt_s
    r = 50e-6 * (1 - np.cos(2 * np.pi * 100 * t)) * np.minimum(1, t / 0.02)
    u_ss, y_ss = linear_tracking_schedule(lq, r, lq.terminal_weight)
    Phi, Gam, C, D = disc.standard_form()
    q = np.full(T + 1, lq.q)
    q[-1] += lq.terminal_weight
    fh = LQTracker(Phi, Gam, C, D, q, lq.rho)
    u_fh = fh.solve(fh.factor(np.full(T + 1, g)), np.zeros(T + 1), r)
    interior = slice(1, T - 10)
    assert np.allclose(u_ss[interior], u_fh[interior], rtol=0, atol=1e-6 * np.abs(u_fh).max())
    assert np.max(np.abs(y_ss[interior] - r[interior])) < 0.05e-6   # linear model tracks
