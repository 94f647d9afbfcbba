"""Nonlinear optimal open-loop schedule (Eqs. 37–46), discretize-then-optimize.

Problem. With field samples u_1..u_T (u_0 = 0: the amplifier starts from zero current), the
sampled transducer gives F_k = F(M0 + M_HEM(u_0..u_k)) and the rod in standard form
z_{k+1} = Φ z_k + Γ F_k, y_k = C z_k + D F_k (hold-matched; Eq. 20 for the trapezoid). Minimize

    J(u) = Σ_k ½ Q Δt (y_k − r_k)² + ½ R Δt u_k² + ½ P (y_T − r_T)²     (Eqs. 23–24, 33).

Its first-order conditions — state equation, adjoint recursion, control condition — are the
discrete counterpart of the two-point boundary value problem Eqs. 37–40 (Eq. 40 when Φ, Γ are
the trapezoid's). They are solved by a quasi-Newton iteration (Eqs. 42–43) whose Jacobian
(Eqs. 44–45) is block-banded: at an iterate the force is linearized as F ≈ F^i + g (u − u^i)
with the *tangent* gain g_k = dF/dM · χ_tan,k (quadratic coupling and hysteresis slope), and the
linear–quadratic subproblem's KKT system is factored by Riccati sweeps (`rtctl.design.riccati`,
the structured LU of Eq. 46 and the Appendix) and solved.

Robustness. The paper keeps ∂B/∂u constant (Remark 1): with the quadratic coupling the true
gain varies by ~3× over the stroke and that chord iteration diverges. Here (i) the Jacobian uses
the tangent gain, (ii) a step is accepted only if it lowers J (backtracking), and (iii) the LU
is reused while it keeps converging fast and refactored otherwise ("factor once per change").

Reach. The quadratic law F = A a1 (M² − M0²) has a floor: the largest pull is
F_min = −A a1 M0², at M = 0 (the bias fully cancelled), where the gain dF/dM = 2 A a1 M
vanishes (and turns negative below). A reference whose samples need more pull than that has no
schedule that follows it, and the solve stalls there (the Newton step is unbounded along
samples of zero gain; measured: the 8-lobe, 100 µm part at 2 kHz converges at 748 and 770 Hz
of lobe frequency and stalls from 780 Hz on: 5850–6120 rpm). Close to the floor the gain is
small and the solve converges or stalls by the window (windows needing 0.956 of the floor
stalled, 0.963–0.984 converged; all up to 0.945 converged): `REACH_FRACTION`. The pull a
reference needs is found before iterating (`required_force_N`: the design model's rod inverted
at the samples, the LQ subproblem with unit gain, Eqs. 31–36 in force; `solve` takes it from
its first LQ step) and compared with the floor (`check_reach`): beyond REACH_FRACTION of it,
refused as a ReachError naming the keys. The continuous rod needs far less (−746 N at 800 Hz
against the floor's −5672 N); the samples need more (−5979 N) because between setpoints the
amplifier ramps linearly (the first-order hold, Eq. 20), which at 2.5 samples a period passes
only 0.58 of the amplitude the rod passes at rest: the limit is the rate, not the actuator
(at 3 kHz the same part needs −3626 N). `reach_rate_hz` finds a rate that works.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rtctl.design.riccati import LQFactor, LQTracker
from rtctl.model.transducer import SampledResponse, SampledTransducer


class DesignError(RuntimeError):
    """The design could not be computed (e.g. the nonlinear solve did not converge)."""


class ReachError(DesignError):
    """The reference needs more pull than the quadratic force law can give at this rate."""

    def __init__(self, message: str, need_N: float, floor_N: float) -> None:
        super().__init__(message)
        self.need_N = need_N
        self.floor_N = floor_N

    def __reduce__(self):           # picklable across a process pool (the sweep's workers)
        return (type(self), (str(self), self.need_N, self.floor_N))


#: The largest fraction of the quadratic law's floor a reference may need: M ≥ √0.05 M0
#: = 0.22 M0, the gain dF/dM at least 22 % of its value at rest (module docstring, Reach).
REACH_FRACTION = 0.95

#: Keys a user changes to bring a part within reach (named by ReachError).
REACH_KEYS = ("reference.rpm", "reference.lobes", "reference.harmonics",
              "reference.profile_file", "reference.stroke_m", "reference.rpm_band",
              "loop.rate_hz")


@dataclass(frozen=True)
class Weights:
    """Cost weights of Eq. 24: Q (1/(m²·s)), R (m²/(A²·s)), terminal P (1/m²)."""
    Q: float
    R: float
    P: float


@dataclass(frozen=True)
class SolveReport:
    """How the nonlinear solve went."""
    iterations: int
    residual: float            # ‖Δu‖∞ / max(‖u‖∞, 1 A/m) of the last step
    factorizations: int
    cost: float
    solve_s: float
    converged: bool


@dataclass(frozen=True)
class OptimalSchedule:
    """u*, the design model's response to it and the solve report."""
    u_A_per_m: np.ndarray
    response: SampledResponse
    report: SolveReport


class NonlinearTracker:
    """Solves the nonlinear optimal tracking problem on a sampled transducer model."""

    def __init__(self, model: SampledTransducer, weights: Weights) -> None:
        self.model = model
        self.w = weights
        self.Phi, self.Gamma, self.C, self.D = model.disc.standard_form()

    def _q(self, T: int) -> np.ndarray:
        dt = self.model.disc.dt_s
        q = np.full(T + 1, self.w.Q * dt)
        q[0] = 0.0
        q[-1] += self.w.P
        return q

    def cost(self, u: np.ndarray, resp: SampledResponse, r: np.ndarray) -> float:
        """J(u) of the module docstring."""
        q = self._q(r.size - 1)
        e = resp.y_m - r
        return float(0.5 * np.sum(q * e * e) + 0.5 * self.w.R * self.model.disc.dt_s * (u @ u))

    def lq(self, T: int) -> LQTracker:
        """The LQ subproblem of T steps (weights of Eq. 24 sampled)."""
        return LQTracker(self.Phi, self.Gamma, self.C, self.D, self._q(T),
                         self.w.R * self.model.disc.dt_s)

    def solve_lq(self, g: np.ndarray, c: np.ndarray, r: np.ndarray,
                 lu: LQFactor | None = None) -> tuple[np.ndarray, LQFactor]:
        """Solve the LQ subproblem F = g u + c; returns (u, factor) — reusable while g is."""
        lq = self.lq(r.size - 1)
        if lu is None:
            lu = lq.factor(g)
        return lq.solve(lu, c, r), lu

    def required_force_N(self, r_m: np.ndarray) -> np.ndarray:
        """The force samples F_0..F_T (F_0 = 0) with which the design model's rod follows
        r: the LQ subproblem with unit gain and no affine term (the field weight R is then
        ~1e-6 of the tracking weight's per N², so the samples follow r to well below a
        nanometre). `solve` has it for free: its first LQ step's force g u + c."""
        r = np.asarray(r_m, dtype=float)
        F, _ = self.solve_lq(np.ones(r.size), np.zeros(r.size), r)
        return F

    def check_reach(self, r_m: np.ndarray, force_N: np.ndarray | None = None) -> None:
        """Refuse (ReachError) a reference that needs more pull than REACH_FRACTION of the
        quadratic law's floor −A a1 M0² (module docstring, Reach); nothing to check for the
        linear law.
        `force_N`: the required force if known (default `required_force_N(r_m)`)."""
        law = self.model.law
        if law.law != "quadratic":
            return
        floor = float(law.force_N(0.0))
        F = self.required_force_N(r_m) if force_N is None else np.asarray(force_N)
        k = int(np.argmin(F))
        if F[k] >= REACH_FRACTION * floor:
            return
        dt = self.model.disc.dt_s
        f_hz = _dominant_hz(np.asarray(r_m, dtype=float), dt)
        per = (f"; its main content, {f_hz:.4g} Hz, has {1.0 / (dt * f_hz):.3g} samples a "
               f"period" if f_hz > 0 else "")
        raise ReachError(
            f"the reference is out of the actuator's reach at loop.rate_hz = {1.0 / dt:g}: "
            f"its samples need a pull of {-F[k]:.0f} N (t = {k * dt:.4g} s), "
            f"{F[k] / floor:.1%} of the {-floor:.0f} N the quadratic force law gives at M = 0 "
            f"(A a1 M0², actuator.M0 = {law.M0_A_per_m:g} A/m fully cancelled; at most "
            f"{REACH_FRACTION:.0%} leaves the field authority){per}: between setpoints the "
            f"amplifier ramps linearly and passes less of a fast profile than the rod does. "
            f"Raise loop.rate_hz, or lower reference.rpm, reference.lobes (or the profile's "
            f"harmonics), reference.stroke_m or reference.rpm_band", float(F[k]), floor)

    def solve(self, r_m: np.ndarray, u_init: np.ndarray | None = None, *,
              tolerance: float = 1e-6, max_iterations: int = 50,
              progress: Callable[[int, float, float], None] | None = None) -> OptimalSchedule:
        """Quasi-Newton iteration (Eqs. 42–46) with tangent Jacobian and backtracking."""
        t0 = time.perf_counter()
        r = np.asarray(r_m, dtype=float)
        u = np.zeros(r.size) if u_init is None else np.array(u_init, dtype=float)
        u[0] = 0.0
        resp = self.model.respond(u)
        J = self.cost(u, resp, r)
        lu, g_lu, n_fact, residual, last_ratio = None, None, 0, np.inf, 1.0
        moved = np.inf              # how much u changed in the last accepted step
        stalled = False
        for it in range(1, max_iterations + 1):
            if lu is None or last_ratio > 0.25:
                g_lu, lu = resp.gain_N_per_A_per_m.copy(), None
                n_fact += 1
            c = resp.force_N - g_lu * u
            cand, lu = self.solve_lq(g_lu, c, r, lu)
            if it == 1:     # before the first step: is r within reach? (its force g u + c)
                self.check_reach(r, g_lu * cand + c)
            step = cand - u
            u_new, resp_new, J_new, tau = self._backtrack(u, step, J, r)
            if u_new is None:            # no decrease: refactor once, else stalled
                if last_ratio > 0.25 and it > 1 and n_fact > 1:
                    residual = float(np.max(np.abs(step)) / max(np.max(np.abs(u)), 1.0))
                    stalled = True
                    break
                lu, last_ratio = None, 1.0
                continue
            new_res = float(np.max(np.abs(u_new - u)) / max(np.max(np.abs(u_new)), 1.0))
            last_ratio = 1.0 if tau < 1.0 or not np.isfinite(residual) else new_res / residual
            u, resp, J, residual = u_new, resp_new, J_new, new_res
            moved = new_res
            if progress is not None:
                progress(it, residual, J)
            if residual <= tolerance:
                break
        converged = residual <= tolerance or self._stalled_ok(residual)
        report = SolveReport(it, residual, n_fact, J, time.perf_counter() - t0, converged)
        if not converged and stalled and np.isfinite(moved):
            raise DesignError(
                f"nonlinear solve stalled: no step lowers the cost after {it} iterations "
                f"({n_fact} factorizations), the field last moving by {moved:.3g} of its "
                f"peak, more than design.tolerance = {tolerance:.3g} (the hysteresis "
                f"quadrature's staircase: more iterations do not help); design.tolerance = "
                f"{_round_up(moved)} accepts this solve's last step, or check that the "
                f"reference is reachable within the actuator's stroke")
        if not converged:
            raise DesignError(
                f"nonlinear solve did not converge: residual {residual:.3g} > tolerance "
                f"{tolerance:.3g} after {it} iterations ({n_fact} factorizations); raise "
                f"design.max_iterations, loosen design.tolerance, or check that the "
                f"reference is reachable within the actuator's stroke")
        return OptimalSchedule(u, resp, report)

    def _stalled_ok(self, residual: float) -> bool:
        """A stall at the quadrature's resolution (a few hysteron flips) counts as converged."""
        hem = self.model.hem
        return residual * 2e4 <= 4.0 * hem.step_magnetization_A_per_m / hem.chi_m

    def _backtrack(self, u, step, J, r, shrink: float = 0.5, tries: int = 8):
        tau = 1.0
        for _ in range(tries):
            u_try = u + tau * step
            resp = self.model.respond(u_try)
            J_try = self.cost(u_try, resp, r)
            if np.isfinite(J_try) and J_try < J:
                return u_try, resp, J_try, tau
            tau *= shrink
        return None, None, J, 0.0


def _round_up(x: float) -> str:
    """x rounded up to two significant digits, as the configuration would take it."""
    e = math.floor(math.log10(x)) - 1
    return f"{math.ceil(x / 10.0 ** e - 1e-9) * 10.0 ** e:.2g}"


def _dominant_hz(r: np.ndarray, dt_s: float) -> float:
    """The frequency (Hz) of the largest spectral line of the rate of r, the content that
    needs force (not the slow ramps of the envelope); 0 if r is constant."""
    if r.size < 5:
        return 0.0
    spec = np.abs(np.fft.rfft(np.diff(r)))
    spec[0] = 0.0
    k = int(np.argmax(spec))
    return float(np.fft.rfftfreq(r.size - 1, dt_s)[k]) if spec[k] > 0 else 0.0


#: Rates `reach_rate_hz` tries, as multiples of the configured one.
REACH_RATE_FACTORS = (1.25, 1.5, 1.75, 2.0, 2.5, 3.0, 4.0)


def reach_rate_hz(cfg, r_of_t: Callable[[np.ndarray], np.ndarray], duration_s: float,
                  factors: tuple = REACH_RATE_FACTORS) -> float | None:
    """The lowest loop rate of `factors` × loop.rate_hz at which the reference r(t) over
    [0, duration_s] is within reach (`NonlinearTracker.check_reach` on the design model
    sampled at that rate), rounded to 100 Hz; None if none is."""
    for f in factors:
        rate = 100.0 * math.ceil(cfg.loop.rate_hz * f / 100.0 - 1e-9)
        model = SampledTransducer.from_config(cfg, 1.0 / rate)
        t = np.arange(int(round(duration_s * rate)) + 1) / rate
        tracker = NonlinearTracker(model, Weights(cfg.design.Q, cfg.design.R, 0.0))
        try:
            tracker.check_reach(r_of_t(t))
        except ReachError:
            continue
        return rate
    return None
