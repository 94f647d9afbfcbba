"""The quadratic force law's floor (rtctl.design.nonlinear, Reach): a reference whose
samples need more pull than REACH_FRACTION of −A a1 M0² is refused before iterating, naming
the keys and a rate that works; within reach, the hard 8-lobe cases converge."""

import dataclasses
import pickle
import re

import numpy as np
import pytest

from rtctl.cli import main
from rtctl.config import load_config
from rtctl.design.holder import tip_target_m
from rtctl.design.nonlinear import (
    REACH_FRACTION,
    NonlinearTracker,
    ReachError,
    Weights,
    reach_rate_hz,
)
from rtctl.design.reference import time_grid_s
from rtctl.model.transducer import SampledTransducer, simulate_rod


def _cfg(rpm, lobes=8, *sets):
    return load_config(sets=[f"reference.rpm={rpm}", f"reference.lobes={lobes}",
                             "reference.duration_s=0.08", "reference.ramp_s=0.02", *sets])


def _problem(cfg, law=None):
    model = SampledTransducer.from_config(cfg, law=law)
    t = time_grid_s(cfg.reference, cfg.dt_s)
    return model, NonlinearTracker(model, Weights(cfg.design.Q, cfg.design.R, 1e6)), \
        tip_target_m(cfg, t)


def _floor_N(cfg):
    return -cfg.plant.A * cfg.actuator.a1 * cfg.actuator.M0 ** 2


def test_the_required_force_makes_the_rod_follow_the_samples():
    """Independent: the rod simulated on the required force follows r at the samples."""
    for rpm, lobes in ((3000, 2), (5500, 8), (6120, 8)):
        model, tracker, r = _problem(_cfg(rpm, lobes))
        F = tracker.required_force_N(r)
        _, y = simulate_rod(model.disc, F)
        assert F[0] == 0.0 and np.max(np.abs(y[1:] - r[1:])) < 1e-9


@pytest.mark.parametrize("rpm", [5500, 5650, 5775, 5850, 6120])
def test_refused_exactly_when_beyond_the_floor_and_converges_otherwise(rpm):
    """8 lobes at 2 kHz, 733-816 Hz: refused iff the required pull exceeds REACH_FRACTION of
    the floor (the refusal's figure is the required force's minimum, computed apart); else
    it converges."""
    cfg = _cfg(rpm)
    _, tracker, r = _problem(cfg)
    need = float(np.min(tracker.required_force_N(r)))
    floor = _floor_N(cfg)
    if need < REACH_FRACTION * floor:
        with pytest.raises(ReachError, match=r"loop.rate_hz = 2000.*reference.rpm.*"
                                             r"reference.lobes.*reference.stroke_m") as e:
            tracker.solve(r, tolerance=1e-6, max_iterations=50)
        assert e.value.need_N == pytest.approx(need, abs=1.0)
        assert e.value.floor_N == pytest.approx(floor, rel=1e-12)
        again = pickle.loads(pickle.dumps(e.value))         # crosses a process pool
        assert (str(again), again.need_N) == (str(e.value), e.value.need_N)
    else:
        sol = tracker.solve(r, tolerance=1e-6, max_iterations=50)
        assert sol.report.converged
        assert np.sqrt(np.mean((sol.response.y_m - r) ** 2)) < 20e-9
    # the boundary on these windows: 0.933 of the floor at 5650 rpm (753 Hz), 0.977 at 5775
    # (770 Hz), beyond the floor itself from 5850 (780 Hz)
    assert (need < REACH_FRACTION * floor) == (rpm >= 5775)
    assert (need < floor) == (rpm >= 5850)


def test_the_linear_law_has_no_floor():
    cfg = _cfg(6120)
    _, tracker, r = _problem(cfg, law="linear")
    tracker.check_reach(r)                        # no ReachError: F is linear in M


def test_a_rate_that_works_is_found_and_works():
    cfg = _cfg(6120)
    rate = reach_rate_hz(cfg, lambda t: tip_target_m(cfg, t), cfg.reference.duration_s)
    assert rate == 2500.0
    fast = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, rate_hz=rate))
    _, tracker, r = _problem(fast)
    assert tracker.solve(r, tolerance=1e-6, max_iterations=50).report.converged


def test_the_cli_refuses_with_exit_78_naming_a_rate(tmp_path, capsys):
    out = tmp_path / "x.schedule"
    args = ["design", "--out", str(out), "--quiet", "--set", "reference.rpm=6000",
            "--set", "reference.lobes=8", "--set", 'reference.sync="angle"',
            "--set", "reference.duration_s=0.2", "--set", "reference.ramp_s=0.03"]
    assert main(args) == 78
    err = capsys.readouterr().err
    assert "out of the actuator's reach at loop.rate_hz = 2000" in err
    # (with can.fd = true if the classic bus cannot carry 2.5 kHz and the SpindleAngle frame)
    assert re.search(r"loop.rate_hz = 2500( with can.fd = true \(classic CAN cannot carry "
                     r"it\))? reaches it", err) and not out.exists()


@pytest.mark.parametrize("f_hz, rate_hz", [(701.3, 2000.0), (784.0, 2000.0),
                                           (816.0, 3000.0), (310.7, 1000.0)])
def test_the_pull_the_samples_need_is_the_hold_s_frequency_response(f_hz, rate_hz):
    """Independent closed form: a steady r = s/2 (1 − cos 2πft) needs, at the samples, the
    force s/2 / H(1) − s/2 / |H(e^{j2πf/fs})|·cos(...), H the hold-matched discrete rod's
    transfer function C (zI − Φ)⁻¹ (Γ0 + z Γ1): its trough over many periods (the samples
    drift in phase) is s/2 (1/H(1) − 1/|H|) to 0.5 %."""
    cfg = load_config()
    model = SampledTransducer.from_config(cfg, 1.0 / rate_hz)     # the rod at that rate
    d = model.disc
    n = d.Phi.shape[0]

    def H(z):
        return d.C @ np.linalg.solve(z * np.eye(n) - d.Phi, d.Gamma0 + z * d.Gamma1)

    half = 50e-6
    t = np.arange(int(0.3 * rate_hz) + 1) / rate_hz
    ramp = np.clip(t / 0.05, 0.0, 1.0)
    r = half * (1 - np.cos(2 * np.pi * f_hz * t)) * ramp ** 2 * (3 - 2 * ramp)
    tracker = NonlinearTracker(model, Weights(cfg.design.Q, cfg.design.R, 1e6))
    F = tracker.required_force_N(r)
    steady = (t > 0.1) & (t < 0.25)
    want = half / H(1.0).real - half / abs(H(np.exp(2j * np.pi * f_hz / rate_hz)))
    assert np.min(F[steady]) == pytest.approx(want, rel=5e-3)
