"""The pure truth plant: amplifier, delay, current loop, mismatch, drift, disturbance, and the
open-loop match with the design model (check 1)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from plant_sim.amplifier import AMP_FAULT_BIT
from plant_sim.openloop import play_schedule, truth_tracking
from plant_sim.params import truth_parameters
from plant_sim.plant import AmpCommand, TruthPlant
from plant_sim.truth_factory import make_truth
from rtctl.config import TABLE1_KEYS, ConfigError
from rtctl.design.pipeline import design_schedule
from rtctl.protocol import AmplifierState
from tests.plant_sim.conftest import DESIGN_MATCHED, short_config

#: These tests are about the design-model truth (TruthPlant) itself.
DESIGN_MODEL = "plant_sim.truth=design-model"


@pytest.fixture(scope="module")
def short_time_schedule():
    """The short scenario's schedule with reference.sync = "time" pinned: check 1 plays its
    u*(t) and compares with its y*(t), time series an orbit schedule (the default angle sync)
    does not have."""
    return design_schedule(short_config("reference.sync=time"))


def plant_of(*sets: str) -> TruthPlant:
    return TruthPlant(truth_parameters(short_config("plant_sim.hysteresis_points=16", *sets)))


def run(plant, currents, enable=True, first_only=False):
    """Step with one command per period (or only the first); returns states and samples."""
    st, out = plant.rest_state(), []
    for k, i in enumerate(currents):
        cmd = None if first_only and k else AmpCommand(i, enable, st.t_ns)
        st, s = plant.step(st, cmd, st.t_ns)
        out.append((st, s))
    return out


def static_gain(plant) -> float:
    p = plant.params.plant
    return 1.0 / (p.YM * p.A / p.L + p.kL)


# ----------------------------------------------------------------- check 1
def test_one_substep_reproduces_the_design_exactly(short_time_schedule):
    # The design-model truth in the design's initial state (the paper's, by default).
    cfg = short_config(*DESIGN_MATCHED, "plant_sim.substeps=1", DESIGN_MODEL)
    plant = make_truth(cfg)
    res = play_schedule(plant, short_time_schedule.u_star_A_per_m, cfg.actuator.turns_per_m)
    assert np.max(np.abs(res.tip_at_samples_m - short_time_schedule.y_star_m)) < 1e-15


def test_open_loop_matches_design_prediction_at_the_samples(short_time_schedule):
    """Tolerance 0.25 µm max / 0.1 µm RMS on a 100 µm profile at 2 kHz.

    With one substep the truth IS the design model (previous test). With substeps the truth
    integrates the actual current ramp through the HEM and the quadratic law, so the force
    between samples is F(M(H(t))) — curved — where the design's FOH assumes F linear between
    F_k and F_{k+1}. That difference is the whole gap (measured: 0.14 µm max, 0.058 µm RMS at
    8 substeps; the same within 1 % at 16 and 32, so it is not the substep resolution).
    """
    cfg = short_config(*DESIGN_MATCHED, "plant_sim.substeps=8", DESIGN_MODEL)
    u, turns = short_time_schedule.u_star_A_per_m, cfg.actuator.turns_per_m
    res8 = play_schedule(make_truth(cfg), u, turns)
    err = res8.tip_at_samples_m - short_time_schedule.y_star_m
    assert np.max(np.abs(err)) < 0.25e-6
    assert np.sqrt(np.mean(err ** 2)) < 0.1e-6
    cfg32 = short_config(*DESIGN_MATCHED, "plant_sim.substeps=32", DESIGN_MODEL)
    res32 = play_schedule(make_truth(cfg32), u, turns)
    assert np.max(np.abs(res32.tip_at_samples_m - res8.tip_at_samples_m)) < 0.02e-6
    metrics = truth_tracking(res8, short_time_schedule)
    assert metrics["truth_rms_error_m"] < 1e-6 and metrics["steps"] == short_time_schedule.steps


# ----------------------------------------------------------------- amplifier
def test_linear_hold_ramps_to_the_setpoint_over_one_period():
    plant = plant_of()
    m = plant.substeps
    (st1, s1), (st2, s2) = run(plant, [1.0, 1.0])
    np.testing.assert_allclose(s1.current_cmd_A, np.arange(m) / m)
    assert st1.current_A == 1.0 and st1.ramp_end_A == 1.0
    np.testing.assert_allclose(s2.current_cmd_A, 1.0)
    np.testing.assert_allclose(s1.field_A_per_m, plant.params.turns_per_m * s1.current_A)


def test_zero_hold_holds_the_setpoint_reached_and_steps_at_the_period_end():
    """The setpoint a command carries is the current at the next period boundary, as the
    linear hold's ramp reaches it (and as the design's hold-matched model assumes): held at
    the rest value over the first period, stepped to at t_1, held over the second."""
    plant = plant_of("plant_sim.amplifier_hold=zero")
    (st1, s1), (st2, s2) = run(plant, [1.0, 1.0])
    np.testing.assert_array_equal(s1.current_cmd_A, 0.0)
    assert st1.current_A == 1.0 and st1.ramp_end_A == 1.0
    np.testing.assert_array_equal(s2.current_cmd_A, 1.0)


def test_current_limit_clamps_the_setpoint():
    plant = plant_of("actuator.current_limit_A=2.5")
    ((st, s),) = run(plant, [-7.0])
    assert st.current_A == -2.5


def test_watchdog_drops_the_current_when_commands_stop():
    plant = plant_of("plant_sim.amplifier_hold=zero", "plant_sim.watchdog_s=0.005")
    n_ok = round(0.005 / plant.params.period_s)              # 10 periods at 2 kHz
    out = run(plant, [1.0] * (n_ok + 3), first_only=True)
    on = [float(s.current_A[0]) for _, s in out]
    # the setpoint is held from t_1 (zero hold) until the watchdog drops it at once
    assert on == [0.0] + [1.0] * n_ok + [0.0, 0.0]
    st = out[-1][0]
    assert plant.amplifier_status(st, st.t_ns, 0)[0] == AmplifierState.DISABLED


def test_enable_cleared_and_amp_fault_drop_the_current():
    plant = plant_of()
    st, _ = plant.step(plant.rest_state(), AmpCommand(1.0, True, 0), 0)
    off, s_off = plant.step(st, AmpCommand(1.0, False, st.t_ns), st.t_ns)
    assert off.current_A == 0.0 and np.all(s_off.current_A == 0.0)
    flt, s_flt = plant.step(st, AmpCommand(1.0, True, st.t_ns), st.t_ns, AMP_FAULT_BIT)
    assert np.all(s_flt.current_A == 0.0)
    assert plant.amplifier_status(st, st.t_ns, AMP_FAULT_BIT)[0] == AmplifierState.FAULT
    assert plant.amplifier_status(st, st.t_ns, 0)[0] == AmplifierState.ENABLED


def test_current_loop_bandwidth_is_first_order_exactly():
    f = 800.0
    plant = plant_of("plant_sim.amplifier_hold=zero", f"plant_sim.amplifier_bandwidth_hz={f}")
    out = run(plant, [1.0] * 3)
    got = np.concatenate([s.current_A for _, s in out])
    t = np.arange(got.size) * plant.h_s - plant.params.period_s     # the step is at t_1
    want = np.where(t >= -1e-15, 1.0 - np.exp(-2 * math.pi * f * np.maximum(t, 0.0)), 0.0)
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_electronics_delay_shifts_the_coil_field():
    plant0 = plant_of()
    plant = plant_of(f"plant_sim.latency_s={3 * plant0.h_s!r}")
    assert plant.delay_substeps == 3
    out = run(plant, [0.0, 1.0, 2.0, 0.5])
    cur = np.concatenate([s.current_A for _, s in out])
    H = np.concatenate([s.field_A_per_m for _, s in out])
    np.testing.assert_allclose(H[3:], plant.params.turns_per_m * cur[:-3])
    assert np.all(H[:3] == 0.0)


# ----------------------------------------------------------------- parameters
@pytest.mark.parametrize("key", TABLE1_KEYS)
def test_every_table1_mismatch_factor_scales_its_parameter(key):
    cfg = short_config()
    cfg = replace(cfg, plant_sim=replace(cfg.plant_sim, mismatch={key: 1.25}))
    base, p = truth_parameters(short_config()), truth_parameters(cfg)
    def value(tp):
        if key in ("a1", "M0"):
            return tp.a1 if key == "a1" else tp.M0_A_per_m
        sec = tp.plant if hasattr(tp.plant, key) else tp.hysteresis
        return getattr(sec, key)
    assert value(p) == pytest.approx(1.25 * value(base))


def test_mismatched_stiffness_changes_the_static_tip():
    for factor in (1.0, 1.1):
        plant = plant_of(f"plant_sim.mismatch.kL={factor}", "plant_sim.amplifier_hold=zero")
        st, s = run(plant, [1.0] * 40)[-1]
        assert plant.params.plant.kL == pytest.approx(1.5e7 * factor)
        assert plant.tip_m(st) == pytest.approx(s.force_N[-1] * static_gain(plant), rel=1e-6)


def test_truth_coupling_is_quadratic_whatever_the_design_assumed():
    plant = plant_of("actuator.force_law=linear")
    st, s = run(plant, [2.0] * 3)[-1]
    M, p = s.magnetization_A_per_m, plant.params
    np.testing.assert_allclose(s.force_N, p.plant.A * p.a1 * (M * M - p.M0_A_per_m ** 2))


def test_weakening_bias_magnet_drifts_the_tip_down():
    plant = plant_of("plant_sim.drift.M0_per_s=-0.02")
    out = run(plant, [0.0] * 200)
    st, s = out[-1]
    t_s = (st.t_ns - plant.period_ns) * 1e-9
    p = plant.params
    F = p.plant.A * p.a1 * ((p.M0_A_per_m * (1 - 0.02 * t_s)) ** 2 - p.M0_A_per_m ** 2)
    assert s.force_N[-1] == pytest.approx(F, rel=1e-9)
    assert plant.tip_m(st) == pytest.approx(F * static_gain(plant), rel=2e-3)
    assert plant.tip_m(st) < -0.1e-6          # −0.2 % of M0 after 0.1 s: −0.14 µm


def test_disturbance_force_step_enters_at_the_tip():
    plant = plant_of("plant_sim.disturbance.force_N=-30.0", "plant_sim.disturbance.start_s=0.01")
    out = run(plant, [0.0] * 60)
    k_on = round(0.01 / plant.params.period_s)
    assert np.all(out[k_on - 1][1].disturbance_N == 0.0)
    assert np.all(out[k_on][1].disturbance_N == -30.0)
    assert plant.tip_m(out[-1][0]) == pytest.approx(-30.0 * static_gain(plant), rel=1e-6)


def test_unsupported_drift_is_a_config_error_at_load():
    with pytest.raises(ConfigError, match="kL"):      # refused by the loader, before a design
        short_config("plant_sim.drift.kL_per_s=0.01")
    # any substep count is accepted: 500000 ns / 7 gives node times rounded to whole ns
    assert truth_parameters(short_config("plant_sim.substeps=7")).substeps == 7


def test_truth_never_uses_fewer_elements_than_the_design():
    assert truth_parameters(short_config("plant.elements=24")).elements == 24
    assert truth_parameters(short_config()).elements == 16


def test_lifted_period_equals_a_plain_substep_integration():
    """Swept HEM + lifted rod == HEM.step per node + the substep FOH recursion, on the general
    (non-monotone) path: current loop, electronics delay, direction changes. The coil field is
    continuous here, so its node values describe it completely."""
    plant = plant_of("plant_sim.amplifier_bandwidth_hz=1500", "plant_sim.latency_s=0.0002",
                     "plant_sim.amplifier_hold=zero", "plant_sim.substeps=4")
    assert not plant._monotone and plant.delay_substeps == 1    # 1.6 substeps of 125 µs
    assert plant.delay_fraction == pytest.approx(0.6)
    currents = np.random.default_rng(3).uniform(-2.0, 2.5, 60)
    out = run(plant, currents.tolist())
    H = np.concatenate([s.field_A_per_m for _, s in out])
    tip = np.concatenate([s.tip_m for _, s in out])
    p, disc = plant.params, plant.rod.substep_model
    hem, x = plant.hem.demagnetized(), np.zeros(plant.rod.n_states)
    F = np.empty(H.size)
    for n, h in enumerate(H.tolist()):
        M, hem = plant.hem.step(hem, h)
        F[n] = p.plant.A * p.a1 * ((p.M0_A_per_m + M) ** 2 - p.M0_A_per_m ** 2)
    ref = np.empty(H.size)
    for n in range(H.size):
        ref[n] = x[p.elements - 1]
        if n + 1 < H.size:
            x = disc.Phi @ x + disc.Gamma0 * F[n] + disc.Gamma1 * F[n + 1]
    np.testing.assert_allclose(np.concatenate([s.force_N for _, s in out]), F, rtol=1e-12)
    np.testing.assert_allclose(tip, ref, rtol=0, atol=1e-14)
    assert np.ptp(tip) > 20e-6
