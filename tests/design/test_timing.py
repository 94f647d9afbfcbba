"""The timing-true perturbation model: the exact sub-sample discretization (T1) against a stiff
ODE solver, the estimator's delayed measurement equation against the continuous rod driven by
the delayed command ramp, the split of a delay into samples and fraction, and the schedule's
timing series."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rtctl.config import load_config
from rtctl.design.lqg import design_lqg, timing_model
from rtctl.design.timing import nominal_states, sample_map, timing, whole_sample_map
from rtctl.model.rod import discretize, rod_model

CFG = load_config(None, ["plant.elements=4"])
ROD = rod_model(CFG.plant)
DT = CFG.dt_s
DISC = discretize(ROD, DT, "foh")
#: The solver's tolerance relative to the motion: its error, not the method's, bounds the match.
ODE_RTOL = 1e-10


def delayed_ramp(c: np.ndarray, tau_s: float):
    """F(t): the command ramp through (k Δt, c_k) (c_k = 0 for k < 0 and k ≥ len) shifted by
    τ."""
    def get(i: int) -> float:
        return float(c[i]) if 0 <= i < c.size else 0.0

    def force(t: float) -> float:
        q = (t - tau_s) / DT
        k = int(np.floor(q))
        w = q - k
        return (1.0 - w) * get(k) + w * get(k + 1)
    return force


def integrate(force, t_end: float, t_eval: np.ndarray, x0=None) -> np.ndarray:
    """The continuous rod ẋ = A x + B F(t) from x0 (rest) at 0, at t_eval ((len, n))."""
    A, B = ROD.A, ROD.B_f
    n = A.shape[0]
    sol = solve_ivp(lambda t, x: A @ x + B * force(t), (0.0, t_end),
                    np.zeros(n) if x0 is None else x0, method="Radau", dense_output=True,
                    rtol=ODE_RTOL, atol=1e-22, max_step=DT / 50.0, first_step=DT / 1e4)
    assert sol.success, sol.message
    return sol.sol(np.asarray(t_eval, dtype=float)).T


def test_a_whole_sample_without_fraction_is_the_designs_own_step():
    Phi, M = sample_map(ROD, DT, 0.0, DT, "foh")
    Phi_d, M_d = whole_sample_map(DISC)
    scale = np.abs(M_d).max()
    assert np.abs(Phi - Phi_d).max() <= 1e-12 and np.abs(M - M_d).max() <= 1e-12 * scale


@pytest.mark.parametrize("f, s_frac", [(0.37, 1.0), (0.37, 0.2), (0.37, 0.8), (0.0, 0.45),
                                       (0.9, 0.95)])
def test_sub_sample_map_matches_the_ode_with_the_kinked_force(f, s_frac):
    rng = np.random.default_rng(7)
    a, b, c = rng.uniform(-5.0, 5.0, 3)
    x0 = rng.normal(size=ROD.A.shape[0]) * 1e-7
    s = s_frac * DT

    def force(t: float) -> float:        # (T1)'s force in the sample, written out apart
        if f > 0.0 and t <= f * DT:
            return (f * a + (1.0 - f) * b) + (b - (f * a + (1.0 - f) * b)) * t / (f * DT)
        return b + (c - b) * (t - f * DT) / DT

    want = integrate(force, s, np.array([s]), x0)[0]
    Phi_s, M = sample_map(ROD, DT, f, s, "foh")
    got = Phi_s @ x0 + M @ np.array([a, b, c])
    assert np.abs(got - want).max() <= 1e-7 * np.abs(want).max()


@pytest.mark.parametrize("tau_c, tau_s", [(0.0, 0.0), (0.0, 1.3 * DT), (1.37 * DT, 0.0),
                                          (0.37 * DT, 0.3 * DT), (2.0 * DT, 1.0 * DT)])
def test_the_estimators_measurement_is_the_delayed_tip_of_the_delayed_ramp(tau_c, tau_s):
    """Commands c_1..c_K through the model e' = F e + B c_{k+1}, y_k = H e_k, against the
    continuous rod forced by the ramp through (t_k, c_k) delayed by τ_c, read at t_k − τ_s."""
    tm = timing(tau_c, tau_s, DT)
    F, B, H, _, _ = timing_model(DISC, tm, ROD, disturbance=False)
    rng = np.random.default_rng(3)
    K = 14
    c = np.concatenate([[0.0], rng.uniform(-3.0, 3.0, K)])      # c_0 = 0: at rest before
    e = np.zeros(F.shape[0])
    y_model = []
    for k in range(K):
        y_model.append(float((H @ e)[0]))
        e = F @ e + B[:, 0] * c[k + 1]
    t_read = np.arange(K) * DT - tau_s
    t_eval = np.clip(t_read, 0.0, None)
    x = integrate(delayed_ramp(c, tau_c), K * DT, t_eval)
    y_true = np.where(t_read < 0.0, 0.0, x @ ROD.C)
    assert np.abs(np.array(y_model) - y_true).max() <= 1e-7 * np.abs(y_true).max()


def test_delays_split_into_whole_samples_and_a_fraction():
    tm = timing(1.5e-4, 1.5e-4, 5e-4)
    assert (tm.n_c, tm.command_slots, tm.sensor_slots) == (0, 2, 1)
    assert tm.f_c == pytest.approx(0.3) and tm.s_out_s == pytest.approx(3.5e-4)
    assert tm.sensor_delay_s == pytest.approx(1.5e-4)
    whole = timing(5e-4, 1e-3, 5e-4)
    assert (whole.n_c, whole.f_c, whole.command_slots) == (1, 0.0, 2)
    assert (whole.sensor_slots, whole.s_out_s) == (2, 0.0)
    none = timing(0.0, 0.0, 5e-4)
    assert (none.command_slots, none.sensor_slots) == (1, 0)


def test_nominal_states_between_samples_follow_the_rod():
    rng = np.random.default_rng(5)
    F = rng.uniform(-2.0, 2.0, 12)
    F[0] = 0.0
    x = np.zeros((F.size, ROD.A.shape[0]))
    for k in range(F.size - 1):
        x[k + 1] = DISC.Phi @ x[k] + DISC.Gamma0 * F[k] + DISC.Gamma1 * F[k + 1]
    age = 1.3 * DT
    got = nominal_states(ROD, DISC, x, F, age)
    t_read = np.arange(F.size) * DT - age
    want = integrate(delayed_ramp(F, 0.0), F.size * DT, np.clip(t_read, 0.0, None))
    want[t_read < 0.0] = 0.0
    assert np.abs(got - want)[:, ROD.elements - 1].max() <= 1e-7 * np.abs(want).max()


def test_the_regulator_acts_on_the_present_and_the_gains_are_finite_for_any_fraction():
    for tau_c, tau_s in ((0.0, 0.0), (0.3 * DT, 0.0), (0.0, 0.7 * DT), (1.4 * DT, 2.3 * DT)):
        d = CFG.design.__class__(**{**CFG.design.__dict__, "delay_s": tau_c,
                                    "sensor_delay_s": tau_s})
        g = design_lqg(DISC, 1e-3, d, CFG.plant.elements, ROD)
        n = DISC.Phi.shape[0]
        assert g.K_fb.shape == (n + g.timing.command_slots,)
        assert np.all(np.isfinite(g.kf_K)) and np.all(np.isfinite(g.K_fb))
        # the estimator is stable: the a-priori error dynamics F (I − K H)
        Acl = g.kf_F @ (np.eye(g.kf_F.shape[0]) - g.kf_K @ g.kf_H)
        assert np.max(np.abs(np.linalg.eigvals(Acl))) < 1.0
