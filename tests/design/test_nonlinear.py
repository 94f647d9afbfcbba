"""Nonlinear optimal schedule (Eqs. 37–46) and the perturbation LQG (Eqs. 47–57)."""

import control
import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.design.lqg import design_lqg, force_units
from rtctl.design.nonlinear import DesignError, NonlinearTracker, Weights
from rtctl.design.pipeline import design_schedule
from rtctl.design.reference import reference_m, time_grid_s
from rtctl.model.actuator import linear_field_gain_N_per_A_per_m
from rtctl.model.transducer import SampledTransducer

CFG = load_config(sets=["reference.duration_s=0.15", "reference.ramp_s=0.03"])


@pytest.fixture(scope="module")
def problem():
    t = time_grid_s(CFG.reference, CFG.dt_s)
    r = reference_m(CFG.reference, t)
    model = SampledTransducer.from_config(CFG)
    return model, NonlinearTracker(model, Weights(1e12, 1e-10, 1e6)), r


def test_converges_on_the_quadratic_hysteretic_model(problem):
    model, tracker, r = problem
    sol = tracker.solve(r, tolerance=1e-6, max_iterations=50)
    e = sol.response.y_m - r
    assert sol.report.converged and sol.report.iterations < 30
    assert sol.report.factorizations <= sol.report.iterations
    assert np.sqrt(np.mean(e * e)) < 5e-9
    assert np.max(np.abs(e)) < 30e-9
    # Converged to the tolerance, or stalled at the quadrature's resolution (a few hysteron
    # flips: from the paper's remanent state the solution sits on switching thresholds).
    hem = model.hem
    assert sol.report.residual <= max(1e-6, 4.0 * hem.step_magnetization_A_per_m / hem.chi_m
                                      / 2e4)


def test_the_papers_constant_jacobian_iteration_does_not_converge(problem):
    """Remark 1's constant ∂B/∂u (Eq. 30's gain) stalls on the quadratic coupling."""
    model, tracker, r = problem
    g = np.full(r.size, linear_field_gain_N_per_A_per_m(CFG.actuator, CFG.plant,
                                                         CFG.hysteresis))
    u, lu = np.zeros(r.size), None
    for _ in range(15):
        resp = model.respond(u)
        u, lu = tracker.solve_lq(g, resp.force_N - g * u, r, lu)
    e = model.respond(u).y_m - r
    assert np.sqrt(np.mean(e * e)) > 10e-6


def test_non_convergence_is_a_clear_error(problem):
    model, tracker, r = problem
    with pytest.raises(DesignError, match="did not converge.*max_iterations"):
        tracker.solve(r, tolerance=1e-14, max_iterations=2)


def test_a_stall_says_so_and_names_the_tolerance_that_accepts_it(problem, monkeypatch):
    """A solve where no step lowers the cost any more (forced here: every backtracking after
    the third accepted step fails, as at a staircase of hysteron flips) is not an iteration
    limit: the error says it stalled and which design.tolerance accepts its last step, and
    with that tolerance the same solve converges."""
    import re

    model, tracker, r = problem
    real = tracker._backtrack
    calls = {"n": 0}

    def stalls_after_three(*args, **kw):
        calls["n"] += 1
        return real(*args, **kw) if calls["n"] <= 3 else (None, None, args[2], 0.0)

    monkeypatch.setattr(tracker, "_backtrack", stalls_after_three)
    with pytest.raises(DesignError, match="stalled.*more iterations do not help") as err:
        tracker.solve(r, tolerance=1e-14, max_iterations=50)
    suggested = float(re.search(r"design\.tolerance = ([0-9.e+-]+) accepts", str(err.value))[1])
    assert 1e-14 < suggested < 1.0
    calls["n"] = 0
    sol = tracker.solve(r, tolerance=suggested, max_iterations=50)
    assert sol.report.converged and sol.report.iterations <= 3


def test_linear_design_on_the_nonlinear_model_is_far_off():
    lin = design_schedule(CFG, "linear")
    nl = design_schedule(CFG, "nonlinear")
    assert lin.meta["design_rms_error_m"] > 10e-6
    assert nl.meta["design_rms_error_m"] * 1000 < lin.meta["design_rms_error_m"]


def test_lqg_gains_match_python_control_and_are_stable():
    sched = design_schedule(CFG)
    F, H = sched.kf_F, sched.kf_H
    L = sched.kf_K
    L_ctrl, P_ctrl, _ = control.dlqe(F, np.eye(F.shape[0]), H, sched.kf_Q, sched.kf_R)
    # python-control returns the predictor-form gain A·K and the a-priori covariance
    assert np.allclose((F @ L).ravel(), np.asarray(L_ctrl).ravel(), rtol=1e-5,
                       atol=1e-8 * np.abs(F @ L).max())
    # The covariance in force units (`force_units`): python-control's Schur solution solves
    # the Riccati equation only to ~1e-5 of max|P| here (it depends on the BLAS kernel), the
    # doubling solution to round-off; they agree to within 10× the reference's own residual.
    t = force_units(SampledTransducer.from_config(CFG).disc, F.shape[0])

    def scaled_residual(P):
        S = float((H @ P @ H.T + sched.kf_R)[0, 0])
        r = F @ P @ F.T - np.outer(F @ P @ H[0], H[0] @ P @ F.T) / S + sched.kf_Q - P
        return np.abs(r / np.outer(t, t)).max()

    P_ref = np.asarray(P_ctrl)
    size = np.abs(sched.kf_P / np.outer(t, t)).max()
    assert scaled_residual(sched.kf_P) <= 100 * F.shape[0] * np.finfo(float).eps * size
    diff = np.abs((sched.kf_P - P_ref) / np.outer(t, t)).max()
    assert diff <= 10 * scaled_residual(P_ref) + 100 * F.shape[0] * np.finfo(float).eps * size
    est = np.linalg.eigvals((np.eye(F.shape[0]) - L @ H) @ F)
    assert np.all(np.abs(est) < 1)
    n = sched.Phi.shape[0]
    As = F[: n + 1, : n + 1]
    Bs = sched.kf_B[: n + 1]
    reg = np.linalg.eigvals(As - Bs @ sched.K_fb[None, :])
    assert np.all(np.abs(reg) < 1)


def test_disturbance_state_can_be_switched_off():
    cfg = load_config(sets=["reference.duration_s=0.15", "reference.ramp_s=0.03",
                            "design.disturbance_state=false"])
    model = SampledTransducer.from_config(cfg)
    g = design_lqg(model.disc, 0.5, cfg.design, cfg.plant.elements)
    assert g.kf_F.shape[0] == 2 * cfg.plant.elements + 1
