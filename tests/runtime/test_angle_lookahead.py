"""The angle-synchronous look-ahead by columns: `AnglePlayback.u_ahead_many` and
`AngleLearner.corrections_at` against the per-point rows / `correction_at` they replace
(the 24 FD look-ahead setpoints were 22 row lookups a cycle, ~70 µs of a 2 kHz cycle)."""

import math

import numpy as np
import pytest

from rtctl.design.playback import COL, HOT_I, OrbitTable, RampTable, hot_columns
from rtctl.learning import learner_from_config
from rtctl.runtime.angle_playback import (
    DONE,
    ORBIT,
    RAMP_IN,
    RAMP_OUT,
    AnglePlayback,
    make_playback,
)

N_AHEAD = 24
PERIOD_NS = 500_000


def _playback(cfg, sched, compiled: bool = True) -> AnglePlayback:
    ref = cfg.reference
    return make_playback(sched, encoder_counts=65536, revolution_wrap=256, rpm=ref.rpm,
                         duration_s=ref.duration_s, compiled=compiled)


def _row_ahead(pb: AnglePlayback, t_ns: int, i: int) -> float:
    """u*_{j+i} point by point: the row's u_next2 for i = 2, else u_next of the row
    `at_cycle` gives i − 1 cycles on (what it moves is put back: the playback keeps its
    state)."""
    if i == 2:
        return pb.row[HOT_I["u_next2_A_per_m"]]
    keep = [getattr(pb, a) for a in _MOVED]
    u = pb.at_cycle(t_ns + (i - 1) * PERIOD_NS)[HOT_I["u_next_A_per_m"]]
    for a, v in zip(_MOVED, keep, strict=True):
        setattr(pb, a, v)
    return u


#: What `at_cycle` sets.
_MOVED = ("phase", "phi", "sigma", "step_rad", "row")


def _feed(pb: AnglePlayback, speed_ratio: float, k_end: int, counts: int = 65536) -> None:
    """Encoder samples of a spindle at speed_ratio × nominal, one per period up to k_end."""
    omega = pb.omega0 * speed_ratio
    for k in range(max(0, k_end - 20), k_end + 1):
        theta = omega * k * PERIOD_NS * 1e-9
        rev = int(theta // (2 * math.pi))
        count = int((theta / (2 * math.pi) - rev) * counts)
        pb.sample(count, rev % 256, k * PERIOD_NS)


@pytest.mark.parametrize("speed_ratio", [1.0, 0.985, 1.0195])
def test_the_look_ahead_at_once_equals_the_rows_point_by_point(cfg, sched, speed_ratio):
    """Every phase (ramp-in, the switch to the orbit, the orbit, the ramp-out, done) and
    every boundary inside one look-ahead window: the same u* as the rows point by point."""
    pb = _playback(cfg, sched)
    _feed(pb, speed_ratio, 40)
    pb.start(40 * PERIOD_NS)
    seen = set()
    boundaries = 0
    for k in range(41, 41 + int(0.6 / (PERIOD_NS * 1e-9)), 3):
        _feed(pb, speed_ratio, k)
        t = k * PERIOD_NS
        pb.at_cycle(t)
        seen.add(pb.phase)
        phase, phi = pb.phase, pb.phi
        many = pb.u_ahead_many(N_AHEAD)
        assert (pb.phase, pb.phi) == (phase, phi)          # a look-ahead moves nothing
        one = [_row_ahead(pb, t, i) for i in range(2, N_AHEAD + 2)]
        assert len(many) == N_AHEAD
        scale = max(1.0, max(abs(u) for u in one))
        np.testing.assert_allclose(many, one, rtol=0, atol=1e-9 * scale)
        phis = pb.phis_ahead(N_AHEAD)
        np.testing.assert_allclose(phis, [pb.phi_ahead(i) for i in range(2, N_AHEAD + 2)],
                                   rtol=1e-15, atol=1e-12)
        lo, hi = phis[0], phis[-1]
        boundaries += (lo < pb.pb.phi_switch_rad <= hi) or (lo < pb.phi_out <= hi)
    assert seen == {RAMP_IN, ORBIT, RAMP_OUT, DONE}
    assert boundaries >= 2


@pytest.mark.parametrize("compiled", [True, False])
def test_the_look_ahead_currents_are_the_fields_over_the_turns_clamped(cfg, sched, compiled):
    """`currents_ahead`: (u* + the learned correction of the same instant + the held
    feedback) / turns, clamped to ±limit (numpy's clip as the independent reference); no
    corrections added when the learner gave none (a shorter sequence)."""
    pb = _playback(cfg, sched, compiled)
    _feed(pb, 1.0, 40)
    pb.start(40 * PERIOD_NS)
    rng = np.random.default_rng(19)
    turns = cfg.actuator.turns_per_m
    clipped = inside = 0
    for k in range(41, 41 + int(0.4 / (PERIOD_NS * 1e-9)), 7):
        _feed(pb, 1.0, k)
        pb.at_cycle(k * PERIOD_NS)
        u = np.array(pb.u_ahead_many(N_AHEAD))
        corr = rng.normal(0.0, 0.05 * max(1.0, float(np.max(np.abs(u)))), N_AHEAD + 1)
        du = float(rng.normal(0.0, 100.0))
        lim = float(np.median(np.abs(u))) / turns          # about half of them clip
        got = np.array(pb.currents_ahead(N_AHEAD, tuple(corr), du, turns, lim))
        want = np.clip((u + corr[1:] + du) / turns, -lim, lim)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
        bare = np.array(pb.currents_ahead(N_AHEAD, (), du, turns, lim))
        np.testing.assert_allclose(bare, np.clip((u + du) / turns, -lim, lim), rtol=1e-12,
                                   atol=1e-15)
        clipped += int(np.sum(np.abs(got) == lim))
        inside += int(np.sum(np.abs(got) < lim))
    assert clipped > 0 and inside > 0


def test_an_unknown_angle_gives_unknown_setpoints(cfg, sched):
    """A NaN angle (no speed yet) is a NaN look-ahead, as the row is (the supervisor's
    non-finite check faults on it), never an index error."""
    pb = _playback(cfg, sched)
    pb.phi, pb.sigma, pb.row = math.nan, math.nan, (math.nan,) * len(HOT_I)
    assert all(math.isnan(u) for u in pb.u_ahead_many(N_AHEAD))
    assert all(math.isnan(a) for a in pb.currents_ahead(N_AHEAD, (), 0.0, 1e4, 1.0))


@pytest.mark.parametrize("sections", [1, 3])
def test_a_column_of_the_orbit_table_equals_its_rows(sections):
    """Random tables (seeded), angles around the wrap, speeds across the band, axial
    positions below, between and beyond the sections."""
    rng = np.random.default_rng(15)
    coeffs = rng.normal(size=(sections, 36, 3, 14))
    z = np.linspace(0.0, 0.02, sections)
    tab = OrbitTable(coeffs, z, 0.02)
    th = np.concatenate([rng.uniform(-4 * math.pi, 12 * math.pi, 200),
                         [0.0, 2 * math.pi, 2 * math.pi - 1e-15, -1e-15]])
    zz = rng.uniform(-0.005, 0.025, th.size)
    for sigma in (0.98, 1.0, 1.013):
        for col in (0, COL["u_next_A_per_m"], 13):
            got = tab.column_at(th.tolist(), sigma, zz.tolist(), col)
            want = [tab.at(a, sigma, b)[col] for a, b in zip(th, zz, strict=True)]
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_a_column_of_a_ramp_table_equals_its_rows():
    rng = np.random.default_rng(16)
    tab = RampTable(rng.normal(size=(30, 3, 10)), 0.05)
    phi = np.concatenate([rng.uniform(-0.5, 2.0, 200), [0.0, 29 * 0.05, 1e3]])
    for sigma in (0.98, 1.0, 1.02):
        got = tab.column_at(phi.tolist(), sigma, 3)
        want = [tab.at(p, sigma)[3] for p in phi]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("sections", [1, 3])
def test_the_loop_s_hot_values_equal_the_rows_they_come_from(sections):
    """`hot_at` (the per-cycle lookup, plain floats) against the row `at` gives, at its
    `HOT` columns: random tables (seeded) of rows with four rod states, angles around the
    wrap, speeds across the band, axial positions below, between and beyond the sections;
    the ramps below, inside and beyond their ends; an unknown angle is a row of NaN."""
    rng = np.random.default_rng(18)
    width = COL["du_ff_next_A_per_m"] + 1 + 8
    cols = hot_columns(width)
    assert cols[-2:] == [width - 5, width - 1]          # x* tip position and velocity
    tab = OrbitTable(rng.normal(size=(sections, 36, 3, width)),
                     np.linspace(0.0, 0.02, sections), 0.02)
    ramp = RampTable(rng.normal(size=(30, 3, width)), 0.05)
    th = np.concatenate([rng.uniform(-4 * math.pi, 12 * math.pi, 200),
                         [0.0, 2 * math.pi, 2 * math.pi - 1e-15, -1e-15]])
    zz = rng.uniform(-0.005, 0.025, th.size)
    phi = np.concatenate([rng.uniform(-0.5, 2.0, 200), [0.0, 29 * 0.05, 1e3]])
    for sigma in (0.98, 1.0, 1.013):
        got = [tab.hot_at(a, sigma, b) for a, b in zip(th, zz, strict=True)]
        want = [tab.at(a, sigma, b)[cols] for a, b in zip(th, zz, strict=True)]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        got = [ramp.hot_at(p, sigma) for p in phi]
        want = [ramp.at(p, sigma)[cols] for p in phi]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert all(math.isnan(v) for v in tab.hot_at(math.nan, 1.0, 0.0))
    assert all(math.isnan(v) for v in ramp.hot_at(math.inf, 1.0))


def test_the_learner_s_corrections_at_once_equal_its_points(cfg, sched):
    learner = learner_from_config(cfg, sched)
    rng = np.random.default_rng(17)
    learner.table[:] = rng.normal(scale=50.0, size=learner.table.size)
    learner.refresh_table()
    phis = np.concatenate([rng.uniform(-20.0, 200.0, 300), [0.0, 2 * math.pi, -1e-13]])
    for w in (0.0, 0.4, 1.0):
        np.testing.assert_allclose(learner.corrections_at(phis.tolist(), w),
                                   [learner.correction_at(p, w) for p in phis],
                                   rtol=1e-12, atol=1e-9)


def test_the_learner_s_corrections_ahead_equal_its_points(cfg, sched):
    """The setpoint's correction and its look-ahead's in one call (`corrections_ahead`)
    against `correction_at` at φ + i·step, across the table's wrap and at whole revolutions."""
    learner = learner_from_config(cfg, sched)
    rng = np.random.default_rng(19)
    learner.table[:] = rng.normal(scale=50.0, size=learner.table.size)
    learner.refresh_table()
    n = learner.table.size
    step = 2 * math.pi / n * 0.83
    for phi in [*rng.uniform(-20.0, 200.0, 50), 2 * math.pi - step, -step, 0.0]:
        for w in (0.0, 0.7, 1.0):
            np.testing.assert_allclose(learner.corrections_ahead(phi, step, 9, w),
                                       [learner.correction_at(phi + i * step, w)
                                        for i in range(1, 10)], rtol=1e-12, atol=1e-9)
    # an angle that rounds to a whole revolution reads bin 0, not past the table
    assert learner.correction_at(-1e-300) == pytest.approx(learner.table[0], abs=1e-9)


def test_the_learner_bins_a_revolution_as_its_weighted_means(cfg, sched):
    """`observe_at` over one whole revolution at an uneven speed (seeded), then one cycle of
    the next: the revolution's error table is each bin's weighted mean of the errors (linear
    weights to the two neighbouring bins, bin N being bin 0), computed here independently;
    a gap (an angle jump of more than two bins) restarts the revolution, and the next
    revolution's start is learned only after a whole one."""
    learner = learner_from_config(cfg, sched)
    n = learner.table.size
    rng = np.random.default_rng(20)
    x = np.cumsum(rng.uniform(0.3, 1.2, 4 * n))           # bin positions, rising
    x = x[x < n]
    x = np.concatenate([[0.0], x])
    e = rng.normal(scale=1e-7, size=x.size)
    per_bin = 2 * math.pi / n
    for xi, ei in zip(x, e, strict=True):
        learner.observe_at(xi * per_bin, 0.0, -ei)          # e = r − y
    assert learner.updates == 0
    learner.observe_at((n + 0.1) * per_bin, 0.0, 0.0)      # the next revolution begins
    assert learner.updates == 1
    i = np.floor(x).astype(int)
    f = x - i
    acc = np.bincount(i % n, (1 - f) * e, n) + np.bincount((i + 1) % n, f * e, n)
    wsum = np.bincount(i % n, 1 - f, n) + np.bincount((i + 1) % n, f, n)
    assert np.all(wsum > 0)
    np.testing.assert_allclose(learner.error, acc / wsum, rtol=1e-9, atol=1e-18)
    # a gap: the revolution restarts part-way, so its end teaches nothing
    learner.observe_at((n + 5.0) * per_bin, 0.0, 0.0)
    for xi in np.arange(n + 5.5, 2 * n, 0.9):
        learner.observe_at(xi * per_bin, 0.0, 1e-7)
    learner.observe_at((2 * n + 0.2) * per_bin, 0.0, 0.0)
    assert learner.updates == 1
    # no sample (None) or a non-finite one restarts it as well
    learner.observe_at((2 * n + 0.5) * per_bin, 0.0, None)
    learner.observe_at((2 * n + 0.9) * per_bin, 0.0, math.nan)
    assert learner._rev is None


def test_a_speed_outside_the_band_gives_no_row_and_moves_nothing(cfg, sched):
    """`at_cycle` outside 1 ± reference.rpm_band (and before any speed) returns None and
    leaves the phase, the angle and the row as they were; inside it plays."""
    pb = _playback(cfg, sched)
    assert pb.at_cycle(0) is None and not pb.in_band()      # no samples yet
    band = cfg.reference.rpm_band
    _feed(pb, 1.0, 40)
    pb.start(40 * PERIOD_NS)
    row = pb.at_cycle(41 * PERIOD_NS)
    assert row is not None and pb.in_band()
    before = (pb.phase, pb.phi, pb.row)
    for ratio in (1.0 + 1.3 * band, 1.0 - 1.3 * band):
        fresh = _playback(cfg, sched)
        _feed(fresh, ratio, 40)
        fresh.start(40 * PERIOD_NS)
        assert not fresh.in_band()
        assert fresh.at_cycle(41 * PERIOD_NS) is None
        assert fresh.row == () and math.isnan(fresh.phi)
    assert (pb.phase, pb.phi, pb.row) == before


def test_the_learner_s_corrections_at_an_unknown_angle_are_unknown(cfg, sched):
    """NaN (the supervisor's non-finite check faults on it), never an exception in a cycle."""
    learner = learner_from_config(cfg, sched)
    out = learner.corrections_ahead(math.nan, 0.1, 3, 1.0)
    assert len(out) == 3 and all(math.isnan(c) for c in out)
    assert learner.corrections_ahead(1.0, math.inf, 2, 0.0) == [0.0, 0.0]   # faded out
