"""The loop model T(z) of the learner: one closed-loop state-space system, finite on the whole
unit circle (z = 1 included, where the controller's integrator has its pole), equal to the
transfer quotient γ P / (1 − γ z⁻¹ P K) wherever that quotient is defined (P with the command
delay, fractional ones included, from the sub-sample discretization), and refused
(LearningError) when the loop it describes is not stable."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from rtctl.config import config_from_dict, load_config
from rtctl.design.pipeline import design_schedule
from rtctl.design.timing import sample_map, timing
from rtctl.learning import (
    LearningError,
    check_stability,
    controller_state_space,
    design_angle_learning,
    design_learning,
    learner_from_config,
    loop_response,
    rod_dc_gain_m_per_N,
)
from rtctl.learning.stability import LoopModel, model_response
from rtctl.model.rod import rod_model

BASE = ["reference.duration_s=0.3", "reference.ramp_s=0.03"]
#: Round-off of a (≈ 40 × 40) solve relative to the rod's DC gain, with room for its condition.
RTOL = 1e-8


@pytest.fixture(scope="module", params=[(0.0, "angle"), (5e-4, "angle"), (7e-4, "angle"),
                                        (7e-4, "time")],
                ids=["no-delay", "delay-1", "delay-1.4", "delay-1.4-time"])
def sched(request):
    """Linear schedules (the learner reads only the model and the gains from them), without
    and with a known command delay of one and of 1.4 samples (0.5 and 0.7 ms at 2 kHz):
    orbit schedules (the default reference.sync = "angle"), and one time schedule (the
    per-lobe time learner's, its controller at time index j)."""
    delay_s, sync = request.param
    return design_schedule(load_config(None, BASE + [f"design.delay_s={delay_s}",
                                                     f'reference.sync="{sync}"']), "linear")


def quotient(sched, z: complex, gamma: float, j: int) -> complex:
    """T = γ P / (1 − γ z⁻¹ P K) from P and K evaluated apart (off z = 1). P(z) from the
    sub-sample map of the continuous rod: with τ_c = (n + f) Δt, x_{j+1} = Φ x_j + M_a c_{j−n−1}
    + M_b c_{j−n} + M_c c_{j−n+1}, so P = C (zI − Φ)⁻¹ (M_a z^{−n−1} + M_b z^{−n} + M_c z^{1−n})
    (without delay the design's C (zI − Φ)⁻¹ (Γ0 + Φ Γ1) + C Γ1)."""
    cfg = config_from_dict(tomllib.loads(sched.meta["config_toml"]))
    tm = timing(cfg.design.delay_s, 0.0, cfg.dt_s)
    Phi, M = sample_map(rod_model(cfg.plant), cfg.dt_s, tm.f_c, cfg.dt_s, "foh")
    n = tm.n_c
    rhs = M[:, 0] * z ** (-n - 1) + M[:, 1] * z ** (-n) + M[:, 2] * z ** (1 - n)
    P = np.asarray(sched.C) @ np.linalg.solve(z * np.eye(Phi.shape[0]) - Phi, rhs)
    Ac, Bc, Cc, Dc = controller_state_space(sched, feedback=True, j=j)
    K = Cc @ np.linalg.solve(z * np.eye(Ac.shape[0]) - Ac, Bc) + Dc
    return gamma * P / (1.0 - gamma / z * P * K)


def test_controller_has_its_integrator_pole_on_the_unit_circle(sched):
    Ac = controller_state_space(sched, feedback=True, j=60)[0]
    assert np.min(np.abs(np.linalg.eigvals(Ac) - 1.0)) < 1e-9     # why z = 1 needs care


@pytest.mark.parametrize("gamma", [0.7, 1.0, 1.3])
def test_state_space_equals_the_quotient_off_dc(sched, gamma):
    w = np.linspace(0.05, np.pi, 23)
    z = np.exp(1j * w)
    T = loop_response(sched, z, gamma, feedback=True, j=60)
    expected = np.array([quotient(sched, zz, gamma, 60) for zz in z])
    np.testing.assert_allclose(T, expected, rtol=RTOL, atol=RTOL * rod_dc_gain_m_per_N(sched))


@pytest.mark.parametrize("gamma", [0.7, 1.0, 1.3])
def test_dc_is_zero_under_integral_action_and_the_rod_gain_without(sched, gamma):
    g_dc = rod_dc_gain_m_per_N(sched)
    closed = loop_response(sched, np.array([1.0]), gamma, feedback=True, j=60)
    assert np.all(np.isfinite(closed)) and abs(closed[0]) <= RTOL * g_dc
    open_ = loop_response(sched, np.array([1.0]), gamma, feedback=False)
    assert open_[0] == pytest.approx(gamma * g_dc, rel=RTOL)


def test_a_controller_pole_exactly_at_one_is_evaluated_at_one():
    """Regression: the quotient form solved (I − A_c) at z = 1, singular when A_c has the
    integrator's eigenvalue exactly (1.0 in floating point). Scalar loop: rod b/(z − a),
    integral controller ê' = ê + y, δF = −k (ê + y): T(1) = 0, and the quotient elsewhere."""
    a, b, k = 0.2, 0.8, 0.3
    model = LoopModel(Phi=np.array([[a]]), Gamma=np.array([b]), C=np.array([1.0]), D=0.0,
                      delay_samples=0, controller=(np.array([[1.0]]), np.array([1.0]),
                                                   np.array([-k]), -k))
    z = np.exp(1j * np.linspace(0.0, np.pi, 9))
    T = model_response(model, z)
    zz = z[1:]
    P = b / (zz - a)
    K = -k * zz / (zz - 1.0)                          # C_c (z − 1)⁻¹ B_c + D_c
    assert T[0] == pytest.approx(0.0, abs=1e-15)
    np.testing.assert_allclose(T[1:], P / (1.0 - P * K / zz), rtol=1e-12)


def test_an_unstable_loop_is_refused_not_inverted(sched):
    with pytest.raises(LearningError, match=r"stable loop .* pole at \|z\|"):
        loop_response(sched, np.exp(1j * np.linspace(0, np.pi, 5)), 20.0, feedback=True, j=60)
    # the layout's learner: per revolution on an orbit schedule, per lobe on a time one
    orbit = sched.layout == "orbit"
    cfg = load_config(None, BASE + [f'reference.sync="{"angle" if orbit else "time"}"'])
    design = design_angle_learning(cfg, sched) if orbit else design_learning(cfg, sched)
    with pytest.raises(LearningError, match=r"plant gain -?[0-9.]+ × the model.s has") as exc:
        check_stability(design, sched, model_uncertainty=9.5)       # γ from −8.5 to 10.5
    assert exc.value.exit_code == 78


@pytest.mark.parametrize("sync", ["angle", "time"])     # the default; the crash's layout
def test_default_machining_at_0_6_s_designs_and_passes_the_check(sync):
    """Regression of the reported crash (LinAlgError at 0.6 s, found on a time schedule): the
    schedule's controller has its integrator eigenvalue at exactly 1.0 there on the machine
    it was found on."""
    cfg = load_config(None, ["reference.duration_s=0.6", "learning.enabled=true",
                             f'reference.sync="{sync}"'])
    sched = design_schedule(cfg, "linear")
    lr = learner_from_config(cfg, sched)
    assert np.all(np.isfinite(lr.design.learn)) and abs(lr.design.learn[0]) < 1e-3 * abs(
        lr.design.learn[1])
