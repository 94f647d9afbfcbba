"""FE rod (Eqs. 9–21, Appendix): static gain, poles, discretizations, quasi-static stroke."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from rtctl.config import default_config
from rtctl.model.actuator import force_law, quasi_static_stroke_m
from rtctl.model.hysteresis import HEM
from rtctl.model.rod import discretize, rod_model
from rtctl.model.transducer import simulate_rod

CFG = default_config()


@pytest.mark.parametrize("n", [1, 2, 4, 8, 16])
def test_static_tip_gain_is_exact(n):
    p = CFG.plant
    gain = rod_model(p, n).static_tip_gain_m_per_N()
    assert gain == pytest.approx(1.0 / (p.YM * p.A / p.L + p.kL), rel=1e-10)


def _dominant_pole(n):
    ev = np.linalg.eigvals(rod_model(CFG.plant, n).A)
    return ev[np.argmin(np.abs(ev))].real


def test_dominant_pole_converges_in_n():
    poles = {n: _dominant_pole(n) for n in (4, 8, 16, 32)}
    assert abs(poles[8] - poles[32]) / abs(poles[32]) < 1e-3
    assert abs(poles[4] - poles[32]) > abs(poles[8] - poles[32])
    p = CFG.plant
    # overdamped estimate: total stiffness over total damping (Kelvin–Voigt dominated)
    estimate = -(p.YM * p.A / p.L + p.kL) / (p.cD * p.A / p.L + p.cL)
    assert poles[32] == pytest.approx(estimate, rel=0.05)
    assert -8.3e3 < poles[32] < -7.9e3


def test_foh_is_exact_for_a_ramped_force():
    model = rod_model(CFG.plant, 4)
    dt = 2e-4
    disc = discretize(model, dt, "foh")
    rng = np.random.default_rng(3)
    x0 = rng.normal(size=model.n_states) * 1e-6
    F0, F1 = 300.0, -800.0

    def rhs(t, x):
        return model.A @ x + model.B_f * (F0 + (F1 - F0) * t / dt)

    sol = solve_ivp(rhs, (0, dt), x0, method="Radau", rtol=1e-11, atol=1e-16)
    x1 = disc.Phi @ x0 + disc.Gamma0 * F0 + disc.Gamma1 * F1
    assert np.allclose(x1, sol.y[:, -1], rtol=1e-6, atol=1e-14)
    zoh = discretize(model, dt, "zoh")
    assert np.allclose(zoh.Phi, expm(model.A * dt))
    assert np.allclose(zoh.Gamma0, disc.Gamma0 + disc.Gamma1)   # same integral of the input


def test_trapezoid_converges_to_the_exponential_at_second_order():
    model = rod_model(CFG.plant, 8)
    t_end = 4e-3
    errors = []
    for steps in (40, 80, 160):
        dt = t_end / steps
        t = np.arange(steps + 1) * dt
        F = 1e3 * np.sin(2 * np.pi * 250 * t)
        exact = simulate_rod(discretize(model, dt, "foh"), F)[1]
        trap = simulate_rod(discretize(model, dt, "trapezoid"), F)[1]
        errors.append(np.max(np.abs(trap - exact)))
    assert errors[0] / errors[1] == pytest.approx(4.0, rel=0.25)
    assert errors[1] / errors[2] == pytest.approx(4.0, rel=0.25)


def test_standard_form_reproduces_the_two_sample_form():
    disc = discretize(rod_model(CFG.plant, 8), 5e-4, "foh")
    Phi, Gam, C, D = disc.standard_form()
    F = np.random.default_rng(0).normal(size=50) * 100
    x, y = simulate_rod(disc, F)
    z = -disc.Gamma1 * F[0]             # z = x − Γ1 F with x_0 = 0
    for k in range(F.size):
        assert C @ z + D * F[k] == pytest.approx(y[k], rel=1e-9, abs=1e-18)
        z = Phi @ z + Gam * F[k]


def test_quasi_static_stroke_is_100_um_peak_to_peak_and_asymmetric():
    hem = HEM.from_config(CFG.hysteresis, points=128)
    Hm = 13e3
    _, state = hem.trajectory(hem.demagnetized(), [Hm, -Hm])
    H = np.concatenate([np.linspace(-Hm, Hm, 200), np.linspace(Hm, -Hm, 200)])
    M, _ = hem.trajectory(state, H)
    stroke = quasi_static_stroke_m(CFG.actuator.M0 + M, CFG.plant, CFG.actuator)
    assert 95e-6 < stroke.max() - stroke.min() < 110e-6
    assert stroke.max() > 2 * -stroke.min()                   # elongation dominates
    bound = quasi_static_stroke_m(0.0, CFG.plant, CFG.actuator)   # M = 0
    assert bound == pytest.approx(-34.4e-6, rel=0.01) and stroke.min() > bound
    # the rod's static gain times the force law gives the same stroke
    law = force_law(CFG.plant, CFG.actuator)
    gain = rod_model(CFG.plant).static_tip_gain_m_per_N()
    assert np.allclose(gain * law.force_N(CFG.actuator.M0 + M), stroke, rtol=1e-9)


def test_linear_law_is_the_tangent_of_the_quadratic_at_M0():
    quad = force_law(CFG.plant, CFG.actuator, "quadratic")
    lin = force_law(CFG.plant, CFG.actuator, "linear")
    M0 = CFG.actuator.M0
    assert quad.force_N(M0) == 0.0 and lin.force_N(M0) == 0.0
    assert quad.dforce_dM(M0) == pytest.approx(lin.dforce_dM(M0))
    M = np.array([1e5, 3e5, 5e5])
    assert np.allclose(quad.magnetization_for_force(quad.force_N(M)), M)
