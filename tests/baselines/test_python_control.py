"""The python-control baseline: same gains and conventions as rtctl's, usable by the loop."""

import sys

import numpy as np
import pytest

from rtctl.baselines.python_control import (
    BASELINE_NAME,
    BaselineError,
    estimator_model,
    python_control_gains,
)
from rtctl.config import load_config
from rtctl.design.lqg import force_units
from rtctl.design.pipeline import design_schedule
from rtctl.design.schedule import load_schedule, save_schedule
from rtctl.model.transducer import SampledTransducer
from rtctl.sim.run import simulate

control = pytest.importorskip("control")

SHORT = ["reference.duration_s=0.1", "reference.ramp_s=0.02"]
GAINS = ("K_fb", "kf_F", "kf_B", "kf_H", "kf_Q", "kf_R", "kf_K", "kf_P")


@pytest.mark.parametrize("extra", [[], ["design.delay_s=0.001"],
                                   ["design.delay_s=0.0007", "design.sensor_delay_s=0.00015"],
                                   ["design.disturbance_state=false"],
                                   ['reference.sync="time"']])    # the time layout too
def test_gains_match_rtctl_in_shape_meaning_and_value(extra):
    cfg = load_config(sets=SHORT + extra)
    own = design_schedule(cfg, "linear")
    pc = python_control_gains(own, cfg.design)
    for name in GAINS:
        assert pc.arrays[name].shape == own.arrays[name].shape, name
        if name in ("kf_K", "kf_P"):
            continue                     # below: within python-control's own accuracy
        np.testing.assert_allclose(pc.arrays[name], own.arrays[name], rtol=1e-8,
                                   atol=1e-12 * np.max(np.abs(own.arrays[name])), err_msg=name)
    _assert_same_kalman_solution(own, pc)
    # everything but the gains is the schedule's own (u* of a time schedule, the orbit's
    # tables of the default angle-synchronous one)
    assert set(pc.arrays) == set(own.arrays)
    for name in set(own.arrays) - set(GAINS):
        assert np.array_equal(pc.arrays[name], own.arrays[name]), name
    if own.layout == "time":
        assert np.array_equal(pc.u_star_A_per_m, own.u_star_A_per_m)
    assert pc.meta["kind"] == "linear" and pc.meta["baseline"]["name"] == BASELINE_NAME
    assert pc.meta["baseline"]["source_content_hash"] == own.content_hash
    assert pc.content_hash != own.content_hash


def _assert_same_kalman_solution(own, pc):
    """Both covariances solve the filter's Riccati equation; python-control's Schur solution
    does so only to ~1e-5 of max|P| on this stiff model (and moves with the BLAS kernel),
    rtctl's doubling solution to round-off: they must agree within 10× the reference's own
    residual, measured in force units (`force_units`) where the states are commensurate."""
    F, H, Q, R = own.kf_F, own.kf_H, own.kf_Q, float(own.kf_R[0, 0])
    t = force_units(SampledTransducer.from_config(load_config(sets=SHORT)).disc, F.shape[0])
    scale = np.outer(t, t)

    def residual(P):
        S = float((H @ P @ H.T)[0, 0]) + R
        r = F @ P @ F.T - np.outer(F @ P @ H[0], H[0] @ P @ F.T) / S + Q - P
        return np.abs(r / scale).max()

    size = np.abs(own.kf_P / scale).max()
    floor = 100 * F.shape[0] * np.finfo(float).eps * size
    assert residual(own.kf_P) <= floor
    assert np.abs((own.kf_P - pc.kf_P) / scale).max() <= 10 * residual(pc.kf_P) + floor
    for s in (own, pc):              # each gain is the filter form of its own covariance
        S = float((H @ s.kf_P @ H.T)[0, 0]) + R
        np.testing.assert_allclose(s.kf_K, s.kf_P @ H.T / S, rtol=1e-10,
                                   atol=1e-14 * np.abs(s.kf_K).max())


def test_kalman_gain_is_the_filter_form_of_dlqe_predictor_gain():
    cfg = load_config(sets=SHORT)
    pc = python_control_gains(design_schedule(cfg, "linear"), cfg.design)
    F, _, H, Qn, Rn = estimator_model(pc, cfg.design)
    L, P, _ = control.dlqe(F, np.eye(F.shape[0]), H, Qn, Rn)
    K = pc.kf_K
    np.testing.assert_allclose(K, pc.kf_P @ H.T / float((H @ pc.kf_P @ H.T + Rn)[0, 0]),
                               rtol=1e-12)
    np.testing.assert_allclose(F @ K, L, rtol=1e-6, atol=1e-9 * np.max(np.abs(L)))
    assert not np.allclose(K, L)            # the predictor gain would be the wrong one


def test_baseline_schedule_round_trips_through_the_file_format(tmp_path):
    cfg = load_config(sets=SHORT)
    pc = python_control_gains(design_schedule(cfg, "linear"), cfg.design)
    digest = save_schedule(pc, tmp_path / "pc.schedule")
    back = load_schedule(tmp_path / "pc.schedule")         # validates shapes and hash
    assert digest == pc.content_hash == back.content_hash
    assert back.meta["baseline"]["name"] == BASELINE_NAME


def test_missing_python_control_is_a_clear_error(monkeypatch):
    cfg = load_config(sets=SHORT)
    sched = design_schedule(cfg, "linear")
    monkeypatch.setitem(sys.modules, "control", None)
    with pytest.raises(BaselineError, match="pip install"):
        python_control_gains(sched, cfg.design)


def test_loop_runs_the_baseline_and_matches_rtctls_own_linear_lqg(tmp_path):
    cfg = load_config(sets=SHORT)
    pc = python_control_gains(design_schedule(cfg, "linear"), cfg.design)
    a = simulate(cfg, "linear-lqg", tmp_path, schedule=pc, label="pc")
    b = simulate(cfg, "linear-lqg", tmp_path)
    assert a["schedule_hash"] == pc.content_hash != b["schedule_hash"]
    assert a["truth_rms_error_m"] == pytest.approx(b["truth_rms_error_m"], rel=1e-6)
    assert a["truth_rms_error_m"] > 1e-6     # the linear design misses the quadratic coupling
