"""The spindle (`plant_sim.spindle`): θ integrates ω exactly, the encoder quantizes within a
count, the wander has its RMS and correlation, a step lands at its time, the runout reaches
the sensor once per revolution."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_sim.spindle import (
    TWO_PI,
    Spindle,
    SpindleParams,
    spindle_params,
    spindle_seed_sequence,
)
from rtctl.config import load_config
from rtctl.protocol import TipPositionFrame

PERIOD_NS = 500_000
M = 8
OFFSETS = np.arange(M, dtype=np.int64) * PERIOD_NS // M


def make(rpm=3000.0, e=0.0, wander=0.0, tau=1.0, k=0.0, steps=(), runout=0.0, counts=65536,
         t0_ns=0):
    return Spindle(SpindleParams(rpm / 60.0, e, wander, tau, k, tuple(steps), runout, counts),
                   PERIOD_NS, OFFSETS, t0_ns)


def run(sp: Spindle, periods: int, rng=None, state=None):
    """Angles from the start (rad), speeds (rad/s) and node times (ns) over `periods`."""
    state = state or sp.initial(rng)
    th, w, t = [], [], []
    for _ in range(periods):
        z = float(rng.standard_normal()) if rng is not None else 0.0
        t.append(state.t_ns + OFFSETS)
        state, s = sp.step(state, z)
        th.append(TWO_PI * s.revolution + s.angle_rad)
        w.append(s.speed_rad_per_s)
    return np.concatenate(th), np.concatenate(w), np.concatenate(t), state


@pytest.mark.parametrize("rpm", [600.0, 2950.0, 6000.0])
def test_ideal_spindle_is_omega0_t_exactly(rpm):
    sp = make(rpm, t0_ns=1_000_000)
    th, w, t, _ = run(sp, 400)
    tau = (t - 1_000_000) * 1e-9
    assert np.max(np.abs(th - TWO_PI * rpm / 60 * tau)) < 1e-12
    assert np.all(w == TWO_PI * rpm / 60)
    # far into a long session (600 s): the angle within the revolution keeps its precision
    far = sp.initial()._replace(t_ns=600_000_000_000)
    _, s = sp.step(far)
    revs = rpm / 60 * (600.0 - 1e-3 + OFFSETS * 1e-9)
    assert np.allclose(s.revolution, np.floor(revs), atol=0)
    assert np.max(np.abs(s.angle_rad - TWO_PI * (revs - np.floor(revs)))) < 1e-9


@pytest.mark.parametrize("e, k", [(0.007, 0.02), (-0.01, -0.02), (0.0, 0.5)])
def test_ramp_and_speed_error_closed_form(e, k):
    """θ = ω0 (τ + e τ + k τ²/2), ω = ω0 (1 + e + k τ)."""
    rpm = 3000.0
    sp = make(rpm, e=e, k=k)
    th, w, t, _ = run(sp, 4000)                  # 2 s
    tau = t * 1e-9
    w0 = TWO_PI * rpm / 60
    assert np.max(np.abs(th - w0 * (tau + e * tau + 0.5 * k * tau**2))) < 1e-9
    assert np.max(np.abs(w - w0 * (1 + e + k * tau))) < 1e-9 * w0


def test_step_lands_at_its_time():
    rpm, t_step, s = 3000.0, 3_141_593, 0.01           # between two nodes
    sp = make(rpm, steps=[(t_step, s)])
    th, w, t, _ = run(sp, 20)
    w0 = TWO_PI * rpm / 60
    assert np.all(w[t < t_step] == w0) and np.allclose(w[t >= t_step], w0 * (1 + s), rtol=1e-15)
    want = w0 * (t * 1e-9 + s * np.maximum(0.0, (t - t_step) * 1e-9))
    assert np.max(np.abs(th - want)) < 1e-12


def test_encoder_within_one_count():
    rng = np.random.default_rng(3)
    for counts in (4, 1000, 65536, 1 << 24):
        sp = make(2950.0, e=0.003, k=0.01, counts=counts)
        state = sp.initial()
        for _ in range(300):
            reading = sp.reading(state)
            count, rev = sp.encoder(reading)
            assert 0 <= count < counts and rev == reading.revolution % 256
            lo = TWO_PI * count / counts
            assert lo <= TWO_PI * reading.fraction < lo + TWO_PI / counts
            state, _ = sp.step(state, float(rng.standard_normal()))


def test_reading_agrees_with_the_period_samples():
    sp = make(3000.0, e=0.004, wander=0.005, tau=0.05, k=0.01, steps=[(2_000_000, 0.01)])
    rng = np.random.default_rng(1)
    state = sp.initial(rng)
    for _ in range(50):
        r = sp.reading(state)
        state1, s = sp.step(state, float(rng.standard_normal()))
        assert r.revolution == s.revolution[0]
        assert TWO_PI * r.fraction == pytest.approx(s.angle_rad[0], abs=1e-12)
        assert r.speed_rad_per_s == pytest.approx(s.speed_rad_per_s[0], rel=1e-15)
        state = state1


def test_angle_integrates_the_reported_speed():
    """dθ/dt from the node angles equals the mean of the node speeds (trapezoid: the speed is
    piecewise linear between nodes, so exactly) under wander, ramp and a step."""
    sp = make(3000.0, e=0.01, wander=0.01, tau=0.02, k=0.05, steps=[(10_000_000, -0.02)])
    th, w, t, _ = run(sp, 400, np.random.default_rng(5))
    h = np.diff(t) * 1e-9
    trapezoid = 0.5 * (w[1:] + w[:-1]) * h
    inside = np.diff((t >= 10_000_000).astype(int)) == 0   # not across the step
    assert np.max(np.abs(np.diff(th) - trapezoid)[inside]) < 1e-9


def test_wander_rms_and_correlation():
    """Stationary RMS σ and autocorrelation e^{−lag/τ_w} of w at the control instants, seeded,
    over 10⁴ τ_w (2·10⁵ periods of a = e^{−Δt/τ_w} = e^{−1/20}). For that AR(1) series the
    sample variance has relative SD √(2(1 + a²)/(N(1 − a²))) = 1.4 % (the RMS 0.7 %) and the
    lag-20 autocorrelation SD ≈ √(11.9/N) = 0.008 (Bartlett): tolerances 3 % and 0.03, ~4 SD."""
    sigma, tau_w = 0.005, 0.01
    sp = make(3000.0, wander=sigma, tau=tau_w)
    rng = np.random.default_rng(20261223)
    state = sp.initial(rng)
    z = rng.standard_normal(200_000)
    w = np.empty(z.size)
    for i, zi in enumerate(z):
        w[i] = state.wander
        state, _ = sp.period(state, float(zi))
    assert np.sqrt(np.mean(w**2)) == pytest.approx(sigma, rel=0.03)
    lag = int(round(tau_w / (PERIOD_NS * 1e-9)))      # 20 periods = τ_w
    r = np.mean(w[lag:] * w[:-lag]) / np.mean(w**2)
    assert r == pytest.approx(math.exp(-1.0), abs=0.03)
    # the speed the nodes report carries that wander: ω/ω0 − 1 = w at each period start
    _, s = sp.step(state, 0.0)
    assert s.speed_rad_per_s[0] == pytest.approx(TWO_PI * 50.0 * (1 + state.wander), rel=1e-15)


def test_seed_stream_is_its_own():
    a = np.random.default_rng(spindle_seed_sequence(7)).standard_normal(3)
    b = np.random.default_rng(np.random.SeedSequence(7).spawn(3)[2]).standard_normal(3)
    noise = np.random.default_rng(np.random.SeedSequence(7).spawn(2)[0]).standard_normal(3)
    assert np.array_equal(a, b) and not np.array_equal(a, noise)


def test_params_from_config():
    cfg = load_config(None, ["reference.rpm=2400", "plant_sim.spindle_speed_error=0.01",
                             "plant_sim.spindle_runout_m=1e-6", "plant_sim.encoder_counts=4096"])
    p = spindle_params(cfg)
    assert (p.rev_per_s, p.speed_error, p.runout_m, p.encoder_counts) == (40.0, 0.01, 1e-6, 4096)
    assert not p.ideal and spindle_params(load_config(None, [])).ideal


FAST = ("plant_sim.hysteresis_points=32", "plant_sim.sensor_noise_m=0", "can.fd=true",
        "can.data_bitrate=5000000")


def _angles_and_positions(rig, n):
    """(encoder angle rad, position m) of n FD samples with the rod at rest (no current)."""
    out = []
    for _ in range(n):
        got = rig.cycle(None)
        out += [(TWO_PI * f.encoder_count / rig.cfg.plant_sim.encoder_counts, f.position_m)
                for f in got if isinstance(f, TipPositionFrame)]
    return np.array(out).T


def test_runout_reaches_the_sensor_once_per_revolution(rig_factory):
    """At rest the sensor reads −ρ cos(θ + φ0): a once-per-revolution sine of amplitude ρ
    (to the 1 nm quantization) at the encoder's angle."""
    rho = 2e-6
    rig = rig_factory(*FAST, f"plant_sim.spindle_runout_m={rho}",
                      "plant_sim.spindle_speed_error=0.013")
    theta, y = _angles_and_positions(rig, 200)                # 100 ms = 5 revolutions
    assert np.max(np.abs(y + rho * np.cos(theta))) <= 0.5e-9 + rho * TWO_PI / 65536 + 1e-15
    # the harmonic content is the first order only
    basis = np.stack([np.cos(k * theta) for k in (1, 2, 3)] + [np.ones_like(theta)], axis=1)
    coef = np.linalg.lstsq(basis, y, rcond=None)[0]
    assert coef[0] == pytest.approx(-rho, rel=1e-3) and np.all(np.abs(coef[1:]) < 1e-9)


def test_fd_encoder_follows_the_true_speed(rig_factory):
    """The encoder count on the bus is floor(N ν0 (1 + e) t) mod N at each sample instant."""
    e = 0.01
    rig = rig_factory(*FAST, f"plant_sim.spindle_speed_error={e}")
    counts = []
    for _ in range(50):
        counts += [f.encoder_count for f in rig.cycle(None) if isinstance(f, TipPositionFrame)]
    t = np.arange(50) * rig.period_ns * 1e-9
    revs = 50.0 * (1 + e) * t
    want = np.floor((revs - np.floor(revs)) * 65536).astype(int)
    assert np.array_equal(counts, want)


def test_classic_bus_sends_the_angle_frame_with_angle_sync(rig_factory):
    """Classic CAN, reference.sync = "angle": a SpindleAngle frame right after each
    TipPosition, paired by the tag's low byte; with sync = "time" none is sent."""
    from rtctl.protocol import SpindleAngleFrame

    rig = rig_factory("plant_sim.hysteresis_points=32", "reference.sync=angle",
                      "plant_sim.spindle_speed_error=-0.02")
    for k in range(40):
        got = [f for f in rig.cycle(None) if isinstance(f, TipPositionFrame | SpindleAngleFrame)]
        assert [type(f) for f in got] == [TipPositionFrame, SpindleAngleFrame]
        tip, angle = got
        assert angle.sample_tag_lo == tip.sample_tag & 0xFF and angle.frames_lost == 0
        revs = 50.0 * 0.98 * k * rig.period_ns * 1e-9
        assert angle.encoder_count == int((revs % 1.0) * 65536)
        assert angle.spindle_revolution == int(revs) % 16
    # sync = "time" pinned: angle is the default, so the quiet rig must ask for time
    quiet = rig_factory("plant_sim.hysteresis_points=32", "reference.sync=time")
    frames = [f for _ in range(5) for f in quiet.cycle(None)]
    assert not any(isinstance(f, SpindleAngleFrame) for f in frames)
    assert quiet.emu.stats.angle_frames_sent == 0 and rig.emu.stats.angle_frames_sent == 40


def test_truth_log_records_the_true_angle(tmp_path):
    """The truth log's spindle fields (expanded from one SpindlePeriod a period) are the
    closed form θ = ω0 (τ + e τ + k τ²/2) at every substep node, with ρ cos θ and ω."""
    from plant_sim.truth_factory import make_truth
    from plant_sim.truthlog import TruthLog
    from rtctl.config import config_to_toml
    from rtctl.recording.truth_format import read_truth, spindle_angle_from_start_rad
    from tests.plant_sim.conftest import Rig

    e, k, rho = 0.007, 0.3, 1e-6
    cfg = load_config(None, ["plant_sim.hysteresis_points=32", f"plant_sim.spindle_speed_error={e}",
                             f"plant_sim.spindle_ramp_per_s={k}",
                             f"plant_sim.spindle_runout_m={rho}",
                             "plant_sim.faults=['spindle_step@0.0123:0.05']"])
    plant = make_truth(cfg)
    log = TruthLog(tmp_path / "t.mcap", plant, config_toml=config_to_toml(cfg), batch_periods=16)
    rig = Rig(cfg, plant=plant, truth_log=log)
    for _ in range(100):
        rig.cycle(None)
    rig.close()
    got = read_truth(tmp_path / "t.mcap")
    tau = got["t_ns"] * 1e-9
    w0 = TWO_PI * 50.0
    theta = w0 * (tau + e * tau + 0.5 * k * tau**2 + 0.05 * np.maximum(0.0, tau - 0.0123))
    assert np.max(np.abs(spindle_angle_from_start_rad(got) - theta)) < 1e-9
    assert np.all((got["spindle_angle_rad"] >= 0) & (got["spindle_angle_rad"] < TWO_PI))
    omega = w0 * (1 + e + k * tau + 0.05 * (tau >= 0.0123))
    assert np.max(np.abs(got["spindle_speed_rad_per_s"] - omega)) < 1e-9 * w0
    assert np.max(np.abs(got["runout_m"] - rho * np.cos(theta))) < 1e-15
