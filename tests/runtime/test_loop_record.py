"""What the loop writes into each cycle record (the hot path packs it with one struct call)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.recording.record import FLAG_SENSOR_FRESH, LoopState
from rtctl.runtime.safety import Request
from tests.reliability.lockstep import Lockstep


def test_record_fields_follow_the_control_law_and_the_posterior_estimate():
    # sync = "time" pinned: the record is checked against the time schedule's r_j, u*_{j+1}
    # and the controller's x*_j lists, indexed by the schedule index j
    cfg = load_config(sets=["reference.duration_s=0.03", "reference.ramp_s=0.01",
                            "reference.sync=time",
                            "plant_sim.sensor_noise_m=2e-8", "plant_sim.seed=5"])
    sched = design_schedule(cfg)
    ls = Lockstep(cfg, sched)
    ctrl = ls.loop.ctrl
    checked = 0
    try:
        ls.run_until(0.005)
        ls.request(Request.START)
        for _ in range(40):
            ls.step()
            rec = ls.sink.records[-1]
            if rec["state"] != LoopState.RUNNING:
                assert math.isnan(rec["est_position_m"]) or rec["schedule_index"] >= 0
                continue
            j = int(rec["schedule_index"])
            # the estimate is the posterior at t_j (filterpy keeps it in x_post), at x*_j
            post = ctrl.tip_sel @ ctrl.kf.x_post[:, 0]
            assert rec["est_position_m"] == pytest.approx(ctrl.tip_pos_star[j] + post[0],
                                                          rel=1e-12, abs=1e-18)
            assert rec["est_velocity_m_per_s"] == pytest.approx(ctrl.tip_vel_star[j] + post[1],
                                                                rel=1e-12, abs=1e-15)
            assert rec["innovation_m"] == ctrl.kf.y[0, 0]
            assert rec["position_ref_m"] == sched.r_m[j]
            assert rec["u_star_A_per_m"] == sched.u_star_A_per_m[j + 1]
            assert math.isclose(rec["field_A_per_m"], rec["current_cmd_A"]
                                * cfg.actuator.turns_per_m, rel_tol=1e-15)
            assert math.isclose(rec["u_star_A_per_m"] + rec["du_A_per_m"],
                                rec["field_A_per_m"], rel_tol=1e-12, abs_tol=1e-9)
            assert rec["flags"] & FLAG_SENSOR_FRESH
            assert rec["compute_ns"] > 0 and rec["cycle"] == ls.k - 1
            assert np.all(rec["rejected"] == 0)
            checked += 1
    finally:
        ls.close()
    assert checked >= 30


def test_one_product_gives_the_regulator_on_the_total_force():
    """k_F·ê equals the regulator written out (Eq. 50, force coordinates): s = ê[:n_reg]
    with d added to δF and the commands in flight, δF = −K_fb·s − d; with a known delay."""
    from rtctl.runtime.controller import LQGController

    rng = np.random.default_rng(11)
    for sets in ([], ["design.delay_s=0.0005"]):
        # sync = "time" pinned: the time controller (LQGController) on a time schedule's lists
        cfg = load_config(sets=["reference.duration_s=0.02", "reference.ramp_s=0.005",
                                "reference.sync=time", *sets])
        ctrl = LQGController(design_schedule(cfg))
        assert ctrl.disturbance and ctrl.command_slots == (2 if sets else 1)
        for _ in range(20):
            x = rng.normal(size=(ctrl.kf.F.shape[0], 1))
            ctrl.kf.x = x
            n, d = ctrl.n_reg, float(x[ctrl.n_reg, 0])
            s = x[:n, 0].copy()
            s[n - ctrl.command_slots:] += d
            expected = (-float(ctrl.K_fb @ s) - d) / ctrl.g[min(5 + 1, ctrl.steps)]
            assert ctrl.feedback_field(5) == pytest.approx(expected, rel=1e-12)
            tip = ctrl.tip_sel @ x[:, 0]
            assert ctrl.tip_estimate == pytest.approx(
                (ctrl.tip_pos_star[5] + tip[0], ctrl.tip_vel_star[5] + tip[1]), rel=1e-12)


def test_command_is_sent_before_the_time_update_and_the_record():
    """Sensor-to-command path: the frame goes out right after the feedback and limits; the
    estimator's predict step (for the next cycle) and the record follow it."""
    # 0.15 s: long enough for the default angle-synchronous (orbit) schedule
    cfg = load_config(sets=["reference.duration_s=0.15", "reference.ramp_s=0.005"])
    ls = Lockstep(cfg, design_schedule(cfg))
    loop, order = ls.loop, []

    def spy(obj, name):
        inner = getattr(obj, name)

        def call(*args, **kwargs):
            order.append(name)
            return inner(*args, **kwargs)
        setattr(obj, name, call)

    try:
        ls.run_until(0.005)
        ls.request(Request.START)
        ls.run_until(0.025)         # past the first index (20 ms): the part is being cut
        assert loop.angle is None or loop.angle.phi > 0
        for obj, name in ((loop.busio, "read"), (loop.ctrl, "correct"),
                          (loop.busio, "send_command"), (loop.ctrl, "predict"),
                          (loop, "_record")):
            spy(obj, name)
        for _ in range(5):
            ls.step()
        assert ls.state == LoopState.RUNNING
    finally:
        ls.close()
    assert order == ["read", "correct", "send_command", "predict", "_record"] * 5
