"""The machine around the rod (plant_sim.physics: coil, eddy, thermal, cutting, delta_e,
initial): each block against its closed form, then wired into the independent truth, and the
cutting edge through the truth log and the metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_sim.physics import independent_truth
from plant_sim.physics.coil import CoilParams, VoltageLimitedCoil, rl_voltage_step_A
from plant_sim.physics.cutting import Cutting, CuttingParams
from plant_sim.physics.delta_e import static_tip_m
from plant_sim.physics.eddy import (
    EddyLag,
    cylinder_mean_field_ratio,
    eddy_time_constant_s,
    skin_depth_m,
)
from plant_sim.physics.initial import random_history_A_per_m
from plant_sim.physics.thermal import Thermal, ThermalParams, first_order_rise_K, mean_square
from plant_sim.plant import AmpCommand
from rtctl.config import config_from_dict

H_S = 62.5e-6          # substep of the default 2 kHz, 8-substep truth
M = 8
SIGMA_TERFENOL = 1.7e6  # S/m
MU_R = 5.0


def _cfg(**plant_sim):
    return config_from_dict({"plant_sim": plant_sim})


def _instant_times(periods: int, h_s: float = H_S, m: int = M) -> np.ndarray:
    """Times of the 3m instants of consecutive periods from t = 0."""
    one = (np.arange(m)[:, None] + np.array([0.0, 0.5, 1.0])).ravel() * h_s
    return (np.arange(periods)[:, None] * m * h_s + one).ravel()


def _run(truth, current_A, periods: int, state=None):
    """Hold a constant current command for `periods`; (final state, list of samples)."""
    st = truth.rest_state() if state is None else state
    out = []
    for k in range(periods):
        t = k * truth.period_ns
        st, s = truth.step(st, AmpCommand(current_A, True, t), t)
        out.append(s)
    return st, out


# ----------------------------------------------------------------------------- coil
@pytest.mark.parametrize("R_ohm", [2.5, 0.0])
def test_saturated_coil_follows_the_rl_step_response(R_ohm):
    """A step the amplifier cannot follow: the current is i(t) = V/R (1 − e^{−tR/L}) (R = 0:
    V t / L), exactly, at every instant of three periods."""
    p = CoilParams(R_ohm, 0.03, 48.0)
    coil = VoltageLimitedCoil(p, H_S, M)
    t = _instant_times(3)
    i, out = 0.0, []
    for _ in range(3):
        cur, i = coil.follow(i, np.full(3 * M, 100.0))     # far beyond reach: saturated
        out.append(cur)
    expected = rl_voltage_step_A(t, 0.0, 48.0, R_ohm, 0.03)
    np.testing.assert_allclose(np.concatenate(out), expected, rtol=1e-12, atol=1e-15)


def test_coil_follows_a_target_within_its_voltage_and_slews_beyond_it():
    p = CoilParams(2.5, 0.03, 48.0)
    coil = VoltageLimitedCoil(p, H_S, M)
    slow = 200.0 * _instant_times(1)              # 200 A/s ≪ V/L = 1600 A/s
    cur, end = coil.follow(0.0, slow)
    np.testing.assert_array_equal(cur, slow)
    # A jump of 1 A in one instant: the first half substep moves V/L·h/2 = 0.05 A at most.
    cur, _ = coil.follow(0.0, np.full(3 * M, 1.0))
    assert cur[1] == pytest.approx(rl_voltage_step_A(np.array([H_S / 2]), 0.0, 48.0, 2.5,
                                                     0.03)[0], rel=1e-12)
    assert cur[1] < 0.06


def test_truth_current_under_a_voltage_limit_is_rate_limited():
    """In the truth (zero hold, ideal current loop): a 2 A step (the setpoint from t_1, the
    period boundary after the command) reaches 2 A along the RL curve, not at once; without
    the coil effect it is there at the first instant."""
    base = dict(amplifier_hold="zero", truth="independent")
    fast = independent_truth(_cfg(**base))
    slow = independent_truth(_cfg(coil_resistance_ohm=2.5, coil_inductance_H=0.03,
                                  amplifier_voltage_limit_V=48.0, **base))
    _, s_fast = _run(fast, 2.0, 4)
    _, s_slow = _run(slow, 2.0, 4)
    assert np.all(s_fast[0].current_A == 0.0) and np.all(s_slow[0].current_A == 0.0)
    i_fast = np.concatenate([s.current_A for s in s_fast[1:]])
    i_slow = np.concatenate([s.current_A for s in s_slow[1:]])
    np.testing.assert_allclose(i_fast, 2.0)
    t = np.arange(i_slow.size) * H_S
    rl = rl_voltage_step_A(t, 0.0, 48.0, 2.5, 0.03)
    rising = rl < 2.0
    assert rising[1:].sum() >= 8                     # ~1.3 ms of slewing at 2 kHz
    np.testing.assert_allclose(i_slow[rising], rl[rising], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(i_slow[~rising], 2.0)


# ----------------------------------------------------------------------------- eddy
def test_skin_depths_and_time_constant_of_the_25_mm_rod():
    """The issue's figures: δ ≈ 17 mm at 100 Hz and ≈ 5.5 mm at 1 kHz for Terfenol-D."""
    assert skin_depth_m(100.0, SIGMA_TERFENOL, MU_R) == pytest.approx(17e-3, rel=0.03)
    assert skin_depth_m(1000.0, SIGMA_TERFENOL, MU_R) == pytest.approx(5.5e-3, rel=0.03)
    tau = eddy_time_constant_s(SIGMA_TERFENOL, MU_R, 5e-4)
    a = math.sqrt(5e-4 / math.pi)
    assert tau == pytest.approx(a ** 2 / (4 * 2 * math.pi * 100 * skin_depth_m(
        100.0, SIGMA_TERFENOL, MU_R) ** 2 ), rel=1e-12)   # τ = a²/(4 ω δ²) at any ω


@pytest.mark.parametrize("freq_hz", [10.0, 50.0, 100.0])
def test_first_order_lag_phase_matches_the_cylinder_formula(freq_hz):
    """Phase of 1/(1 + jωτ) against 2 J1(ka)/(ka J0(ka)): they agree to the first neglected
    order of the series 1 − q²/12 − jq/4 (q = a²/δ²), a relative phase error < q²/8."""
    a = math.sqrt(5e-4 / math.pi)
    tau = eddy_time_constant_s(SIGMA_TERFENOL, MU_R, 5e-4)
    q = (a / skin_depth_m(freq_hz, SIGMA_TERFENOL, MU_R)) ** 2
    exact = np.angle(cylinder_mean_field_ratio(freq_hz, SIGMA_TERFENOL, MU_R, a))
    first = -math.atan(2 * math.pi * freq_hz * tau)
    assert abs(first - exact) <= q * q / 8 * abs(exact)


def test_lifted_eddy_lag_has_the_first_order_phase_at_100_hz():
    """EddyLag driven by a 100 Hz sine over 200 control periods: in steady state the output
    lags by atan(ωτ) and is attenuated by 1/√(1 + (ωτ)²); the lag is exact for an input
    linear between instants, so the error is the sine's interpolation, ≤ (ωh/2)²."""
    tau = eddy_time_constant_s(SIGMA_TERFENOL, MU_R, 5e-4)
    lag = EddyLag(tau, H_S, M)
    periods = 200                                     # 0.1 s = 10 cycles of 100 Hz
    t = _instant_times(periods)
    w = 2 * math.pi * 100.0
    u = np.sin(w * t).reshape(periods, 3 * M)
    y0, out = 0.0, []
    for k in range(periods):
        y = lag.apply(y0, u[k])
        out.append(y)
        y0 = float(y[-1])
    y = np.concatenate(out)
    keep = t >= 0.05                                  # 10 τ … transients gone
    basis = np.stack((np.sin(w * t[keep]), np.cos(w * t[keep])), axis=1)
    (c_s, c_c), *_ = np.linalg.lstsq(basis, y[keep], rcond=None)
    gain, phase = math.hypot(c_s, c_c), math.atan2(c_c, c_s)
    wt = w * tau
    tol = (w * H_S / 2) ** 2                          # linear interpolation of the input
    assert gain == pytest.approx(1 / math.sqrt(1 + wt * wt), abs=tol)
    assert phase == pytest.approx(-math.atan(wt), abs=tol)


def test_eddy_lag_in_the_truth_delays_the_rod_field():
    truth = independent_truth(_cfg(eddy_conductivity_S_per_m=SIGMA_TERFENOL,
                                   amplifier_hold="zero"))
    _, samples = _run(truth, 1.0, 4)
    assert np.all(samples[0].field_A_per_m == 0.0)         # the setpoint holds from t_1
    H = np.concatenate([s.field_A_per_m for s in samples[1:]])
    tau = truth.machine.eddy.tau_s
    t = np.arange(H.size) * H_S
    np.testing.assert_allclose(H, 1.0e4 * (1 - np.exp(-t / tau)), rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------- thermal
def test_thermal_node_rises_as_a_first_order_system():
    p = ThermalParams(2.0, 5.0, 12e-6, 0.0, 0.0, 0.0)
    th = Thermal(p, 5e-4, 2.5, 1.5e7)
    i2 = 0.8 ** 2
    rise, out = 0.0, []
    for _ in range(4000):
        rise = th.step(rise, i2)
        out.append(rise)
    t = np.arange(1, 4001) * 5e-4
    np.testing.assert_allclose(out, first_order_rise_K(t, 2.5 * i2, 2.0, 5.0), rtol=1e-10)


def test_mean_square_is_exact_for_a_linear_current():
    """Simpson's rule integrates i² exactly for i linear in time (a quadratic)."""
    t = _instant_times(1)
    i = 0.3 + 2.0 * t / 5e-4
    exact = (2.3 ** 3 - 0.3 ** 3) / (3 * 2.0)         # mean of (0.3 + 2 s)² over s ∈ [0, 1]
    assert mean_square(i) == pytest.approx(exact, rel=1e-12)


def test_thermal_expansion_moves_the_tip_by_alpha_L_per_kelvin_against_the_load():
    """A rod 1 K warm (no current): the tip settles at α L ΔT · Y A / (Y A + k_L L)."""
    cfg = _cfg(thermal_resistance_K_per_W=2.0, thermal_expansion_per_K=12e-6)
    truth = independent_truth(cfg)
    st = truth.rest_state()
    st = st._replace(machine=st.machine._replace(rise_K=1.0))
    st, samples = _run(truth, 0.0, 40, st)
    pl = cfg.plant
    YA = pl.YM * pl.A
    expected = 12e-6 * pl.L * st.machine.rise_K * YA / (YA + pl.kL * pl.L)
    assert expected == pytest.approx(1.09e-6, rel=0.01)
    assert samples[-1].tip_m[-1] == pytest.approx(expected, rel=1e-4)


# ----------------------------------------------------------------------------- cutting
def _cutting(rpm: float, overlap: float = 1.0) -> Cutting:
    return Cutting(CuttingParams(5e8, 2e-4, 2e-4, overlap, 2e7, 60.0 / rpm), H_S, M)


@pytest.mark.parametrize("rpm", [3000.0, 3100.0])
def test_regenerative_term_reads_the_edge_exactly_one_revolution_back(rpm):
    """Record an edge linear in time; one revolution later (a whole number of substeps at
    3000 rpm, a fraction at 3100) the delayed edge is that line at t − T_rev exactly."""
    cut = _cutting(rpm)
    hist = cut.initial()
    rate = 1e-3                                       # m/s
    periods = int(2 * cut.params.revolution_s / (M * H_S)) + 2
    for k in range(periods):
        prev = cut.previous_edge_m(hist)
        t = k * M * H_S + _instant_times(1)
        back = t - cut.params.revolution_s
        expected = np.where(back >= 0.0, rate * back, 0.0)
        if k * M * H_S > cut.params.revolution_s + M * H_S:   # fully one revolution in
            np.testing.assert_allclose(prev, expected, rtol=1e-12, atol=1e-18)
        hist = cut.record(hist, rate * t[0::3])
    assert k * M * H_S > 1.5 * cut.params.revolution_s


def test_cutting_force_is_the_chip_section_and_the_holder_deflects_by_F_over_k():
    """At rest under a cut of d0 (no current): the static balance F = k_c f (d0 + edge), edge
    = tip − F/k_h, tip = −F g (g the rod's static tip gain) → F = k_c f d0 / (1 + k_c f g +
    k_c f / k_h); every sample has edge − tip = −F/k_h exactly."""
    cfg = _cfg(cut_specific_force_N_per_m2=5e8, holder_stiffness_N_per_m=2e7)
    truth = independent_truth(cfg)
    _, samples = _run(truth, 0.0, 60)
    K = 5e8 * 2e-4
    g = truth.rod.static_tip_gain_m_per_N()
    F = K * 2e-4 / (1 + K * g + K / 2e7)
    assert 15.0 < F < 25.0                            # ~20 N: the typical magnitude
    s = samples[-1]
    F_cut = -s.disturbance_N
    np.testing.assert_allclose(s.cutting_edge_m - s.tip_m, -F_cut / 2e7, rtol=1e-12)
    assert F_cut[-1] == pytest.approx(F, rel=1e-6)
    assert s.tip_m[-1] == pytest.approx(-F * g, rel=1e-4)


def test_regenerative_cut_is_periodic_in_the_truth_with_one_revolution_of_delay():
    """Full overlap: after one revolution at rest the depth is d0 + e(t) − e(t − T): with the
    edge settled, the force is k_c f d0 (the deflection was the same one revolution earlier);
    during the first revolution it meets round stock: k_c f d0 / (1 + k_c f g + k_c f/k_h)."""
    cfg = config_from_dict({"plant_sim": {"cut_specific_force_N_per_m2": 5e8,
                                          "holder_stiffness_N_per_m": 2e7, "cut_overlap": 1.0},
                            "reference": {"rpm": 6000.0}})
    truth = independent_truth(cfg)
    periods = int(round(3 * 0.01 / 5e-4))
    _, samples = _run(truth, 0.0, periods)
    K = 5e8 * 2e-4
    g = truth.rod.static_tip_gain_m_per_N()
    F_first = -samples[int(round(0.008 / 5e-4))].disturbance_N[0]    # inside revolution 1
    F_late = -samples[-1].disturbance_N[-1]
    assert F_late == pytest.approx(K * 2e-4, rel=1e-6)
    assert F_first == pytest.approx(K * 2e-4 / (1 + K * g + K / 2e7), rel=1e-6)


# ----------------------------------------------------------------------------- ΔE
def test_delta_e_static_tip_solves_the_stiffened_balance():
    """Constant 1.3 A: with κ = 2e-8/Pa the settled tip solves κ k_L k_r w²/A + (k_r + k_L) w
    = F_mag (at rest the predicted tip is the tip: exact to rounding)."""
    base = independent_truth(_cfg())
    de = independent_truth(_cfg(delta_e_per_Pa=2e-8))
    _, s0 = _run(base, 1.3, 60)
    _, s1 = _run(de, 1.3, 60)
    F_mag = float(s1[-1].force_N[-1])
    pl = _cfg().plant
    w_exact = static_tip_m(F_mag, 2e-8, pl.YM, pl.A, pl.L, pl.kL)
    w_plain = float(s0[-1].tip_m[-1])
    dw = w_plain - w_exact
    assert dw > 1e-6                                   # the effect is there (~2 µm)
    assert float(s1[-1].tip_m[-1]) == pytest.approx(w_exact, rel=1e-9)


# ----------------------------------------------------------------------------- initial state
def test_random_initial_state_is_seeded_and_starts_at_rest():
    a = independent_truth(_cfg(initial_state="random", seed=3))
    b = independent_truth(_cfg(initial_state="random", seed=3))
    c = independent_truth(_cfg(initial_state="random", seed=4))
    assert a._M_irr0 == b._M_irr0
    assert a._M_irr0 != c._M_irr0
    np.testing.assert_array_equal(random_history_A_per_m(3, 3e4), random_history_A_per_m(3, 3e4))
    _, samples = _run(a, 0.0, 3)
    np.testing.assert_allclose(samples[-1].force_N, 0.0, atol=1e-9)
    np.testing.assert_allclose(samples[-1].tip_m, 0.0, atol=1e-15)


# ----------------------------------------------------------------------------- defaults
def test_every_effect_is_off_by_default_and_the_edge_is_the_tip():
    truth = independent_truth(_cfg())
    assert truth.machine is None
    _, samples = _run(truth, 1.0, 3)
    np.testing.assert_array_equal(samples[-1].cutting_edge_m, samples[-1].tip_m)


def test_design_model_truth_reports_the_tip_as_the_cutting_edge():
    from plant_sim.params import truth_parameters
    from plant_sim.plant import TruthPlant

    plant = TruthPlant(truth_parameters(_cfg(truth="design-model")))
    st = plant.rest_state()
    st, s = plant.step(st, AmpCommand(1.0, True, 0), 0)
    np.testing.assert_array_equal(s.cutting_edge_m, s.tip_m)


# ----------------------------------------------------------------------------- truth log
def _old_format_log(path, n: int = 40):
    """A truth log in the format before cutting_edge_m (its own schema, written by mcap)."""
    from mcap.writer import Writer

    from rtctl.recording.codec import RecordCodec
    from rtctl.recording.truth_format import (
        SPINDLE_FIELDS,
        TRUTH_DTYPE,
        TRUTH_MESSAGE,
        TRUTH_TOPIC,
    )

    old = np.dtype([(name, TRUTH_DTYPE.fields[name][0]) for name in TRUTH_DTYPE.names
                    if name != "cutting_edge_m" and name not in SPINDLE_FIELDS])
    rng = np.random.default_rng(7)
    recs = np.zeros(n, dtype=old)
    recs["t_ns"] = np.arange(n) * 62_500
    recs["tip_m"] = rng.standard_normal(n) * 1e-5
    codec = RecordCodec(old, TRUTH_MESSAGE)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(codec.full_name, "protobuf", codec.schema_data)
        ch = w.register_channel(TRUTH_TOPIC, "protobuf", sid)
        for i, data in enumerate(codec.encode(recs)):
            w.add_message(ch, int(recs["t_ns"][i]), data, int(recs["t_ns"][i]))
        w.finish()
    return recs


def test_old_truth_logs_without_the_cutting_edge_read_it_as_the_tip(tmp_path):
    from rtctl.logtools.truth_reader import read_truth_log
    from rtctl.recording.truth_format import read_truth

    path = tmp_path / "old.mcap"
    recs = _old_format_log(path)
    for got in (read_truth(path), read_truth_log(path).records):
        np.testing.assert_array_equal(got["tip_m"], recs["tip_m"])
        np.testing.assert_array_equal(got["cutting_edge_m"], recs["tip_m"])
        # older than the spindle too: no angle (judged against time), no runout
        assert np.all(np.isnan(got["spindle_angle_rad"]))
        assert np.all(got["spindle_revolution"] == -1) and np.all(got["runout_m"] == 0.0)


def test_truth_log_records_the_cutting_edge(tmp_path):
    from plant_sim.truthlog import TruthLog
    from rtctl.recording.truth_format import read_truth

    truth = independent_truth(_cfg(cut_specific_force_N_per_m2=5e8,
                                   holder_stiffness_N_per_m=2e7))
    log = TruthLog(tmp_path / "truth.mcap", truth, config_toml="")
    st = truth.rest_state()
    edges = []
    for k in range(5):
        t = k * truth.period_ns
        st, s = truth.step(st, AmpCommand(0.5, True, t), t)
        log.append(k, t, s, 0)
        edges.append(s.cutting_edge_m)
    log.close()
    got = read_truth(tmp_path / "truth.mcap")
    np.testing.assert_array_equal(got["cutting_edge_m"], np.concatenate(edges))
    assert np.all(got["cutting_edge_m"] < got["tip_m"])      # the holder gives way


def test_truth_metrics_judge_the_cutting_edge_not_the_tip():
    from rtctl.analysis.metrics import truth_metrics
    from rtctl.design.reference import reference_m
    from rtctl.recording.truth_format import TRUTH_DTYPE

    cfg = config_from_dict({})
    n = 4000
    recs = np.zeros(n, dtype=TRUTH_DTYPE)
    recs["t_ns"] = np.arange(n) * 62_500
    recs["spindle_angle_rad"] = np.nan          # no spindle recorded: judged against r(t)
    r = reference_m(cfg.reference, recs["t_ns"] * 1e-9)
    recs["tip_m"] = r
    recs["cutting_edge_m"] = r - 1e-6
    out = truth_metrics(recs, (0, int(recs["t_ns"][-1])), cfg)
    assert out["truth_rms_error_m"] == pytest.approx(1e-6, rel=1e-9)
    assert out["truth_tip_rms_error_m"] == pytest.approx(0.0, abs=1e-15)


# ------------------------------------------------------------- cutting with the true spindle
def test_regenerative_term_follows_the_spindles_speed():
    """With the spindle at the period start, "one revolution back" is 2π/ω: the delayed edge of
    a line recorded in time is that line at t − 2π/ω (the nominal speed: the fixed delay's
    values to rounding)."""
    from plant_sim.physics.cutting import SpindleAtPeriod

    cut = _cutting(3000.0)
    hist = cut.initial()
    rate = 1e-3
    w0 = 2 * np.pi * 50.0
    periods = int(2.2 * cut.params.revolution_s / (M * H_S))
    for k in range(periods):
        t = k * M * H_S + _instant_times(1)
        if k * M * H_S > 1.1 * cut.params.revolution_s:
            np.testing.assert_allclose(cut.previous_edge_at_m(hist, 2 * np.pi / w0),
                                       cut.previous_edge_m(hist), rtol=1e-12, atol=1e-18)
            for rel in (0.98, 1.013, 1.5):          # slower, faster (ring: ≥ half speed)
                T = 2 * np.pi / (w0 * rel)
                np.testing.assert_allclose(cut.previous_edge_at_m(hist, T), rate * (t - T),
                                           rtol=1e-12, atol=1e-18)
            tip = np.zeros(3 * M)
            spindle = SpindleAtPeriod(0.3, w0 * 1.013, 0.0)
            want = cut._solve * np.maximum(2e-4 - cut.params.overlap * rate
                                           * (t - 2 * np.pi / (w0 * 1.013)), 0.0)
            np.testing.assert_allclose(cut.force_N(tip, hist, spindle), want, rtol=1e-12)
        hist = cut.record(hist, rate * t[0::3])


@pytest.mark.parametrize("overlap", [0.0, 0.4])
def test_runout_changes_the_depth_of_cut_by_one_minus_overlap(overlap):
    """d = d0 + tip − μ e_prev − (1 − μ) ρ cos(θ + ω τ + φ0) at the 3m instants."""
    from plant_sim.physics.cutting import SpindleAtPeriod

    cut = _cutting(3000.0, overlap)
    hist = cut.initial()                    # nothing cut yet: e_prev = 0
    rho, theta0, w = 1e-5, 1.1, 2 * np.pi * 49.0
    tip = 1e-6 * np.linspace(-1, 1, 3 * M)
    got = cut.force_N(tip, hist, SpindleAtPeriod(theta0, w, rho))
    theta = theta0 + w * _instant_times(1)
    want = cut._solve * np.maximum(2e-4 + tip - (1 - overlap) * rho * np.cos(theta), 0.0)
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_emulator_hands_the_true_spindle_to_the_cut(rig_factory):
    """Independent truth with a cut: the ideal spindle keeps the fixed-delay path (no spindle
    in the machine state, bit for bit); a runout makes the cutting force once per revolution."""
    sets = ("plant_sim.truth=independent", "plant_sim.cut_specific_force_N_per_m2=5e8",
            "plant_sim.holder_stiffness_N_per_m=2e7", "reference.rpm=6000")
    ideal = rig_factory(*sets)
    assert not ideal.emu._cut_follows_spindle
    rig = rig_factory(*sets, "plant_sim.spindle_runout_m=2e-6")
    assert rig.emu._cut_follows_spindle
    forces = []
    for _ in range(40):                      # 20 ms = 2 revolutions at 6000 rpm
        rig.cycle(None)
        ideal.cycle(None)
        assert ideal.emu.state.machine.spindle is None
        forces.append(rig.emu.state.machine.extra_N)
    F = -np.array(forces[20:])
    K, g = 5e8 * 2e-4, rig.emu.plant.rod.static_tip_gain_m_per_N()
    # the depth swings by ±ρ: F by ±K ρ / (1 + K g + K/k_h) (quasi-static, 100 Hz ≪ 1.3 kHz)
    assert np.ptp(F) == pytest.approx(2 * 2e-6 * K / (1 + K * g + K / 2e7), rel=0.03)
