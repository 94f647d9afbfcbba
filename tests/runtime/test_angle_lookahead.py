"""The angle-synchronous look-ahead by columns: `AnglePlayback.u_ahead_many` and
`AngleLearner.corrections_at` against the per-point rows / `correction_at` they replace
(the 24 FD look-ahead setpoints were 22 row lookups a cycle, ~70 µs of a 2 kHz cycle)."""

import copy
import math

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.design.playback import COL, OrbitTable, RampTable
from rtctl.learning import learner_from_config
from rtctl.runtime.angle_playback import DONE, ORBIT, RAMP_IN, RAMP_OUT, AnglePlayback

N_AHEAD = 24
PERIOD_NS = 500_000


@pytest.fixture(scope="module")
def cfg():
    return load_config(sets=["reference.duration_s=0.3"])


@pytest.fixture(scope="module")
def sched(cfg):
    return design_schedule(cfg)


def _playback(cfg, sched) -> AnglePlayback:
    ref = cfg.reference
    return AnglePlayback(sched, encoder_counts=65536, revolution_wrap=256, rpm=ref.rpm,
                         duration_s=ref.duration_s)


def _row_ahead(pb: AnglePlayback, t_ns: int, i: int) -> float:
    """u*_{j+i} point by point: the row's u_next2 for i = 2, else u_next of the row
    `at_cycle` gives i − 1 cycles on (on a copy: the playback itself keeps its state)."""
    if i == 2:
        return pb.row[COL["u_next2_A_per_m"]]
    return copy.copy(pb).at_cycle(t_ns + (i - 1) * PERIOD_NS)[COL["u_next_A_per_m"]]


def _feed(pb: AnglePlayback, speed_ratio: float, k_end: int, counts: int = 65536) -> None:
    """Encoder samples of a spindle at speed_ratio × nominal, one per period up to k_end."""
    omega = pb.omega0 * speed_ratio
    for k in range(max(0, k_end - 20), k_end + 1):
        theta = omega * k * PERIOD_NS * 1e-9
        rev = int(theta // (2 * math.pi))
        count = int((theta / (2 * math.pi) - rev) * counts)
        pb.sample(count, rev % 256, k * PERIOD_NS)


@pytest.mark.parametrize("speed_ratio", [1.0, 0.985, 1.02])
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


def test_an_unknown_angle_gives_unknown_setpoints(cfg, sched):
    """A NaN angle (no speed yet) is a NaN look-ahead, as the row is (the supervisor's
    non-finite check faults on it), never an index error."""
    pb = _playback(cfg, sched)
    pb.phi, pb.sigma, pb.row = math.nan, math.nan, [math.nan] * 64
    assert all(math.isnan(u) for u in pb.u_ahead_many(N_AHEAD))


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


def test_the_learner_s_corrections_at_once_equal_its_points(cfg, sched):
    learner = learner_from_config(cfg, sched)
    rng = np.random.default_rng(17)
    learner.table[:] = rng.normal(scale=50.0, size=learner.table.size)
    learner._tab = learner.table.tolist()
    phis = np.concatenate([rng.uniform(-20.0, 200.0, 300), [0.0, 2 * math.pi, -1e-13]])
    for w in (0.0, 0.4, 1.0):
        np.testing.assert_allclose(learner.corrections_at(phis.tolist(), w),
                                   [learner.correction_at(p, w) for p in phis],
                                   rtol=1e-12, atol=1e-9)
