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
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rtctl.design.riccati import LQFactor, LQTracker
from rtctl.model.transducer import SampledResponse, SampledTransducer


class DesignError(RuntimeError):
    """The design could not be computed (e.g. the nonlinear solve did not converge)."""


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
        for it in range(1, max_iterations + 1):
            if lu is None or last_ratio > 0.25:
                g_lu, lu = resp.gain_N_per_A_per_m.copy(), None
                n_fact += 1
            cand, lu = self.solve_lq(g_lu, resp.force_N - g_lu * u, r, lu)
            step = cand - u
            u_new, resp_new, J_new, tau = self._backtrack(u, step, J, r)
            if u_new is None:            # no decrease: refactor once, else stalled
                if last_ratio > 0.25 and it > 1 and n_fact > 1:
                    residual = float(np.max(np.abs(step)) / max(np.max(np.abs(u)), 1.0))
                    break
                lu, last_ratio = None, 1.0
                continue
            new_res = float(np.max(np.abs(u_new - u)) / max(np.max(np.abs(u_new)), 1.0))
            last_ratio = 1.0 if tau < 1.0 or not np.isfinite(residual) else new_res / residual
            u, resp, J, residual = u_new, resp_new, J_new, new_res
            if progress is not None:
                progress(it, residual, J)
            if residual <= tolerance:
                break
        converged = residual <= tolerance or self._stalled_ok(residual)
        report = SolveReport(it, residual, n_fact, J, time.perf_counter() - t0, converged)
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
