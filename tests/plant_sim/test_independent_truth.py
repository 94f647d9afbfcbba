"""The independent truth (plant_sim.physics) against rtctl.model and closed forms."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import ndtr

from plant_sim.amplifier import AMP_FAULT_BIT
from plant_sim.openloop import play_schedule
from plant_sim.params import truth_parameters
from plant_sim.physics import independent_truth
from plant_sim.physics.hem import ExactHEM
from plant_sim.physics.hem_relay import RelaySampledHEM
from plant_sim.physics.hem_sampled import SampledHEM
from plant_sim.physics.initial import random_initial
from plant_sim.physics.rod import PeriodRod, solve_ivp_reference
from plant_sim.physics.truth import AmpCommand
from plant_sim.plant import PeriodSamples, PlantState, TruthPlant
from rtctl.config import load_config
from rtctl.design.pipeline import design_schedule
from rtctl.model.hysteresis import HEM
from rtctl.model.rod import rod_model

from .conftest import short_config

PKG = Path(__file__).resolve().parents[2] / "plant_sim" / "physics"
TABLE1 = (15.0, 3.7e4, 3.3e3, 0.65, 1.5e4)          # χ_m, M_R, H̄c, c, b
FORBIDDEN = ("rtctl.model", "rtctl.design")


@pytest.fixture(scope="module")
def short_time_schedule():
    """The short scenario's schedule with reference.sync = "time" pinned: the end-to-end check
    plays its u*(t), a time series an orbit schedule (the default angle sync) does not have."""
    return design_schedule(short_config("reference.sync=time"))


# ----------------------------------------------------------------- independence
def test_package_imports_nothing_from_the_design_model():
    for path in PKG.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                assert not name.startswith(FORBIDDEN), f"{path.name} imports {name}"
    code = ("import sys, plant_sim.physics, plant_sim.physics.truth, plant_sim.physics.rod; "
            "print(' '.join(sys.modules))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True).stdout.split()
    assert not [m for m in loaded if m.startswith(FORBIDDEN)]


def test_state_and_samples_have_the_design_truths_fields():
    plant = independent_truth(short_config())
    state, samples = plant.step(plant.rest_state(0), AmpCommand(0.5, True, 0), 0)
    assert type(state)._fields == PlantState._fields
    assert type(samples)._fields == PeriodSamples._fields
    assert all(np.shape(v) == (plant.substeps,) for v in samples)


# ----------------------------------------------------------------- rod
def test_static_tip_gain_and_dominant_pole_match_the_design_rod():
    cfg = load_config(None, [])
    p = cfg.plant
    for n in (8, 16):
        mine = PeriodRod(p, n, 5e-4, 4)
        ref = rod_model(p, n)
        closed = p.L / (p.YM * p.A + p.kL * p.L)           # static: (Y A / L + k_L)⁻¹
        assert mine.static_tip_gain_m_per_N() == pytest.approx(closed, rel=1e-3)
        assert mine.static_tip_gain_m_per_N() == pytest.approx(
            ref.static_tip_gain_m_per_N(), rel=1e-3)
        dom = max(np.linalg.eigvals(mine.A).real)
        assert dom == pytest.approx(max(np.linalg.eigvals(ref.A).real), rel=5e-3)
        assert dom == pytest.approx(-8.1e3, rel=0.05)


# ----------------------------------------------------------------- HEM
def test_everett_function_matches_adaptive_quadrature():
    hem = ExactHEM(*TABLE1)
    mu, sig, b_I = hem.mu_ln, hem.sigma_ln, TABLE1[4]
    rng = np.random.default_rng(7)
    for _ in range(25):
        a, b = np.sort(rng.uniform(-4e4, 4e4, 2))[::-1]
        half = (a - b) / 2

        def f(z, a=a, b=b):
            Hc = np.exp(mu + sig * z)
            return np.exp(-z * z / 2) / np.sqrt(2 * np.pi) * (ndtr((-Hc - b) / b_I)
                                                               - ndtr((Hc - a) / b_I))
        zs = np.linspace(-7.5, min(7.5, (np.log(half) - mu) / sig), 17)
        want = sum(quad(f, zs[i], zs[i + 1], epsabs=1e-14)[0] for i in range(16))
        assert abs(hem.everett_scalar(a, b) - want) < 1e-5      # documented bound


def test_demagnetized_initial_curve_matches_its_closed_form():
    """From ξ = sign H_I, a rise to H switches {H_I < 0, α ≤ H}:
    P_up − ½ = ∫_0^H p(H_c) [½ − Φ((H_c − H)/b)] dH_c."""
    hem = ExactHEM(*TABLE1)
    mu, sig = hem.mu_ln, hem.sigma_ln
    demag = hem.demagnetized()
    assert abs(demag.P_up - 0.5) < 1e-5
    for H in (1e3, 5e3, 13e3):
        def f(z, H=H):
            return np.exp(-z * z / 2) / np.sqrt(2 * np.pi) * (
                0.5 - ndtr((np.exp(mu + sig * z) - H) / TABLE1[4]))
        want = quad(f, -7.5, (np.log(H) - mu) / sig, epsabs=1e-14)[0]
        got = hem.apply(demag, np.array([H]))[0][0] - 0.5
        assert abs(got - want) < 2e-5


def _loops() -> np.ndarray:
    """Major loop ±30 kA/m, then first-order reversal curves from the descending branch."""
    down = np.linspace(3e4, -3e4, 241)
    seq = [np.linspace(0, 3e4, 61), down, -down]
    for Hr in (-1e4, -5e3, 0.0, 5e3):
        seq += [np.linspace(3e4, Hr, 121), np.linspace(Hr, 3e4, 121)]
    return np.concatenate(seq)


@pytest.mark.parametrize("reading", ["dHc", "dlnHc"])
def test_major_loop_and_reversal_curves_agree_within_one_percent_of_range(reading):
    H = _loops()
    exact = ExactHEM(*TABLE1, coercive_reading=reading)
    sampled = SampledHEM(*TABLE1, coercive_reading=reading, log2_points=14)
    M_exact = TABLE1[0] * H + TABLE1[1] * (2 * exact.apply(exact.demagnetized(), H)[0] - 1)
    M_samp = TABLE1[0] * H + TABLE1[1] * (2 * sampled.apply(
        sampled.initial("demagnetized", 0.0), H)[0] - 1)
    span = np.ptp(M_exact)
    assert np.max(np.abs(M_samp - M_exact)) < 0.01 * span
    if reading == "dHc":          # the design model reads Eq. 7 the same way
        design = HEM(*TABLE1[:2], TABLE1[2], TABLE1[3], TABLE1[4], points=256)
        M_design, _ = design.trajectory(design.demagnetized(), H)
        assert np.max(np.abs(M_design - M_exact)) < 0.01 * span


def _random_history(rng: np.random.Generator) -> list[np.ndarray]:
    """Chunks of a field history (A/m) that exercises the turning-point memory: random
    walks with reversals, repeated values, decaying oscillations (deep stacks), excursions
    that wipe them and pass every earlier extremum (the base's band), chunk boundaries
    inside runs and at reversals."""
    chunks = []
    for _ in range(12):
        kind = rng.integers(4)
        if kind == 0:                                   # a random walk, some steps zero
            steps = rng.normal(0.0, 2e3, rng.integers(1, 40)) * (rng.random() < 0.9)
            h = np.cumsum(steps)
        elif kind == 1:                                 # a decaying oscillation
            k = np.arange(rng.integers(10, 60))
            h = rng.uniform(5e3, 2.5e4) * np.exp(-k / 15.0) * np.cos(1.3 * k)
        elif kind == 2:                                 # an excursion past everything so far
            h = np.array([rng.choice((-1.0, 1.0)) * rng.uniform(2.5e4, 6e4)])
        else:                                           # the plant's period: 24 monotone fields
            h = np.linspace(rng.uniform(-2e4, 2e4), rng.uniform(-2e4, 2e4), 24)
        h = np.round(h, int(rng.integers(-3, 3)))        # ties between consecutive fields
        cuts = np.sort(rng.integers(0, h.size + 1, rng.integers(0, 3)))
        chunks += [c for c in np.split(h, cuts) if c.size]
    return chunks


@pytest.mark.parametrize("initial", ["demagnetized", "paper", "saturated", "random"])
def test_turning_point_memory_switches_the_same_hysterons_as_the_relays(initial):
    """SampledHEM (stack of turning points, counts over sorted thresholds) against the
    per-hysteron relays it replaced (hem_relay): the up-count is an integer, so every P_up
    after every field must be equal exactly, from every initial state, whatever the
    chunking."""
    fast = SampledHEM(*TABLE1, log2_points=12)
    slow = RelaySampledHEM(*TABLE1, log2_points=12)
    rng = np.random.default_rng(20261217)
    for trial in range(6):
        if initial == "random":
            st_fast = random_initial(fast, trial + 1, 3e4)
            st_slow = random_initial(slow, trial + 1, 3e4)
        else:
            st_fast, st_slow = fast.initial(initial, 3e4), slow.initial(initial, 3e4)
        assert st_fast.n_up == st_slow.n_up
        for chunk in _random_history(rng):
            P_fast, st_fast = fast.apply(st_fast, chunk)
            P_slow, st_slow = slow.apply(st_slow, chunk)
            np.testing.assert_array_equal(P_fast, P_slow)
            assert st_fast.n_up == st_slow.n_up
            assert fast.magnetization(st_fast) == slow.magnetization(st_slow)


def test_turning_point_memory_on_the_major_loop_and_reversal_curves():
    """The default 2·2¹⁶ set on the loops of the one-percent test, field by field and in
    one call: the same up-counts as the relays."""
    H = _loops()
    fast, slow = SampledHEM(*TABLE1), RelaySampledHEM(*TABLE1)
    P_slow, _ = slow.apply(slow.initial("demagnetized", 0.0), H)
    P_fast, _ = fast.apply(fast.initial("demagnetized", 0.0), H)
    np.testing.assert_array_equal(P_fast, P_slow)
    st, one_by_one = fast.initial("demagnetized", 0.0), []
    for h in H[:200]:
        P, st = fast.apply(st, np.array([h]))
        one_by_one.append(P[0])
    np.testing.assert_array_equal(one_by_one, P_slow[:200])


# ----------------------------------------------------------------- stroke
def _hold(plant, current_A: float, periods: int):
    state = plant.rest_state(0)
    for _ in range(periods):
        state, s = plant.step(state, AmpCommand(current_A, True, state.t_ns), state.t_ns)
    return state, s


@pytest.mark.parametrize("field_A_per_m", [13e3, -13e3])
def test_quasi_static_stroke_matches_the_closed_form(field_A_per_m):
    """Tip = a1 A L (M² − M0²)/(Y A + kL L) within 1 % once the rod has settled (the slowest
    pole, 8.1e3 s⁻¹, decays e^-16 in 4 ms), M the truth's and the design HEM's."""
    cfg = load_config(None, [])
    plant = independent_truth(cfg, initial_state="demagnetized", log2_hysterons=14)
    turns = cfg.actuator.turns_per_m
    state, s = _hold(plant, field_A_per_m / turns, 8)
    p, a1, M0 = cfg.plant, cfg.actuator.a1, cfg.actuator.M0
    gain = a1 * p.A * p.L / (p.YM * p.A + p.kL * p.L)
    M = s.magnetization_A_per_m[-1]
    assert plant.tip_m(state) == pytest.approx(gain * (M * M - M0 * M0), rel=1e-2)
    design = HEM.from_config(cfg.hysteresis, points=256)
    M_design = M0 + design.trajectory(design.demagnetized(), np.array([field_A_per_m]))[0][0]
    assert plant.tip_m(state) == pytest.approx(gain * (M_design ** 2 - M0 * M0), rel=1e-2)


# ----------------------------------------------------------------- initial states
@pytest.mark.parametrize("initial", ["paper", "demagnetized", "saturated"])
def test_every_initial_state_starts_at_rest(initial):
    plant = independent_truth(short_config(), initial_state=initial, log2_hysterons=12)
    state, s = _hold(plant, 0.0, 3)
    assert np.max(np.abs(s.force_N)) < 1e-9 and abs(plant.tip_m(state)) < 1e-18


def test_premagnetized_state_remembers_the_prefield():
    """After +30 kA/m and back to 0, a rise to 5 kA/m follows the recoil curve: less M gain
    than from the demagnetized state (fewer variants are still down with α ≤ H)."""
    hem = ExactHEM(*TABLE1)
    dM = {}
    for kind in ("paper", "demagnetized"):
        mem = hem.initial(kind, 3e4)
        _, up = hem.apply(mem, np.array([5e3]))
        dM[kind] = hem.magnetization(up) - hem.magnetization(mem)
    assert 0 < dM["paper"] < dM["demagnetized"]


# ----------------------------------------------------------------- amplifier
def test_amp_fault_and_limit():
    cfg = short_config()
    plant = independent_truth(cfg, log2_hysterons=12)
    st, s = plant.step(plant.rest_state(0), AmpCommand(99.0, True, 0), 0)
    assert s.current_cmd_A[-1] < cfg.actuator.current_limit_A
    assert st.ramp_end_A == cfg.actuator.current_limit_A
    st2, s2 = plant.step(st, None, st.t_ns, fault_mask=AMP_FAULT_BIT)
    assert np.all(s2.current_A == 0.0) and st2.current_A == 0.0


# ----------------------------------------------------------------- integrator
def _drive(periods: int, period_s: float) -> np.ndarray:
    t = np.arange(periods) * period_s
    return 1.2 * np.sin(2 * np.pi * 400.0 * t) + 0.3


def _play(plant, currents):
    state = plant.rest_state(0)
    tips, states = [], [state]
    for i_A in currents:
        state, s = plant.step(state, AmpCommand(float(i_A), True, state.t_ns), state.t_ns)
        tips.append(s.tip_m)
        states.append(state)
    return np.concatenate(tips), states


def test_halving_the_substep_converges_below_two_nanometres():
    """Exact rod + force quadratic within a substep: the step-size error is the quadratic
    fit of F(t), worst where a turning point is wiped out inside a substep (a kink of dM/dH).
    With the staircase-free HEM, 8 → 16 substeps must agree within 2 nm (2e-5 of the stroke;
    measured 0.7 nm) and 16 → 32 at least 1.6× closer (measured 2.2×: first order).
    (With sampled hysterons the instants at which single hysterons switch move with the
    grid: ~2 A/m a switch, ~0.5 nm at 2·2¹⁴ hysterons, not a convergence property.)"""
    tips = {}
    for m in (8, 16, 32):
        plant = independent_truth(short_config(f"plant_sim.substeps={m}"), hem_method="exact")
        tips[m], _ = _play(plant, _drive(40, plant.params.period_s))
    d8 = np.max(np.abs(tips[8] - tips[16][0::2]))
    d16 = np.max(np.abs(tips[16] - tips[32][0::2]))
    assert d8 < 2e-9
    assert d16 < d8 / 1.6


def test_period_step_matches_solve_ivp_radau():
    """Same HEM and force, the rod by scipy's Radau with the force evaluated continuously
    (the field ramp within a period is monotone, so M(t) follows from the period-start
    memory); tip at the substep starts within 2 nm over 12 periods (staircase-free HEM; the
    bound of the halving test; measured 0.44 nm at 8 substeps)."""
    cfg = short_config()
    plant = independent_truth(cfg, hem_method="exact")
    per = plant.params.period_s
    cur = _drive(12, per)
    tips, states = _play(plant, cur)
    m, turns = plant.substeps, plant.params.turns_per_m
    p = plant.params
    x = np.zeros(plant.rod.n_states)
    ref = []
    for k, st in enumerate(states[:-1]):
        start = st.ramp_end_A
        end = states[k + 1].ramp_end_A

        def force(t, st=st, start=start, end=end, k=k):
            frac = (t - k * per) / per
            H = (start + (end - start) * frac) * turns
            P, _ = plant.hem.apply(st.hem, np.array([H]))
            M = (p.M0_A_per_m + p.hysteresis.chi_m * H + p.hysteresis.MR * (2 * P[0] - 1)
                 - plant._M_irr0)
            return p.plant.A * p.a1 * (M * M - p.M0_A_per_m ** 2)
        t_eval = k * per + np.arange(m + 1) * per / m
        xs = solve_ivp_reference(plant.rod.A, plant.rod.B, x, force, (t_eval[0], t_eval[-1]),
                                 t_eval, rtol=1e-9, atol=1e-14)
        ref.append(xs[:-1, plant.tip_index])
        x = xs[-1]
    assert np.max(np.abs(np.concatenate(ref) - tips)) < 2e-9


# ----------------------------------------------------------------- end to end
def test_demagnetized_independent_truth_agrees_with_the_design_truth(short_time_schedule):
    """Both implementations from the same (demagnetized) state and reading of Eq. 7: the
    open-loop tips differ by the design truth's quadrature staircase and the force law within
    a substep (linear there, quadratic here) — measured 0.02 µm; bound 0.1 µm of 100 µm."""
    cfg = short_config()
    u, turns = short_time_schedule.u_star_A_per_m, cfg.actuator.turns_per_m
    mine = play_schedule(independent_truth(cfg, initial_state="demagnetized"), u, turns)
    theirs = play_schedule(TruthPlant(truth_parameters(cfg)), u, turns)
    assert np.max(np.abs(mine.tip_m - theirs.tip_m)) < 0.1e-6
