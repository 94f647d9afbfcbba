"""The per-cycle control law: stored schedule plus perturbation LQG (Eqs. 50–57).

At cycle j of the schedule (time t_j) the loop has the newest measurement y_j, taken at
t_j − τ_s (design.sensor_delay_s), and decides the setpoint c_{j+1} the command ramp reaches at
t_{j+1}, which acts τ_c (design.delay_s) later (see `rtctl.design.lqg`):

    δy_j = y_j − y*(t_j − τ_s)                          (Eq. 47 at the sample's instant)
    ê_j|j = ê_j|j−1 + K_kf (δy_j − H ê_j|j−1)          (filterpy update_steadystate, Eq. 52)
    δc_{j+1} = −K_fb [δx̂_j; q̂_j + d̂_j] − d̂_j          (Eq. 50, force coordinates; the
                                                          regulator sees the total force)
    δu_{j+1} = δc_{j+1} / g_{j+1}                        (local tangent gain)
    u_{j+1} = u*_{j+1} + c_{j+1} + δu_{j+1}             (c: learned correction, if any)

With a command delay the schedule u* was solved against the reference advanced by τ_c, so the
stored x*, y* are the nominal at the truth's instants (`rtctl.design.timing.timing_series`).
    ê_{j+1|j} = F ê_j|j + B g δu_applied                (filterpy predict_steadystate)

δu_applied is what was really sent after the current and slew limits, so the estimator always
knows the true input. The estimator state is e = [δx; q; w; d] (q: the force commands still
to act; w: the delayed output parts the samples will report; d: disturbance, N).
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.kalman import KalmanFilter

from rtctl.design.playback import HOT, HOT_I
from rtctl.design.schedule import Schedule

#: Memory of the latency-error estimate (s): its sums forget with this time constant, so a
#: latency that changes during a run is followed (a few periods of a 100 Hz profile), and
#: never fewer than LATENCY_MEMORY_SAMPLES samples at low rates.
LATENCY_MEMORY_S = 0.05
LATENCY_MEMORY_SAMPLES = 50.0
#: Share of a full memory of fused samples (forgetting-weighted) before the loop may act on
#: the estimate: ~2.3 memories (115 ms at 2 kHz), past the ramp-in, where a gain mismatch
#: correlates with the slope (χ_m, M0 −10 %, kL, cD +10 %: 1087 ± 301 µs read at 20 samples).
LATENCY_MIN_MEMORY_SHARE = 0.9


class LQGController:
    """Holds the schedule arrays, the gains and the filterpy KalmanFilter (its state).

    Per-cycle values are read from Python lists (indexing a list and float arithmetic cost a
    fraction of numpy scalar operations), and the feedback force and the estimate's tip
    position and velocity come from one product `G ê` with G = [k_F; tip selector]."""

    def __init__(self, sched: Schedule, feedback: bool = True) -> None:
        self._series(sched)
        dt = 1.0 / sched.rate_hz
        self.feedback = bool(feedback)
        self.g_bar = float(sched.meta["g_bar_N_per_A_per_m"])
        self.K_fb = np.asarray(sched.K_fb, dtype=float)
        self.n_reg = self.K_fb.size
        self.command_slots = int(sched.meta["timing"]["command_slots"])
        self.disturbance = bool(sched.meta["disturbance_state"])
        self.tip_sel = np.asarray(sched.tip_selector, dtype=float)
        ne = sched.kf_F.shape[0]
        kf = KalmanFilter(dim_x=ne, dim_z=1, dim_u=1)
        kf.F = np.array(sched.kf_F, dtype=float)
        kf.B = np.array(sched.kf_B, dtype=float)
        kf.H = np.array(sched.kf_H, dtype=float)
        kf.Q = np.array(sched.kf_Q, dtype=float)
        kf.R = np.array(sched.kf_R, dtype=float)
        kf.P = np.array(sched.kf_P, dtype=float)
        kf.K = np.array(sched.kf_K, dtype=float)
        self.kf = kf
        self.G = np.vstack([self.force_gain_row(ne), self.tip_sel])
        self._Gx = np.zeros((3, 1))
        self._Gx_flat = self._Gx.reshape(3)         # a view: what np.dot(..., out=) fills
        self.tip_estimate = (float("nan"), float("nan"))
        self._z = np.zeros((1, 1))
        self._u = np.zeros((1, 1))
        self._lat_forget = float(np.exp(-dt / max(LATENCY_MEMORY_S,
                                                  LATENCY_MEMORY_SAMPLES * dt)))
        self._lat_min_n = LATENCY_MIN_MEMORY_SHARE / (1.0 - self._lat_forget)
        F = np.asarray(kf.F, dtype=float)              # shadow filter (latency_error_s)
        K = np.asarray(kf.K, dtype=float).reshape(-1, 1)
        self._H_row = np.asarray(kf.H, dtype=float).reshape(-1)
        self._F_shadow = F
        ne = F.shape[0]
        # one product a cycle: [s'; φ] = M [s; w], M = [[F (I − K H), F K], [−H, 1]]
        M = np.zeros((ne + 1, ne + 1))
        M[:ne, :ne] = F @ (np.eye(ne) - K @ self._H_row.reshape(1, -1))
        M[:ne, ne] = (F @ K).reshape(-1)
        M[ne, :ne] = -self._H_row
        M[ne, ne] = 1.0
        self._M_shadow = M
        self._z_shadow = np.zeros(ne + 1)
        self._out_shadow = np.zeros(ne + 1)
        self._pending = (-1, None)                     # (j, ν) of this cycle's correct()
        self.reset()

    def _series(self, sched: Schedule) -> None:
        """The time schedule's per-index nominal values (lists: cheap to index per cycle)."""
        self.u_star = np.asarray(sched.u_star_A_per_m, dtype=float).tolist()
        self.y_nominal = np.asarray(sched.y_meas_star_m, dtype=float).tolist()
        dt = 1.0 / sched.rate_hz
        self.v_nominal = (np.gradient(np.asarray(sched.y_meas_star_m, dtype=float), dt).tolist()
                          if sched.steps > 0 else [0.0])
        self.r = np.asarray(sched.r_m, dtype=float).tolist()
        self.r_meas = np.asarray(sched.r_meas_m, dtype=float).tolist()
        self.du_ff = np.asarray(sched.du_ff_A_per_m, dtype=float)
        self.g = np.asarray(sched.g_star_N_per_A_per_m, dtype=float).tolist()
        self.steps = sched.steps
        x_star = np.asarray(sched.x_star, dtype=float)
        n = sched.Phi.shape[0]
        self.tip_pos_star = x_star[:, n // 2 - 1].tolist()
        self.tip_vel_star = x_star[:, n - 1].tolist()

    # The nominal at schedule index j (time schedule); `AngleLQGController` serves the same
    # from the row of the cycle's spindle angle.
    def _y_nom(self, j: int) -> float:
        return self.y_nominal[j]

    def _v_nom(self, j: int) -> float | None:
        """ẏ* at j, None outside the schedule (no latency information there)."""
        return self.v_nominal[j] if 0 <= j < len(self.v_nominal) else None

    def _g_next(self, j: int) -> float:
        return self.g[min(j + 1, self.steps)]

    def _tip_star(self, j: int) -> tuple[float, float]:
        jj = min(max(j, 0), self.steps)
        return self.tip_pos_star[jj], self.tip_vel_star[jj]

    def force_gain_row(self, ne: int) -> np.ndarray:
        """k_F with δF_{j+1} = k_F ê_j|j (Eq. 50 in force coordinates, module docstring).

        With a disturbance state d the regulator acts on the total force: its input is
        s = ê[:n_reg] with d added to the commands in flight q (the last `command_slots` of s),
        and the loop supplies δc = −K_fb s − d, so k_F[:n_reg] = −K_fb and
        k_F[d] = −(Σ K_fb[q] + 1); d is the estimate's last state."""
        row = np.zeros(ne)
        row[: self.n_reg] = -self.K_fb
        if self.disturbance:
            tail = self.K_fb[self.n_reg - self.command_slots:]
            row[ne - 1] = -(float(tail.sum()) + 1.0)
        return row

    def reset(self) -> None:
        """Zero the perturbation estimate and the timing-offset sums (start of a run)."""
        self.kf.x = np.zeros((self.kf.F.shape[0], 1))
        self._s_dy_v = 0.0
        self._s_v_v = 0.0
        self._shadow = np.zeros(self.kf.F.shape[0])
        self._pending = (-1, None)
        self._phi = 0.0
        self._s_nu_phi = 0.0
        self._s_phi_phi = 0.0
        self._s_nu_nu = 0.0
        self._n_lat = 0.0

    def correct(self, j: int, y_meas_m: float | None) -> float:
        """Measurement update at schedule index j; returns the innovation (m), 0 if no frame.

        Also accumulates the timing-offset sums (`timing_offset_s`); the latency-error
        estimate takes this cycle's innovation in `predict` (after the send, off the
        sensor-to-command path)."""
        if y_meas_m is None:
            self._pending = (j, None)
            return 0.0
        dy = y_meas_m - self._y_nom(j)
        self._z[0, 0] = dy
        v = self._v_nom(j)
        if v is not None:
            self._s_dy_v += dy * v
            self._s_v_v += v * v
        self.kf.update_steadystate(self._z)
        nu = self.kf.y.item()
        self._pending = (j, nu)
        return nu

    def observe_latency(self, j: int, nu: float | None) -> None:
        """One cycle of the latency-error estimate: the shadow filter and its forgetting sums.

        The shadow is the same steady-state filter run on the measurement error that a latency
        one second longer than designed adds, linearized: w = −ẏ*_j (y*(t − δ) ≈ y* − ẏ* δ).
        Update φ = w − H s, s ← s + K φ; predict s ← F s (predict only when no sample was
        fused, ν = None). φ is what a unit latency error adds to the real innovation ν,
        whatever the feedback does: the estimation error does not depend on the input the
        estimator knows. `rtctl.sim.run.latency_report` replays this from a log."""
        s = self._shadow
        v = self._v_nom(j)
        if nu is None or v is None:
            self._shadow = self._F_shadow @ s
            return
        z, out = self._z_shadow, self._out_shadow
        z[:-1] = s
        z[-1] = -v                              # w
        np.dot(self._M_shadow, z, out=out)      # F (I − K H) s + F K w = F (s + K φ); φ
        phi = float(out[-1])
        self._shadow = out[:-1].copy()
        lam = self._lat_forget
        self._s_nu_phi = lam * self._s_nu_phi + nu * phi
        self._s_phi_phi = lam * self._s_phi_phi + phi * phi
        self._s_nu_nu = lam * self._s_nu_nu + nu * nu
        self._n_lat = lam * self._n_lat + 1.0

    @property
    def latency_error_s(self) -> tuple[float, float]:
        """(δ̂, σ) (s): how much longer the loop's latency is than designed (sensor and command
        together: the innovation sees only their sum), and the estimate's standard deviation.

        Least squares of the innovation on the shadow filter's innovation φ
        (`observe_latency`) over the last ~LATENCY_MEMORY_S: δ̂ = Σ ν φ / Σ φ²,
        σ² = (Σ ν² − δ̂ Σ ν φ) / (n Σ φ²). Unbiased with the loop closed, where
        `timing_offset_s` reads low (lockstep, default scenario, 150 µs sensor latency
        designed at 100 µs: 54 µs, `timing_offset_s` 29 µs). (nan, inf) before the profile
        moves."""
        if self._s_phi_phi <= 0.0:
            return float("nan"), float("inf")
        d = self._s_nu_phi / self._s_phi_phi
        resid = max(self._s_nu_nu - d * self._s_nu_phi, 0.0) / max(self._n_lat, 1.0)
        return d, math.sqrt(resid / self._s_phi_phi)

    @property
    def latency_error_confident_s(self) -> float:
        """δ̂ moved 3σ towards zero (0 when that crosses zero, before
        LATENCY_MIN_MEMORY_SHARE of a full memory of fused samples, or without an estimate):
        the error the loop may act on."""
        return self.confident_latency_error_s(*self.latency_error_s)

    def confident_latency_error_s(self, d: float, sigma: float) -> float:
        """`latency_error_confident_s` of an estimate (δ̂, σ) already read this cycle."""
        if not self._n_lat >= self._lat_min_n or not math.isfinite(d):
            return 0.0
        mag = abs(d) - 3.0 * sigma
        return math.copysign(mag, d) if mag > 0.0 else 0.0

    @property
    def timing_offset_s(self) -> float:
        """How much older (s) the samples are than the design assumed (sensor and command
        delays together, as the measurement sees them), 0 until the profile moves.

        A sample δ older than modelled reads y*(t − τ_s − δ) ≈ y*(t − τ_s) − ẏ* δ, so the
        measured perturbation is δy ≈ −ẏ* δ along the profile: least squares over the run,
        δ̂ = −Σ δy ẏ* / Σ ẏ*² (ẏ* the nominal's slope at each sample's instant). Exact without
        feedback; with the loop closed the feedback removes part of δy and δ̂ reads low
        (lockstep, default scenario: 50 µs off reads 29 µs, 650 µs unmodelled reads 520 µs): a
        detector of a wrong design latency, not yet a measurement of it."""
        return -self._s_dy_v / self._s_v_v if self._s_v_v > 0.0 else 0.0

    def feedback_field(self, j: int) -> float:
        """δu_{j+1} (A/m) from the current estimate (0 when feedback is off).

        Also leaves the estimate's tip position (m) and velocity (m/s) at t_j in
        `tip_estimate` (the same product; call it after `correct`, before `predict`)."""
        np.dot(self.G, self.kf.x, out=self._Gx)
        dF, dp, dv = self._Gx_flat.tolist()
        pos, vel = self._tip_star(j)
        self.tip_estimate = (pos + dp, vel + dv)
        if not self.feedback:
            return 0.0
        return dF / self._g_next(j)

    def predict(self, j: int, du_applied: float) -> None:
        """Time update with the field perturbation really applied at sample j+1; then the
        latency-error estimate takes the innovation `correct` left for sample j."""
        self._u[0, 0] = du_applied * self._g_next(j)
        self.kf.predict_steadystate(self._u)
        jj, nu = self._pending
        if jj == j:
            self.observe_latency(j, nu)
        self._pending = (-1, None)

    def scheduled_field(self, j: int) -> float:
        """u*_j (A/m), zero past its end. With a command delay τ_c the schedule was solved
        against r(t + τ_c): sent at t_j, it acts where the design put it."""
        return self.u_star[j] if 0 <= j <= self.steps else 0.0

    def reference(self, j: int) -> float:
        """r(t_j − τ_s) (m): the reference at the instant the sample read at cycle j was taken
        (design.sensor_delay_s; r(t_j) without one), so that sample minus this is the error
        the learner corrects and the record shows, not the error plus ṙ τ_s."""
        return self.r_meas[min(max(j, 0), self.steps)]

    def estimate(self, j: int) -> tuple[float, float]:
        """Estimated tip position (m) and velocity (m/s) at schedule index j, from the
        current estimate (not for the hot path: `feedback_field` leaves it for free)."""
        pos, vel = self._tip_star(j)
        d = self.tip_sel @ self.kf.x[:, 0]
        return pos + float(d[0]), vel + float(d[1])


class AngleLQGController(LQGController):
    """`LQGController` on the rows of an orbit schedule: `set_row(row)` (or `row = `) each
    RUNNING cycle before `correct`, with the row's `rtctl.design.playback.HOT` values
    (`AnglePlayback.at_cycle`); index arguments are the cycles since the start (for the
    latency estimate's bookkeeping) and do not select the nominal."""

    def _series(self, sched: Schedule) -> None:
        self.steps = 1 << 62                 # the playback says when it is done
        self.row: tuple = (0.0,) * len(HOT)

    def set_row(self, row: tuple) -> None:
        self.row = row

    def _y_nom(self, j: int) -> float:
        return self.row[_H_Y]

    def _v_nom(self, j: int) -> float | None:
        return self.row[_H_V] if j >= 0 else None

    def _g_next(self, j: int) -> float:
        return self.row[_H_G]

    def _tip_star(self, j: int) -> tuple[float, float]:
        row = self.row
        return row[_H_TIP], row[_H_VEL]

    def scheduled_field(self, j: int) -> float:
        """u*_{j+1} of the row: the loop asks for j + 1 at cycle j."""
        return self.row[_H_U]

    def reference(self, j: int) -> float:
        return self.row[_H_R]


#: Where `AngleLQGController` finds its values in a `HOT` row.
_H_U, _H_Y, _H_V, _H_G, _H_R, _H_TIP, _H_VEL = (
    HOT_I[n] for n in ("u_next_A_per_m", "y_meas_star_m", "v_meas_star_m_per_s",
                       "g_next_N_per_A_per_m", "r_meas_m", "tip_position_m",
                       "tip_velocity_m_per_s"))
