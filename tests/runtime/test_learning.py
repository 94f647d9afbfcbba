"""Repetitive learner: filter, update law vs its stability factors, bookkeeping, start-up
check, companion file, and lockstep sessions (convergence under mismatch, no harm without).

One short schedule (0.3 s, ramps 0.03 s: 12 revolutions of 40 samples, 24 lobes of N = 20) is
designed once for the module; the plant's mismatch lives in plant_sim, so it is shared. It is
a time schedule (reference.sync = "time" pinned): this module is the per-lobe time learner's
(RepetitiveLearner, indexed by the schedule's sample); under the default angle sync the loop
plays an orbit schedule with the per-revolution AngleLearner instead.
"""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.config import ConfigError, load_config
from rtctl.design.pipeline import design_schedule
from rtctl.design.schedule import Schedule, ScheduleError
from rtctl.learning import (
    LearningError,
    LearningTableError,
    RepetitiveLearner,
    check_stability,
    design_learning,
    learner_from_config,
    load_table,
    loop_response,
    save_table,
    stability_report,
    table_path,
    update_table,
    zero_phase_lowpass,
)
from rtctl.recording.reader import read_session
from rtctl.recording.record import LoopState
from rtctl.sim.run import session_report
from rtctl.sim.session import run_lockstep

BASE = ["reference.duration_s=0.3", "reference.ramp_s=0.03", "reference.sync=time"]
#: The hard signs of the 10 % case: the truth has less gain (χ_m, M0 low) and a stiffer load
#: (kL, cD high): the largest schedule error of the 16 sign choices (~11 µm open loop).
HARD = ["plant_sim.mismatch.chi_m=0.9", "plant_sim.mismatch.M0=0.9",
        "plant_sim.mismatch.kL=1.1", "plant_sim.mismatch.cD=1.1"]
NOISE = ["plant_sim.sensor_noise_m=2e-7", "plant_sim.seed=7"]


def cfg_with(*sets: str):
    return load_config(None, BASE + list(sets))


@pytest.fixture(scope="module")
def sched() -> Schedule:
    return design_schedule(cfg_with())


@pytest.fixture(scope="module")
def design(sched):
    return design_learning(cfg_with(), sched)


# ---------------------------------------------------------------------------- blocks
def test_lowpass_is_zero_phase_unit_dc_half_at_cutoff():
    q = zero_phase_lowpass(20, 2000.0, 400.0)
    assert q.shape == (11,) and q.dtype == float          # real: no phase at all
    assert q[0] == 1.0 and q[4] == pytest.approx(0.5) and q[-1] < 1e-9
    assert np.all(np.diff(q) <= 0) and np.all((q >= 0) & (q <= 1))
    assert np.all(zero_phase_lowpass(20, 2000.0, 5000.0) == 1.0)


def test_update_with_zero_error_filters_the_table_without_phase_shift(design):
    n = design.period_samples
    i = np.arange(n)
    force = 300.0 * np.cos(2 * np.pi * i / n + 0.4)
    out = update_table(design, force / design.g_N_per_A_per_m, np.zeros(n))
    np.testing.assert_allclose(out * design.g_N_per_A_per_m, design.q[1] * force, atol=1e-9)


def test_update_law_contracts_each_harmonic_by_its_stability_factor(sched, design):
    """Periodic steady state of the linear loop: E_{p+1} − E_ss = (q − learn·T) (E_p − E_ss)."""
    n, k = design.period_samples, np.arange(design.period_samples // 2 + 1)
    z = np.exp(2j * np.pi * k / n)
    i = np.arange(n)
    e_base = 3e-6 * np.cos(2 * np.pi * i / n + 0.3) + 1e-6 * np.sin(4 * np.pi * i / n)
    rep = stability_report(design, sched)
    for gamma in (0.7, 1.0, 1.3):
        T = loop_response(sched, z, gamma, feedback=True, j=design.learn_first)
        c = np.zeros(n)
        spectra = []
        for _ in range(25):
            e = np.fft.irfft(np.fft.rfft(e_base) - T * np.fft.rfft(design.g_N_per_A_per_m * c),
                             n=n)
            spectra.append(np.fft.rfft(e))
            c = update_table(design, c, e)
        E = np.array(spectra)
        d = np.abs(np.diff(E, axis=0))[:, 1:3]              # harmonics 1 and 2
        ratio = d[1:] / d[:-1]
        factor = np.abs(design.q - design.learn * T)[1:3]
        np.testing.assert_allclose(ratio, np.broadcast_to(factor, ratio.shape), rtol=1e-6)
        assert np.all(factor <= rep.factor[1:3] + 1e-12)
        assert np.sqrt(np.mean(e * e)) < 0.02 * np.sqrt(np.mean(e_base ** 2))


def test_in_loop_matvec_update_equals_the_fft_form(design):
    rng = np.random.default_rng(5)
    lr = RepetitiveLearner(design, rng.normal(0, 300, design.period_samples))
    lr.error[:] = rng.normal(0, 2e-6, design.period_samples)
    expected = update_table(design, lr.table.copy(), lr.error)
    lr._update()
    np.testing.assert_allclose(lr.table, expected, rtol=1e-9, atol=1e-9)


def test_design_model_accounts_for_the_feedback_and_leaves_dc_to_the_integrator(sched, design):
    rep = check_stability(design, sched)
    assert rep.worst <= rep.required and rep.feedback_effect > 0.1   # the LQG matters here
    assert not rep.learned[0] and abs(design.learn[0]) < 1e-3 * abs(design.learn[1])
    open_design = design_learning(cfg_with(), sched, feedback=False)
    open_rep = check_stability(open_design, sched)
    gain = cfg_with().learning.gain
    assert open_rep.learned[0] and open_rep.factor[0] < 1 - 0.5 * gain


@pytest.mark.parametrize("sets", [["learning.gain=1.9"], ["learning.lead_cycles=4"],
                                  ["learning.lead_cycles=0", "learning.filter_hz=900"]])
def test_start_up_refuses_settings_that_would_diverge(sched, sets):
    with pytest.raises(LearningError) as exc:
        learner_from_config(cfg_with(*sets), sched)
    assert isinstance(exc.value, ConfigError) and isinstance(exc.value, ValueError)
    assert exc.value.exit_code == 78 and "learning.gain" in str(exc.value)


def test_refuses_a_period_that_is_not_whole_samples(sched):
    with pytest.raises(LearningError, match="whole number of samples"):
        design_learning(cfg_with("reference.rpm=3001"), sched)


def test_window_and_fade(sched, design):
    n = design.period_samples
    assert n == 20 and (design.learn_first, design.learn_last) == (60, 540)
    lr = RepetitiveLearner(design, np.full(n, 100.0))
    w = np.array([lr.correction(j) for j in range(-2, sched.steps + 3)]) / 100.0
    assert w[0] == w[1] == 0.0 and w[-1] == 0.0 and w[2] == 0.0       # j < 0, j = 0, j > T
    assert np.all((w >= 0) & (w <= 1)) and np.all(w[62:543] == 1.0)
    assert np.all(np.diff(w[2:62]) >= 0) and np.all(np.diff(w[543:]) <= 0)


def test_learns_only_in_window_over_whole_periods_and_skips_gaps(design):
    lr = RepetitiveLearner(design)
    for j in range(0, design.learn_first):                   # ramp-in: nothing learned
        lr.observe(j, 1e-6, 0.0)
    assert lr.updates == 0 and not np.any(lr.table)
    n, first = design.period_samples, design.learn_first
    for j in range(first, first + n):
        lr.observe(j, 1e-6, 0.0)
    assert lr.updates == 1 and np.any(lr.table)
    before = lr.table.copy()
    for j in range(first + n, first + 2 * n):                 # one frame missing
        lr.observe(j, 1e-6, None if j == first + n + 5 else 0.0)
    assert lr.updates == 1 and np.array_equal(lr.table, before)
    for j in list(range(first + 2 * n, first + 3 * n - 3)) + [first + 3 * n - 1]:   # skip
        lr.observe(j, 1e-6, 0.0)
    assert lr.updates == 1
    for j in range(design.learn_last + 1, design.steps + 1):  # ramp-out
        lr.observe(j, 1e-6, 0.0)
    assert lr.updates == 1


def test_freeze_stops_learning_and_table_stays_bounded(design):
    lr = RepetitiveLearner(design)
    first, n = design.learn_first, design.period_samples
    for j in range(first, first + 10 * n):                    # a huge error: 1 mm
        lr.observe(j, 1e-3 * np.sin(j), 0.0)
    assert lr.updates == 10 and np.max(np.abs(lr.table)) <= design.max_field_A_per_m
    lr.freeze()
    table = lr.table.copy()
    for j in range(first + 10 * n, first + 12 * n):
        lr.observe(j, 1e-6, 0.0)
    assert lr.frozen and lr.updates == 10 and np.array_equal(lr.table, table)


def test_table_file_round_trip_and_refusals(tmp_path, sched, design):
    lr = RepetitiveLearner(design, np.linspace(-50, 50, design.period_samples))
    path = table_path(tmp_path / "x.schedule")
    assert path.name == "x.schedule.learning.npz"
    save_table(lr, path)
    np.testing.assert_array_equal(load_table(path, sched, design.period_samples), lr.table)
    other = Schedule(sched.arrays, dict(sched.meta, design_rms_error_m=1.0))
    with pytest.raises(LearningTableError, match="not this one") as exc:
        load_table(path, other)
    assert isinstance(exc.value, ScheduleError) and exc.value.exit_code == 65
    with pytest.raises(LearningTableError, match="does not fit"):
        load_table(path, sched, 40)
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["table_A_per_m"] = data["table_A_per_m"] + 1.0
    np.savez(tmp_path / "bad.npz", **data)
    with pytest.raises(LearningTableError, match="hash mismatch"):
        load_table(tmp_path / "bad.npz", sched)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    for bad in (tmp_path / "junk.npz", tmp_path / "missing.npz"):
        with pytest.raises(LearningTableError):
            load_table(bad, sched)


# ---------------------------------------------------------------------------- sessions
def _session(cfg, sched, log_dir, learner):
    res = run_lockstep(cfg, sched, log_dir, controller="nonlinear-lqg", learning=learner)
    report = session_report(log_dir, res.controller_log, res.truth_log)[0]
    return res, report


@pytest.fixture(scope="module")
def learned_hard(tmp_path_factory, sched):
    cfg = cfg_with(*HARD, *NOISE)
    lr = learner_from_config(cfg, sched)
    res, report = _session(cfg, sched, tmp_path_factory.mktemp("hard"), lr)
    return cfg, lr, res, report


def test_hard_mismatch_with_noise_converges_within_ten_revolutions(learned_hard):
    cfg, lr, res, report = learned_hard
    revs = np.array(report["revolution_rms_error_m"])
    assert revs.size == 12 and res.final_state == "DONE" and lr.updates == 24
    assert revs[0] > 2e-6                                     # LQG alone: ~5.6 µm
    assert revs[9] <= 0.5e-6 and np.all(revs[4:] <= 0.5e-6)   # falls and stays down
    assert report["limit_violations"] == 0
    assert np.max(np.abs(lr.table)) < cfg.learning.max_field_A_per_m


def test_hard_mismatch_converges_with_the_low_noise_gain(tmp_path, sched):
    cfg = cfg_with(*HARD, *NOISE, "learning.gain=0.3")
    _, report = _session(cfg, sched, tmp_path, learner_from_config(cfg, sched))
    revs = np.array(report["revolution_rms_error_m"])
    assert revs[9] <= 0.5e-6 and np.all(revs[5:] <= 0.5e-6)


def test_next_part_starts_learned_from_the_saved_table(tmp_path, sched, learned_hard):
    cfg, lr, _, _ = learned_hard
    path = table_path(tmp_path / "hard.schedule")
    save_table(lr, path)
    table = load_table(path, sched, lr.design.period_samples)
    again = learner_from_config(cfg, sched, table_A_per_m=table)
    res, report = _session(cfg, sched, tmp_path / "again", again)
    revs = np.array(report["revolution_rms_error_m"])
    assert np.all(revs <= 0.5e-6)
    cyc = read_session(res.controller_log).cycles             # the log records c every cycle
    run = cyc[cyc["state"] == int(LoopState.RUNNING)]
    n, first = lr.design.period_samples, lr.design.learn_first
    sel = (run["schedule_index"] >= first - 1) & (run["schedule_index"] <= first + n - 1)
    idx = (run["schedule_index"][sel] + 1) % n
    np.testing.assert_allclose(run["correction_A_per_m"][sel], table[idx], rtol=1e-12)


@pytest.fixture(scope="module")
def no_mismatch_baseline(tmp_path_factory, sched):
    cfg = cfg_with(*NOISE)
    return _session(cfg, sched, tmp_path_factory.mktemp("base"), None)[1]


@pytest.mark.parametrize(("gain", "tolerance"), [(0.3, 1.02), (0.5, 1.06)])
def test_no_mismatch_learning_does_not_make_tracking_worse(tmp_path, sched,
                                                          no_mismatch_baseline, gain, tolerance):
    """Noise the table picks up costs ~0.035 µm (in quadrature) at gain 0.5, none at 0.3."""
    cfg = cfg_with(*NOISE, f"learning.gain={gain}")
    lr = learner_from_config(cfg, sched)
    _, learned = _session(cfg, sched, tmp_path, lr)
    base = no_mismatch_baseline
    b = np.array(base["revolution_rms_error_m"])
    m = np.array(learned["revolution_rms_error_m"])
    assert learned["truth_rms_error_m"] <= tolerance * base["truth_rms_error_m"]
    assert np.mean(m[2:]) <= tolerance * np.mean(b[2:]) and np.max(m) <= 1.25 * np.max(b)
    assert np.max(np.abs(lr.table)) < 200.0


def test_fault_freezes_the_learner(tmp_path, sched):
    cfg = cfg_with(*HARD, "plant_sim.faults=['sensor_stop@0.12']")
    lr = learner_from_config(cfg, sched)
    res, _ = _session(cfg, sched, tmp_path / "fault", lr)
    assert res.final_state == "FAULT" and lr.frozen
    assert 0 < lr.updates < 24 and lr.updates <= (0.12 - 0.03) * 2000 // 20
