"""`IndependentTruth`: the transducer written from the paper apart from rtctl.model.

Same step interface as plant_sim.plant.TruthPlant (pure step over explicit state):

    new_state, samples = plant.step(state, command, t_ns, fault_mask)

advances one control period [t_k, t_k + Δt], resolved at m substeps of h = Δt/m, each
evaluated at its start, middle and end (3m instants; jumps between substeps are exact):

1. Amplifier: on iff the newest command has enable, is younger than the watchdog and no
   amp_fault is injected; target = setpoint clamped to ±current_limit_A, else 0. Hold
   "linear": the current ramps from the previous target (reached at t_k) to the new one at
   t_{k+1}; "zero": it steps at t_k. Injected: amp_stuck holds the target at the one reached
   at t_k, amp_gain scales the setpoint by AMP_GAIN_FAULT_FACTOR. Optional current loop
   di/dt = ω (i_cmd − i), solved in closed form at every instant. Optional electronics delay
   i(t − latency), any latency: on the substep grid the delayed substeps are the source's
   own; off it each delayed instant is the source's current at t − latency, interpolated
   inside its source substep through that substep's start, middle and end (exact for the
   linear hold's ramps); a kink or jump lands inside a substep and is resolved to h there.
2. Field H = turns_per_m · i (the coil), HEM (Eqs. 5–7) at every instant, with memory.
3. M = M0 + χ_m H + M_R (2 P_up − 1) − M_irr,0: M0 includes "the initial magnetized state of
   the material" (the paper, after Eq. 8), so the rod starts at rest (F = 0 at H = 0) in
   every initial magnetic state; M_irr,0 = M_R (2 P_up − 1) of that state at H = 0.
4. Quadratic force F = A a1 (M² − M0²) (Eq. 11 with the bias, Eq. 28 its linearization) at
   all 3m instants — the force is quadratic in time within each substep, not linear within
   the control period — plus the external tip force.
5. Rod: exact for that quadratic force (plant_sim.physics.rod.PeriodRod).
6. The machine around the rod, when a plant_sim machine key is on (plant_sim.physics.machine;
   None otherwise, and the step above is unchanged): the coil's voltage limit on the current
   of 1, the eddy lag of the field of 2, thermal drifts of χ_m, a1, M0 in 3, the expansion,
   cutting and ΔE forces beside 4, and the cutting edge = tip − F_cut / k_h (the samples'
   cutting_edge_m; the tip itself without a cut).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from plant_sim.amplifier import amplifier_status, output_on, setpoint_A
from plant_sim.physics.hem import INITIAL_STATES, ExactHEM
from plant_sim.physics.hem_sampled import SampledHEM
from plant_sim.physics.initial import random_initial
from plant_sim.physics.machine import Machine, MachineParams
from plant_sim.physics.rod import PeriodRod
from rtctl.protocol import AmplifierState

HEM_METHODS = ("sampled", "exact")


class AmpCommand(NamedTuple):
    """Newest accepted CurrentCommand: setpoint (A), output enable, receive time (ns)."""
    current_A: float
    enable: bool
    t_ns: int


NO_COMMAND = AmpCommand(0.0, False, -(1 << 62))


class IndependentState(NamedTuple):
    """Everything that changes, at t_ns (field names as plant_sim.plant.PlantState).

    hem: HEM memory; x: rod state [w; ẇ] (2N,); ramp_end_A: target reached at t_ns;
    current_A: amplifier output at t_ns; delay_line: (d, 3) pending substep currents (start,
    mid, end, A); command: newest command; machine: the machine's state
    (plant_sim.physics.machine.MachineState; None without machine effects)."""
    t_ns: int
    hem: Any
    x: np.ndarray
    ramp_end_A: float
    current_A: float
    delay_line: np.ndarray
    command: Any
    machine: Any = None


class PeriodSamples(NamedTuple):
    """Truth at the m substep starts t_k + j h (field order as plant_sim.plant.PeriodSamples)."""
    tip_m: np.ndarray
    tip_velocity_m_per_s: np.ndarray
    field_A_per_m: np.ndarray
    magnetization_A_per_m: np.ndarray
    force_N: np.ndarray
    disturbance_N: np.ndarray
    current_cmd_A: np.ndarray
    current_A: np.ndarray
    cutting_edge_m: np.ndarray     # the tip without tool-holder compliance


class IndependentTruth:
    """Frozen structure for one period and substep count; `params` is a TruthParams."""

    def __init__(self, params, *, initial_state: str = "paper", coercive_reading: str = "dHc",
                 hem_method: str = "sampled", log2_hysterons: int = 16,
                 prefield_A_per_m: float | None = None,
                 machine: MachineParams | None = None) -> None:
        if initial_state not in INITIAL_STATES + ("random",):
            raise ValueError(f"plant_sim.initial_state = {initial_state!r}: use one of "
                             f"{', '.join(INITIAL_STATES)}")
        if hem_method not in HEM_METHODS:
            raise ValueError(f"hem_method = {hem_method!r}: use one of {', '.join(HEM_METHODS)}")
        p = self.params = params
        hy = p.hysteresis
        self.period_ns = p.period_ns
        m = self.substeps = p.substeps
        self.h_s = p.period_s / m
        if hem_method == "exact":
            self.hem = ExactHEM(hy.chi_m, hy.MR, hy.Hc, hy.c, hy.b, coercive_reading)
        else:
            self.hem = SampledHEM(hy.chi_m, hy.MR, hy.Hc, hy.c, hy.b, coercive_reading,
                                  log2_hysterons)
        self.initial_state = initial_state
        self.prefield_A_per_m = (p.current_limit_A * p.turns_per_m if prefield_A_per_m is None
                                 else float(prefield_A_per_m))
        if initial_state == "random":          # seeded by plant_sim.seed (machine.seed)
            self._hem0 = random_initial(self.hem, machine.seed if machine else 1,
                                        self.prefield_A_per_m)
        else:
            self._hem0 = self.hem.initial(initial_state, self.prefield_A_per_m)
        self._M_irr0 = self.hem.magnetization(self._hem0)          # at H = 0
        self.rod = PeriodRod(p.plant, p.elements, p.period_s, m)
        self.tip_index = self.rod.tip_index
        self.machine = (Machine(machine, p, self.rod, self.h_s, m)
                        if machine is not None and machine.any else None)
        # The amplifier's output over a period is a linear ramp (for the coil's test).
        self._ramps = p.hold == "linear" and p.bandwidth_hz <= 0.0
        self.delay_substeps, self.delay_fraction = _latency_split(p.latency_s, self.h_s)
        self.latency_s = (self.delay_substeps + self.delay_fraction) * self.h_s
        self._delay_rows = self.delay_substeps + (self.delay_fraction > 0.0)
        self.watchdog_ns = int(round(p.watchdog_s * 1e9))
        self.node_offsets_ns = np.array([j * p.period_ns // m for j in range(m)], dtype=np.int64)
        # Instants of the period as fractions: substep j at (j, j + ½, j + 1)/m.
        self._frac = (np.arange(m)[:, None] + np.array([0.0, 0.5, 1.0])).ravel() / m
        self._omega = 2.0 * math.pi * p.bandwidth_hz
        self._a_a1 = p.plant.A * p.a1

    # ----------------------------------------------------------------- states
    def rest_state(self, t_ns: int = 0) -> IndependentState:
        """At rest at t_ns in the configured initial magnetic state, zero current."""
        return IndependentState(int(t_ns), self._hem0, np.zeros(self.rod.n_states), 0.0, 0.0,
                                np.zeros((self._delay_rows, 3)), NO_COMMAND,
                                self.machine.initial() if self.machine else None)

    def tip_m(self, state: IndependentState) -> float:
        return float(state.x[self.tip_index])

    def output_on(self, state: IndependentState, t_ns: int, fault_mask: int) -> bool:
        """Amplifier output enabled (`plant_sim.amplifier.output_on`)."""
        return output_on(state.command, t_ns, self.watchdog_ns, fault_mask)

    def amplifier_status(self, state: IndependentState, t_ns: int,
                         fault_mask: int) -> tuple[AmplifierState, int]:
        """(AmplifierStatus.state, fault_code) the amplifier reports at t_ns."""
        return amplifier_status(state.command, t_ns, self.watchdog_ns, fault_mask)

    # ----------------------------------------------------------------- step
    def step(self, state: IndependentState, command, t_ns: int,
             fault_mask: int = 0) -> tuple[IndependentState, PeriodSamples]:
        """Advance one control period from t_ns = state.t_ns. Pure."""
        if t_ns != state.t_ns:
            raise ValueError(f"step at t_ns = {t_ns} but the state is at {state.t_ns}")
        cmd_in = state.command if command is None else command
        if output_on(cmd_in, t_ns, self.watchdog_ns, fault_mask):
            target = setpoint_A(cmd_in.current_A, self.params.current_limit_A,
                                state.ramp_end_A, fault_mask)
            if self.params.hold == "linear":
                cmd = state.ramp_end_A + (target - state.ramp_end_A) * self._frac
            else:                    # held at the setpoint reached at t_k; steps at t_{k+1}
                cmd = np.full(self._frac.size, state.ramp_end_A)
        else:
            target = 0.0
            cmd = np.zeros(self._frac.size)
        out, current_end = self._current_loop(state.current_A, cmd)
        if self._omega <= 0.0:          # ideal: at t_{k+1} the output is the new target (the
            current_end = target        # zero hold steps there; the linear ramp ends there)
        mach = self.machine
        if mach is not None:                    # the coil's voltage limit
            out, current_end = mach.coil_current(state.current_A, out, self._ramps)
        if self.delay_fraction:
            coil, delay_line = self._delay_fractional(state.delay_line, out)
        elif self.delay_substeps:
            seq = np.concatenate((state.delay_line.ravel(), out))
            coil, delay_line = seq[:out.size], seq[out.size:].reshape(-1, 3)
        else:
            coil, delay_line = out, state.delay_line
        H = coil * self.params.turns_per_m
        if mach is None:
            P, hem = self.hem.apply(state.hem, H)
            M, F_mag = self._force(H, P, t_ns * 1e-9)
            F_dist = self._disturbance(t_ns)
            x_end, tip, vel = self.rod.propagate(state.x, F_mag + F_dist)
            edge, ms = tip, None
        else:                                   # eddy lag, thermal drifts, tip forces
            ms = state.machine
            H = mach.rod_field(ms, H)
            P, hem = self.hem.apply(state.hem, H)
            M, F_mag = self._force(H, P, t_ns * 1e-9, mach.factors(ms))
            F_dist = self._disturbance(t_ns) if self.params.disturbance_force_N else None
            forces = mach.tip_forces(self.rod, state.x, F_mag, F_dist, ms)
            x_end, tip, vel, edge = forces.x_end, forces.tip_m, forces.velocity_m_per_s, \
                forces.edge_m
            F_dist = forces.external_N
            ms = mach.advance(ms, H, coil, forces)
        new = IndependentState(t_ns + self.period_ns, hem, x_end, target, current_end,
                               delay_line, cmd_in, ms)
        return new, PeriodSamples(tip, vel, H[0::3], M[0::3], F_mag[0::3], F_dist[0::3],
                                  cmd[0::3], out[0::3], edge)

    def _delay_fractional(self, line: np.ndarray,
                          out: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The 3m delayed currents and the new delay line for latency (d + f) h, 0 < f < 1.

        Instant t_j + θh (θ = 0, ½, 1) minus the latency is t_{j−d−1} + (1 − f + θ) h: at
        fraction φ = 1 − f + θ of source substep j − d − 1 (φ − 1 of substep j − d when
        φ ≥ 1), evaluated by the quadratic through that substep's three values."""
        m, f = self.substeps, self.delay_fraction
        seq = np.concatenate((line, out.reshape(m, 3)))
        coil = np.empty((m, 3))
        for col, theta in enumerate((0.0, 0.5, 1.0)):
            phi = 1.0 - f + theta
            rows = seq[0:m] if phi < 1.0 else seq[1:m + 1]
            coil[:, col] = rows @ _lagrange_3(phi if phi < 1.0 else phi - 1.0)
        return coil.ravel(), seq[m:]

    def _current_loop(self, i0_A: float, cmd: np.ndarray) -> tuple[np.ndarray, float]:
        """Output current at the 3m instants for di/dt = ω (i_cmd − i) (ω = 0: i = i_cmd).

        On substep j the command ramps s → e: i(τ) = s + k(τ − 1/ω) + (i_j − s + k/ω) e^{−ωτ},
        k = (e − s)/h (exact)."""
        if self._omega <= 0.0:
            return cmd, float(cmd[-1])
        w, h = self._omega, self.h_s
        out = np.empty(cmd.size)
        i = i0_A
        tau = np.array([0.0, 0.5 * h, h])
        decay = np.exp(-w * tau)
        for j in range(self.substeps):
            s, e = cmd[3 * j], cmd[3 * j + 2]
            k = (e - s) / h
            out[3 * j:3 * j + 3] = s + k * (tau - 1.0 / w) + (i - s + k / w) * decay
            i = float(out[3 * j + 2])
        return out, i

    def _force(self, H: np.ndarray, P: np.ndarray, t_s: float,
               thermal: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> tuple[np.ndarray, ...]:
        """M (A/m) and F_mag = A a1 (M² − M0²) (N) with drifting M0, a1, χ_m, M_R at t_s;
        `thermal`: the temperature's (χ_m, a1, M0) factors (plant_sim.physics.thermal)."""
        p, hy = self.params, self.params.hysteresis
        chi = hy.chi_m * _drift(p, "chi_m", t_s) * thermal[0]
        MR = hy.MR * _drift(p, "MR", t_s)
        M0 = p.M0_A_per_m * _drift(p, "M0", t_s) * thermal[2]
        M = M0 + chi * H + MR * (2.0 * P - 1.0) - self._M_irr0
        F = self._a_a1 * _drift(p, "a1", t_s) * thermal[1] * (M * M - p.M0_A_per_m ** 2)
        return M, F

    def _disturbance(self, t_ns: int) -> np.ndarray:
        """External tip force at the 3m instants (a step of force_N at start_s)."""
        p = self.params
        if p.disturbance_force_N == 0.0:
            return np.zeros(self._frac.size)
        t = t_ns * 1e-9 + self._frac * p.period_s
        on = t >= p.disturbance_start_s
        on[2::3] = t[2::3] > p.disturbance_start_s          # substep end: left limit
        return p.disturbance_force_N * on


def _latency_split(latency_s: float, h_s: float) -> tuple[int, float]:
    """latency = (n + f) h: n whole substeps and 0 ≤ f < 1 (f = 0 within 1e-6 of the grid)."""
    q = latency_s / h_s
    n = int(math.floor(q + 0.5))
    if abs(q - n) <= 1e-6:
        return n, 0.0
    n = int(math.floor(q))
    return n, q - n


def _lagrange_3(phi: float) -> np.ndarray:
    """Weights of the values at fractions 0, ½, 1 of the quadratic through them, at φ."""
    return np.array([(1.0 - phi) * (1.0 - 2.0 * phi), 4.0 * phi * (1.0 - phi),
                     phi * (2.0 * phi - 1.0)])


def _drift(params, name: str, t_s: float) -> float:
    """Relative factor max(0, 1 + rate·t) of a drifting parameter (1 without drift)."""
    rate = params.drift_per_s.get(name)
    return 1.0 if rate is None else max(0.0, 1.0 + rate * t_s)
