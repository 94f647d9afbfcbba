"""`TruthPlant`: amplifier, electronics delay, coil, fine HEM, quadratic coupling, FE rod.

Pure step over explicit state (the object holds structure and frozen parameters only, so
lockstep runs, replays and one-step tests need no set-up): `TruthPlant` holds structure and
frozen parameters, `PlantState` everything that changes, and

    new_state, samples = plant.step(state, command, t_ns, fault_mask)

advances exactly one control period [t_k, t_k + Δt] (Δt = `plant.period_ns`), resolved at
m = plant_sim.substeps nodes t_k + j·h, h = Δt/m (any m: the physics uses h exactly, the
node times `node_offsets_ns` are j·Δt/m rounded down to whole nanoseconds). Per period:

1. Amplifier target. The output is on iff the newest command has enable, it is younger than
   the watchdog (t_k − t_cmd ≤ plant_sim.watchdog_s) and no amp_fault is injected; the target is
   the setpoint clamped to ±actuator.current_limit_A, else 0 (off drops the current at once).
   Injected: amp_stuck holds the target at the setpoint reached at t_k (the output stops
   following its command); amp_gain scales the setpoint by AMP_GAIN_FAULT_FACTOR.
2. Hold. "linear": the commanded current ramps from the previous target (reached at t_k) to
   the new one, reached at t_{k+1} (first-order hold); "zero": it holds the target reached at
   t_k over the period and steps to the new one at t_{k+1}. Either way the setpoint a command
   carries is the current at the next period boundary (what the design's hold-matched model
   and its LQG timing assume, `rtctl.design.lqg`); a zero hold that stepped on arrival ran one
   period ahead of the design (the default part: 14 µm open loop, FAULT innovation with LQG).
3. Current loop (amplifier_bandwidth_hz > 0): di/dt = ω (i_cmd − i), integrated exactly per
   substep for the piecewise-linear i_cmd; 0 = ideal (i = i_cmd).
4. Electronics delay (plant_sim.latency_s = (d + f) h, any value): the coil field is
   H(t) = n · i(t − latency), a delay line on the command path. On the grid (f = 0) the
   delayed intervals are the source's own; off it every node value is the source's
   piecewise-linear current at t − latency exactly (interpolated inside its substep), linear
   between the nodes like the force: a kink or jump of i(t) lands inside one substep and is
   resolved to h there, no rounding of the delay.
5. HEM (Eqs. 5–7) at plant_sim.hysteresis_points per axis, swept over the period at once
   (`SweepHEM`): M = M0(t) + χ_m(t) H + M_R(t) mean(ξ).
6. Force: F = A a1(t) (M² − M0_rest²) (quadratic, always) plus the disturbance step.
7. Rod: the FE model at the truth's element count, lifted over the period (`LiftedRod`).

Every substep is an interval with its own start and end value (jumps at nodes are exact); the
force is linear within a substep — the truth's only approximation, at resolution h.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from plant_sim.amplifier import amplifier_status, output_on, setpoint_A
from plant_sim.hem_sweep import SweepHEM
from plant_sim.params import TruthParams, drift_factor, latency_split
from plant_sim.rod_lift import LiftedRod
from rtctl.model.hysteresis import HEMState
from rtctl.model.rod import rod_model
from rtctl.protocol import AmplifierState


class AmpCommand(NamedTuple):
    """Newest accepted CurrentCommand: setpoint (A), output enable, receive time (ns)."""
    current_A: float
    enable: bool
    t_ns: int


NO_COMMAND = AmpCommand(0.0, False, -(1 << 62))


class PlantState(NamedTuple):
    """Everything that changes, at time t_ns (a control instant).

    hem: hysteron orientations and the last coil field; x: rod state [w; ẇ] (2N,);
    ramp_end_A: commanded current reached at t_ns (start of the next linear ramp);
    current_A: actual amplifier output current at t_ns; delay_line: (d, 2) pending substep
    intervals (start, end current, A) of the electronics delay ((d + 1, 2) for a latency off
    the substep grid); command: newest command.
    """
    t_ns: int
    hem: HEMState
    x: np.ndarray
    ramp_end_A: float
    current_A: float
    delay_line: np.ndarray
    command: AmpCommand
    machine: object = None      # the independent truth's machine state (None here)


class PeriodSamples(NamedTuple):
    """Truth at the m substep nodes t_k + j h, j = 0..m−1 (right limits at jumps)."""
    tip_m: np.ndarray
    tip_velocity_m_per_s: np.ndarray
    field_A_per_m: np.ndarray
    magnetization_A_per_m: np.ndarray
    force_N: np.ndarray            # magnetostrictive force F_mag
    disturbance_N: np.ndarray      # external tip force
    current_cmd_A: np.ndarray      # amplifier command after hold, limit and gating
    current_A: np.ndarray          # amplifier output current (before the electronics delay)
    cutting_edge_m: np.ndarray     # cutting edge (truth metric); a rigid tool holder: the tip


class TruthPlant:
    """Frozen structure of the truth plant for one control period and substep count."""

    def __init__(self, params: TruthParams, *, initial_state: str = "demagnetized",
                 prefield_A_per_m: float = 0.0) -> None:
        """`initial_state`: the HEM's magnetic state before control (rtctl.model's
        `HEM.initial`; "paper": +prefield, 0 = current limit × turns, then 0); its remanence
        is absorbed in M0, so the rod starts at rest (0 when demagnetized: same bits)."""
        p = params
        self.params = p
        self.period_ns = p.period_ns
        m = self.substeps = p.substeps
        self.h_s = p.period_s / m
        self.hem = SweepHEM.from_config(p.hysteresis, points=p.points)
        self.initial_state = initial_state
        self._hem0 = self.hem.initial(initial_state, prefield_A_per_m
                                      or p.current_limit_A * p.turns_per_m)
        self._remanence = self.hem.magnetization(self._hem0)
        self.rod = LiftedRod(rod_model(p.plant, p.elements), p.period_s, m)
        self.delay_substeps, self.delay_fraction = latency_split(p)
        self.latency_s = (self.delay_substeps + self.delay_fraction) * self.h_s
        self._delay_rows = self.delay_substeps + (self.delay_fraction > 0.0)
        self.watchdog_ns = int(round(p.watchdog_s * 1e9))
        self.node_offsets_ns = np.array([j * p.period_ns // m for j in range(m)], dtype=np.int64)
        frac = np.arange(m + 1) / m
        # Substep intervals as flat (2m,) arrays s_0, e_0, s_1, e_1, … (the rod's input order).
        self._ramp = _frozen(np.stack((frac[:-1], frac[1:]), axis=1).ravel())
        self._M0_rest_sq = p.M0_A_per_m ** 2
        self._loop = _current_loop(p.bandwidth_hz, self.h_s, m)
        self._linear = p.hold == "linear"
        # Without delay line and current loop the field over a period is a monotone ramp
        # (or a constant after one step) from the last field: no run split needed.
        self._monotone = self._loop is None and self._delay_rows == 0
        self._M0 = p.M0_A_per_m - self._remanence
        self._chi = self.hem.chi_m
        self._mr_n = self.hem.MR_A_per_m / self.hem.n_hysterons
        self._a_a1 = p.plant.A * p.a1
        self._drifts = bool(p.drift_per_s)
        self._disturbed = p.disturbance_force_N != 0.0
        self._zeros_se = _frozen(np.zeros(2 * m))
        self._zeros_m = _frozen(np.zeros(m))
        # The constants of the per-substep algebra as (2m,) arrays: an array–array ufunc is
        # ~0.15 µs cheaper than one with a Python scalar, and the products are the same
        # IEEE operations (bit-for-bit the scalar forms).
        self._turns_v = _const(p.turns_per_m, m)
        self._chi_v = _const(self._chi, m)
        self._M0_v = _const(self._M0, m)
        self._mr_v = _const(self._mr_n, m)
        self._M0sq_v = _const(self._M0_rest_sq, m)
        self._aa1_v = _const(self._a_a1, m)
        self._W_dot = self.rod.W.dot
        self._n_x = self.rod.n_states

    # ----------------------------------------------------------------- states
    def rest_state(self, t_ns: int = 0) -> PlantState:
        """At rest at t_ns: HEM in the initial state, rod at rest, zero current, no command."""
        return PlantState(int(t_ns), self._hem0, np.zeros(self.rod.n_states), 0.0,
                          0.0, np.zeros((self._delay_rows, 2)), NO_COMMAND)

    def tip_m(self, state: PlantState) -> float:
        """True tip position at state.t_ns (m)."""
        return float(state.x[self.rod.model.elements - 1])

    def output_on(self, state: PlantState, t_ns: int, fault_mask: int) -> bool:
        """Amplifier output enabled (`plant_sim.amplifier.output_on`)."""
        return output_on(state.command, t_ns, self.watchdog_ns, fault_mask)

    def amplifier_status(self, state: PlantState, t_ns: int,
                         fault_mask: int) -> tuple[AmplifierState, int]:
        """(AmplifierStatus.state, fault_code) the amplifier reports at t_ns."""
        return amplifier_status(state.command, t_ns, self.watchdog_ns, fault_mask)

    # ----------------------------------------------------------------- step
    def step(self, state: PlantState, command: AmpCommand | None, t_ns: int,
             fault_mask: int = 0) -> tuple[PlantState, PeriodSamples]:
        """Advance one control period from t_ns = state.t_ns; `command` is the newest one
        received at t_ns (None: none arrived, the previous stays in force). Pure.

        Substep quantities are flat (2m,) arrays of interval start/end values s_0, e_0, …;
        the samples are their starts (every other value)."""
        if t_ns != state.t_ns:
            raise ValueError(f"step at t_ns = {t_ns} but the state is at {state.t_ns}")
        cmd_in = state.command if command is None else command
        if output_on(cmd_in, t_ns, self.watchdog_ns, fault_mask):
            target = setpoint_A(cmd_in.current_A, self.params.current_limit_A,
                                state.ramp_end_A, fault_mask)
            if self._linear:
                start = state.ramp_end_A
                cmd = self._ramp * (target - start)        # = start + (target − start)·frac
                cmd += start
            else:                    # held at the setpoint reached at t_k; steps at t_{k+1}
                cmd = np.full(2 * self.substeps, state.ramp_end_A)
        else:
            target = 0.0
            cmd = self._zeros_se
        if self._loop is None:
            out, current_end = cmd, target
        else:
            out, current_end = self._loop.respond(state.current_A, cmd)
        if self.delay_fraction:
            coil, delay_line = self._delay_fractional(state.delay_line, out)
        elif self.delay_substeps:
            seq = np.concatenate((state.delay_line.ravel(), out))
            n_coil = 2 * self.substeps
            coil, delay_line = seq[:n_coil], seq[n_coil:].reshape(-1, 2)
        else:
            coil, delay_line = out, state.delay_line
        H = coil * self._turns_v
        sums, hem = self.hem.sweep(state.hem, H, self._monotone)
        if self._drifts:
            M, F_mag = self._force_drifting(H, sums, t_ns * 1e-9)
        else:
            M = H * self._chi_v                  # M = M0 + χ_m H + (M_R/n) Σξ
            M += self._M0_v
            M += sums * self._mr_v
            F_mag = M * M                        # F = A a1 (M² − M0_rest²)
            F_mag -= self._M0sq_v
            F_mag *= self._aa1_v
        n = self._n_x                            # LiftedRod.propagate, inlined:
        if self._disturbed:                      # rod_out = W [x_0; s_0; e_0; …] = [x_m; y; v]
            F_dist = self._disturbance(t_ns)
            rod_out = self._W_dot(np.concatenate((state.x, F_mag + F_dist)))
            dist_samples = F_dist[0::2]
        else:
            rod_out = self._W_dot(np.concatenate((state.x, F_mag)))
            dist_samples = self._zeros_m
        m = self.substeps
        new = PlantState(t_ns + self.period_ns, hem, rod_out[:n], target, current_end,
                         delay_line, cmd_in)
        cmd_samples = cmd[0::2]
        tip = rod_out[n:n + m]
        return new, PeriodSamples(tip, rod_out[n + m:], H[0::2], M[0::2],
                                  F_mag[0::2], dist_samples, cmd_samples,
                                  cmd_samples if out is cmd else out[0::2], tip)

    def _delay_fractional(self, line: np.ndarray,
                          out: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coil intervals (flat (2m,)) and the new delay line for latency (d + f) h, 0 < f < 1.

        Node t_j − (d + f) h lies at fraction 1 − f inside source interval j − d − 1, so the
        node value is s + (1 − f)(e − s) of that interval (the piecewise-linear current at
        t − latency exactly, an interior point: no jump ambiguity); delayed interval j runs
        from node j's value to node j + 1's. The line keeps the last d + 1 source intervals."""
        m = self.substeps
        seq = np.concatenate((line, out.reshape(m, 2)))
        nodes = seq[:, 0] + (1.0 - self.delay_fraction) * (seq[:, 1] - seq[:, 0])
        coil = np.stack((nodes[:m], nodes[1:m + 1]), axis=1).ravel()
        return coil, seq[m:]

    def _force_drifting(self, H: np.ndarray, sums: np.ndarray,
                        t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """M and F_mag with the drifting parameters evaluated at the period start t_s."""
        p = self.params
        chi = self._chi * drift_factor(p, "chi_m", t_s)
        mr = self._mr_n * drift_factor(p, "MR", t_s)
        M = (p.M0_A_per_m * drift_factor(p, "M0", t_s) - self._remanence + chi * H
             + mr * sums)
        F_mag = self._a_a1 * drift_factor(p, "a1", t_s) * (M * M - self._M0_rest_sq)
        return M, F_mag

    def _disturbance(self, t_ns: int) -> np.ndarray:
        """External tip force at the substep starts/ends of the period (step at start_s)."""
        p = self.params
        start_ns = p.disturbance_start_s * 1e9
        t = t_ns + self.node_offsets_ns
        t_end = np.append(t[1:], t_ns + self.period_ns)
        se = np.stack((t >= start_ns, t_end > start_ns), axis=1).ravel()
        return p.disturbance_force_N * se.astype(float)


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _const(value: float, substeps: int) -> np.ndarray:
    """A read-only (2·substeps,) array of one value."""
    return _frozen(np.full(2 * substeps, float(value)))


class _CurrentLoop:
    """First-order current loop di/dt = ω (i_cmd − i), exact per substep for a ramp input.

    Over one substep with i_cmd from s to e: i(h) = a i(0) + (1 − a) s + β (e − s),
    a = e^{−ωh}, β = 1 − (1 − a)/(ωh). Lifted: i_j = a^j i_0 + L_j · [s_0, e_0, …].
    """

    def __init__(self, omega: float, h_s: float, m: int) -> None:
        a = math.exp(-omega * h_s)
        beta = 1.0 - (1.0 - a) / (omega * h_s)
        L = np.zeros((m + 1, 2 * m))
        for j in range(m):
            L[j + 1] = a * L[j]
            L[j + 1, 2 * j] += (1.0 - a) - beta
            L[j + 1, 2 * j + 1] += beta
        self.powers = a ** np.arange(m + 1)
        self.L = L
        self._pairs = np.arange(1, 2 * m + 1) // 2        # node of s_0, e_0, s_1, …: 0, 1, 1, 2…

    def respond(self, i0_A: float, cmd: np.ndarray) -> tuple[np.ndarray, float]:
        """Output intervals, flat (2m,) s_0, e_0, … (continuous: e_j = s_{j+1}), and the end
        current. cmd: flat (2m,) commanded interval start/end currents."""
        nodes = self.powers * i0_A + self.L @ cmd
        return nodes.take(self._pairs), float(nodes[-1])


def _current_loop(bandwidth_hz: float, h_s: float, m: int) -> _CurrentLoop | None:
    return None if bandwidth_hz <= 0 else _CurrentLoop(2 * math.pi * bandwidth_hz, h_s, m)
