"""The compiled angle core (`rtctl/runtime/anglecore/`) against its Python references, bit
for bit: the spindle tracker, the rows of the orbit and the ramps, a cycle's row, the
per-revolution learner's bins, and whole lockstep sessions. Equality is exact (`==`, NaN where
NaN): the C keeps the Python's order of operations and is built without fused multiply-adds,
so a difference in the last bit is a bug, not a tolerance.

Without a C compiler at install the core is not built and these tests skip, saying so; CI
(RTCTL_CI=1) builds it, and there a missing core is a failure."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

import rtctl.runtime.compiled as compiled
from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.design.playback import COL, OrbitTable, RampTable
from rtctl.learning import learner_from_config
from rtctl.logtools.truth_reader import read_truth_log
from rtctl.recording.reader import read_cycles
from rtctl.runtime.angle_playback import AnglePlaybackC, AnglePlaybackPy, make_playback
from rtctl.runtime.learner import AngleLearner, AngleLearnerC
from rtctl.runtime.spindle import SpindleTracker
from rtctl.sim.session import run_lockstep

if compiled.core is None:
    if os.environ.get("RTCTL_CI"):
        raise RuntimeError(f"CI builds the compiled angle core: {compiled.UNAVAILABLE}")
    pytest.skip(compiled.UNAVAILABLE, allow_module_level=True)

core = compiled.core
TWO_PI = 2.0 * math.pi
PERIOD_NS = 500_000


def _same(a, b) -> bool:
    """Equal floats (or sequences of them), NaN equal to NaN."""
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b or (a != a and b != b)


@pytest.mark.parametrize("counts, wrap", [(65536, 16), (4096, 256), (1 << 20, 16)])
def test_the_tracker_is_its_python_twin(counts, wrap):
    """Uneven periods, repeated samples, revolution wraps, backward steps of the counter,
    maps that step, a reset: every return, speed and extrapolation the same."""
    rng = np.random.default_rng(41)
    c, py = core.Tracker(counts, wrap), SpindleTracker(counts, wrap)
    for _ in range(2):
        theta, t, m = rng.uniform(0, 40.0), int(rng.integers(0, 10**9)), 0
        for _k in range(400):
            step = rng.choice([0, PERIOD_NS, PERIOD_NS + int(rng.integers(-9000, 9000))],
                              p=[0.05, 0.6, 0.35])
            t += int(step)
            theta += TWO_PI * 50.0 * step * 1e-9 * rng.uniform(0.97, 1.03)
            if rng.random() < 0.02:
                theta -= 1e-3                        # the counter steps back a little
            if rng.random() < 0.05:
                m += int(rng.integers(-150_000, 150_000))
            rev = math.floor(theta / TWO_PI)
            cnt = int((theta / TWO_PI - rev) * counts)
            args = (cnt, rev % wrap, t, m)
            assert _same(c.sample(*args), py.sample(*args))
            assert _same(c.omega, py.omega) and c.known == py.known
            assert (c._t_ns, c._map_ns) == (py._t_ns, py._map_ns)
            ahead = t + int(rng.integers(-PERIOD_NS, 3 * PERIOD_NS))
            assert _same(c.angle_at(ahead), py.angle_at(ahead))
        c.reset()
        py.reset()
        assert not c.known and _same(c._theta, py._theta)
    with pytest.raises(TypeError):
        c.sample(1.5, 0, 0)                          # an instant in ns is an integer


@pytest.mark.parametrize("sections", [1, 3])
def test_the_rows_are_their_python_twins(sections):
    """Random tables (seeded): the orbit's row at angles around and beyond the wrap, speeds
    across the band, axial positions below, between and beyond the sections; the ramps below,
    inside and beyond their ends; unknown angles (NaN, ±inf) a row of NaN."""
    rng = np.random.default_rng(43)
    width = COL["du_ff_next_A_per_m"] + 1 + 8
    tab = OrbitTable(rng.normal(size=(sections, 36, 3, width)),
                     np.linspace(0.0, 0.02, sections), 0.02)
    ramp_in = RampTable(rng.normal(size=(30, 3, width)), 0.05)
    ramp_out = RampTable(rng.normal(size=(17, 3, width)), 0.07)
    p = core.Player()
    p._setup(core.Tracker(65536, 16), tab._hot, tab._z[:tab._n_sec], tab._per_rad,
             ramp_in._hot, ramp_in.step_rad, ramp_out._hot, ramp_out.step_rad,
             1.0, 0.0, 300.0, 5e-4, 0.02, 1.0)
    th = [*rng.uniform(-4 * math.pi, 12 * math.pi, 300), 0.0, TWO_PI, TWO_PI - 1e-15, -1e-15,
          -0.0, 1e6, math.nan, math.inf, -math.inf]
    zz = [*rng.uniform(-0.005, 0.025, len(th) - 3), 0.0, 0.01, 0.02]
    phi = [*rng.uniform(-0.5, 2.0, 300), 0.0, 29 * 0.05, 16 * 0.07, 1e3, 1e300, math.nan,
           math.inf, -math.inf]
    for sigma in (0.98, 1.0, 1.013):
        for a, z in zip(th, zz, strict=True):
            assert _same(p._orbit_hot(a, sigma, z), tab.hot_at(a, sigma, z)), (a, z, sigma)
        for q in phi:
            assert _same(p._ramp_hot(False, q, sigma), ramp_in.hot_at(q, sigma)), (q, sigma)
            assert _same(p._ramp_hot(True, q, sigma), ramp_out.hot_at(q, sigma)), (q, sigma)


def _feed(pbs, theta: float, t_ns: int, counts: int = 65536) -> None:
    rev = math.floor(theta / TWO_PI)
    for pb in pbs:
        pb.sample(int((theta / TWO_PI - rev) * counts), rev % 256, t_ns)


@pytest.mark.parametrize("speed_ratio", [1.0, 0.985, 1.0195, 1.05])
def test_a_cycle_s_row_is_its_python_twin(cfg, sched, speed_ratio):
    """A part played from before its start to past its end (ramp-in, the orbit, ramp-out,
    done), at speeds inside and outside the band (no row then), late cycles included: the
    same rows, angles, phases and steps."""
    kw = dict(encoder_counts=65536, revolution_wrap=256, rpm=cfg.reference.rpm,
              duration_s=cfg.reference.duration_s)
    c, py = make_playback(sched, **kw), make_playback(sched, compiled=False, **kw)
    assert (type(c), type(py)) == (AnglePlaybackC, AnglePlaybackPy)
    w = TWO_PI * cfg.reference.rpm / 60.0 * speed_ratio
    rng = np.random.default_rng(47)
    theta = 1.3
    for k in range(40):
        _feed((c, py), theta + w * k * PERIOD_NS * 1e-9, k * PERIOD_NS)
    c.start(40 * PERIOD_NS)
    py.start(40 * PERIOD_NS)
    assert _same(c.theta0, py.theta0)
    phases = set()
    for k in range(40, 40 + int(0.5 / (PERIOD_NS * 1e-9))):
        _feed((c, py), theta + w * k * PERIOD_NS * 1e-9, k * PERIOD_NS)
        t = k * PERIOD_NS + int(rng.integers(0, 80_000))     # a cycle's lateness
        a, b = c.at_cycle(t), py.at_cycle(t)
        assert _same(a, b), k
        if a is None:
            continue
        assert (c.phase, c.row) == (py.phase, py.row) or _same(c.row, py.row)
        assert _same([c.phi, c.sigma, c.step_rad], [py.phi, py.sigma, py.step_rad])
        for n in (1, 2, 24):
            assert _same(c.u_ahead_many(n), py.u_ahead_many(n)), (k, n)
            # the current setpoints: with and without the learner's corrections, limits that
            # clip some and none, a NaN correction (it must stay NaN, not clip)
            corr = tuple(rng.normal(0.0, 300.0, n + 1))
            if k % 7 == 0:
                corr = corr[:-1] + (math.nan,)
            for cs, du, lim in (((), 5.0, 1e9), (corr, -40.0, 0.6), (corr, 0.0, 1e9)):
                args = (n, cs, du, 1.1e4, lim)
                assert _same(c.currents_ahead(*args), py.currents_ahead(*args)), (k, n, lim)
        assert c.learning_weight() == py.learning_weight()
        phases.add(c.phase)
    if abs(speed_ratio - 1.0) <= sched.meta["orbit"]["rpm_band"]:
        assert phases == {0, 1, 2, 3}                # every phase was played
        c.phi = py.phi = math.nan                    # an unknown angle: NaN, not a crash
        assert _same(c.u_ahead_many(5), py.u_ahead_many(5)) and c.u_ahead_many(0) == []
        assert all(math.isnan(v) for v in c.u_ahead_many(5)[1:])
        a = (5, (0.0,) * 6, 1.0, 1.1e4, 1.0)
        assert _same(c.currents_ahead(*a), py.currents_ahead(*a))
    else:
        assert not phases                            # outside the band: never a row


def test_the_learner_s_bins_are_their_python_twin(cfg, sched):
    """Eight revolutions at an uneven speed (seeded) with missing samples, a NaN, a jump that
    restarts the revolution, the bins' weighted means and the updates they make, a freeze: the
    same tables, errors, bins and corrections at every step."""
    c = learner_from_config(cfg, sched)
    py = learner_from_config(cfg, sched, compiled=False)
    assert (type(c), type(py)) == (AngleLearnerC, AngleLearner)
    rng = np.random.default_rng(53)
    n = c.table.size
    step0 = TWO_PI / n * 0.9
    phi = 0.3
    gaps = {n, n + 1, 7 * n}                           # missing samples
    for cyc in range(int(8.5 * n / 0.9)):
        phi += step0 * rng.uniform(0.9, 1.1)
        if cyc == 3 * n:
            phi += 5 * TWO_PI / n                      # a jump: the revolution restarts
        r = 1e-6 * math.sin(3 * phi)
        y = None if cyc in gaps else r - rng.normal(scale=2e-7)
        if cyc == 5 * n:
            y = math.nan
        c.observe_at(phi, r, y)
        py.observe_at(phi, r, y)
        assert c.updates == py.updates
        assert _same(c._acc, py._acc) and _same(c._wsum, py._wsum)
        assert _same([c._x0, c._x1, c._last_x], [py._x0, py._x1, py._last_x])
        assert (c._rev, c._whole) == (py._rev, py._whole)
        wgt = float(rng.choice([0.0, 0.5, 1.0]))
        assert _same(c.corrections_ahead(phi, step0, 9, wgt),
                     py.corrections_ahead(phi, step0, 9, wgt))
    assert c.updates >= 3
    assert np.array_equal(c.table, py.table) and np.array_equal(c.error, py.error)
    assert _same(c._tab, py._tab)
    for q in [*rng.uniform(-20.0, 200.0, 50), 0.0, -1e-300, TWO_PI]:
        assert _same(c.correction_at(q, 0.7), py.correction_at(q, 0.7))
    assert _same(c.corrections_ahead(math.nan, step0, 3), py.corrections_ahead(math.nan,
                                                                               step0, 3))
    c.freeze()
    py.freeze()
    c.observe_at(phi + step0, 0.0, 1e-6)
    py.observe_at(phi + step0, 0.0, 1e-6)
    assert _same(c._acc, py._acc) and c.frozen and py.frozen


@pytest.mark.parametrize("sets", [
    [],
    ["plant_sim.spindle_speed_error=0.007", "plant_sim.spindle_wander=0.005",
     "plant_sim.spindle_runout_m=1e-6"],
    ["can.fd=true", "actuator.lookahead_cycles=8", "plant_sim.spindle_speed_error=-0.01"],
])
def test_a_session_is_the_same_on_either_core(tmp_path, monkeypatch, sets):
    """Lockstep sessions with learning (0.4 s) on the compiled core and on the Python one:
    every cycle's command, estimate, correction and the truth's tip the same."""
    cfg = load_config(sets=["reference.duration_s=0.4", *sets])
    sched = design_schedule(cfg)
    runs = []
    for use in (True, False):
        if not use:
            monkeypatch.setattr(compiled, "core", None)
        learner = learner_from_config(cfg, sched)
        res = run_lockstep(cfg, sched, tmp_path / str(use), controller="nonlinear-lqg",
                           learning=learner)
        assert isinstance(learner, AngleLearnerC if use else AngleLearner)
        runs.append((res, learner))
    (a, la), (b, lb) = runs
    ca, cb = read_cycles(a.controller_log).cycles, read_cycles(b.controller_log).cycles
    assert len(ca) > 700 and ca.dtype == cb.dtype
    for name in ca.dtype.names:
        if name != "compute_ns":                     # the machine's own timing
            assert np.array_equal(ca[name], cb[name], equal_nan=True), name
    ta, tb = read_truth_log(a.truth_log).records, read_truth_log(b.truth_log).records
    assert len(ta) == len(tb) > 700
    for name in ta.dtype.names:
        assert np.array_equal(ta[name], tb[name], equal_nan=True), name
    assert np.array_equal(la.table, lb.table) and la.updates == lb.updates > 0


def test_a_core_used_before_it_is_set_up_raises_instead_of_crashing():
    """The types are only half-built until `_setup` / `_alloc_bins`: every per-cycle call
    says so (RuntimeError), none reads unset memory."""
    p, b = core.Player(), core.Bins()
    for call in (lambda: p.at_cycle(0), lambda: p.u_ahead_many(3),
                 lambda: p.currents_ahead(3, (), 0.0, 1.0, 1.0), lambda: p._orbit_hot(0.0, 1.0),
                 lambda: p._ramp_hot(True, 0.0, 1.0), lambda: b.corrections_ahead(0.0, 0.1, 3),
                 lambda: b.observe_at(0.0, 0.0, 0.0), lambda: b.refresh_table()):
        with pytest.raises(RuntimeError):
            call()
    del p.row
    assert p.u_ahead_many(0) == [] and p.currents_ahead(0, (), 0.0, 1.0, 1.0) == ()
    with pytest.raises(ValueError):
        core.Tracker(0, 16)
