"""The loop the learner acts on, and the start-up stability check of the update law (1).

Loop model. T(z) (m/N) is the response from the table's force v (added to the setpoint of
sample m) to the measured tip y_m: the plant P(z) = C (zI − Φ)⁻¹ Γ + D from the setpoint of
sample m (the command c_m, decided at cycle m − 1) to the sample read at t_m, the perturbation
controller K(z) = C_c (zI − A_c)⁻¹ B_c + D_c deciding the next setpoint from y_j (z⁻¹), and a
truth gain γ × the model's. P is the design's timing-true model (`rtctl.design.lqg`: the
command delay τ_c and the sensor delay τ_s, fractional ones included, so the learner's phase
has them): with the estimator's model e' = F e + B c, δy = H e without its disturbance state,
the state p_m = e_m − B c_m gives Φ = F, Γ = F B, C = H, D = H B (n_d = 0: the delays are
inside P; a loop model built by hand may still give n_d whole samples of extra delay):

    y = γ z^{−n_d} P (z⁻¹ K y + v)   ⇒   T = γ z^{−n_d} P / (1 − γ z^{−n_d−1} P K).

The controller has integral action (the Kalman filter's disturbance state d): K has a pole at
z = 1, where the quotient above is ∞/∞ (T(1) = 0: the integrator takes the DC). T is therefore
never evaluated as that quotient: the loop is assembled as one state-space system
(A_cl, B_cl, C_cl, D_cl) with state [x; ê; δF_prev; q_1..q_nd] and T(z) = C_cl (zI − A_cl)⁻¹
B_cl + D_cl, which is finite on the whole unit circle whenever A_cl is stable. A_cl's spectral
radius is checked first: a loop that is not asymptotically stable (at any γ of the band) is
refused with a LearningError instead of being inverted at a pole.

Stability of (1) (checked at start-up by `check_stability`; a failing setting raises
`LearningError`, a `ConfigError`, exit 78). With a truth whose gain is γ times the model's,
harmonic k of the error contracts each period by

    ρ_k(γ) = q_k · |1 − L e^{iω_k(ℓ−1)} Ĥ_k T_k(γ)|                                         (2)

and (1) converges iff ρ_k < 1 for all k. We require max_γ ρ_k ≤ 1 − margin over γ ∈ [1 − δ,
1 + δ] (δ = model_uncertainty, default 0.3) on every learned harmonic, and ρ_k ≤ 1 (bounded)
on the ones the learner leaves alone (L |Ĥ_k T_k| < 0.01, e.g. DC under integral action).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rtctl.design.playback import HOT, HOT_I
from rtctl.design.schedule import Schedule
from rtctl.learning.errors import LearningError
from rtctl.runtime.controller import AngleLQGController, LQGController
from rtctl.runtime.learner import LearningDesign

#: A loop whose slowest mode decays by less than this per sample is not asymptotically stable
#: for the learner: (zI − A) would be (nearly) singular on the unit circle.
STABILITY_MARGIN_PER_SAMPLE = 1e-6


# ---------------------------------------------------------------------------- loop model
def _flat_row(ctrl: AngleLQGController, g_bar: float) -> tuple:
    """An orbit row with the nominal at zero and the tangent gain at ḡ (the probe's)."""
    row = [0.0] * len(HOT)
    row[HOT_I["g_next_N_per_A_per_m"]] = g_bar
    return tuple(row)


def controller_state_space(sched: Schedule, *, feedback: bool = True, j: int = 0):
    """(A_c, B_c, C_c, D_c) of the perturbation controller as the loop runs it.

    Probed from `LQGController` itself, so the model follows the control law: it is linear in
    its estimate and the measurement (a feedforward is the zero-input offset and drops out).
    The probe runs on a copy of the schedule with a constant tangent gain ḡ, so the field ↔
    force conversion is exact whichever sample the controller converts at. Input δy_j (m),
    state ê_{j|j−1}, output the force command δF (N) of the setpoint decided at cycle j:
    ê_{j+1|j} = A_c ê_{j|j−1} + B_c δy_j,   δF = C_c ê_{j|j−1} + D_c δy_j.
    """
    g_bar = float(sched.meta["g_bar_N_per_A_per_m"])
    if getattr(sched, "layout", "time") == "orbit":      # one set of gains: any row will do
        ctrl = AngleLQGController(sched, feedback=feedback)
        ctrl.set_row(_flat_row(ctrl, g_bar))
        j, y_star = 0, 0.0
    else:
        flat = Schedule(dict(sched.arrays,
                             g_star_N_per_A_per_m=np.full(sched.steps + 1, g_bar)), sched.meta)
        ctrl = LQGController(flat, feedback=feedback)
        j = min(max(j, 0), sched.steps - 1)
        y_star = float(np.asarray(sched.y_meas_star_m)[j])
    ne = ctrl.kf.F.shape[0]

    def step(x: np.ndarray, dy: float) -> tuple[np.ndarray, float]:
        ctrl.kf.x = x.reshape(-1, 1).copy()
        ctrl.correct(j, y_star + dy)
        du = ctrl.feedback_field(j)
        ctrl.predict(j, du)
        return np.asarray(ctrl.kf.x, dtype=float)[:, 0].copy(), du * g_bar

    x0, f0 = step(np.zeros(ne), 0.0)
    A = np.zeros((ne, ne))
    C = np.zeros(ne)
    for i in range(ne):
        x1, f1 = step(np.eye(ne)[i], 0.0)
        A[:, i], C[i] = x1 - x0, f1 - f0
    x1, f1 = step(np.zeros(ne), 1.0)
    return A, x1 - x0, C, f1 - f0


@dataclass(frozen=True)
class LoopModel:
    """The pieces of T: the plant (Φ, Γ, C, D) from a sample's setpoint to the sample read
    then, an extra command delay n_d and the controller (A_c, B_c, C_c, D_c), or None when
    the loop runs without feedback (K = 0)."""
    Phi: np.ndarray
    Gamma: np.ndarray
    C: np.ndarray
    D: float
    delay_samples: int
    controller: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None


def loop_model(sched: Schedule, *, feedback: bool = True, j: int = 0) -> LoopModel:
    """The schedule's timing-true plant (module docstring) and, with feedback, its controller
    at j."""
    F = np.asarray(sched.kf_F, dtype=float)
    B = np.asarray(sched.kf_B, dtype=float)[:, 0]
    H = np.asarray(sched.kf_H, dtype=float)[0]
    m = F.shape[0] - (1 if sched.meta["disturbance_state"] else 0)
    F, B, H = F[:m, :m], B[:m], H[:m]
    ctrl = None
    if feedback:
        Ac, Bc, Cc, Dc = controller_state_space(sched, feedback=True, j=j)
        ctrl = (Ac, Bc, Cc, float(Dc))
    return LoopModel(F, F @ B, H, float(H @ B), 0, ctrl)


def closed_loop(model: LoopModel, gamma: float = 1.0):
    """(A, B, C, D) of v → y for a truth gain γ: state [x; ê; δF_prev; q_1..q_nd].

    u_m = q_nd (or δF_prev + v_m without delay) is the force reaching the rod at sample m,
    y_m = γ (C x_m + D u_m); the controller reads y_m, its output δF_m is held one sample
    (δF_prev), and the command δF_prev + v enters the delay line q_1 → … → q_nd.
    """
    npl, nd = model.Phi.shape[0], model.delay_samples
    nc = 0 if model.controller is None else model.controller[0].shape[0] + 1
    ns = npl + nc + nd
    ix, ie, iw = slice(0, npl), slice(npl, npl + nc - 1), npl + nc - 1   # ê and δF_prev
    E_u, F_u = np.zeros(ns), 0.0                 # u = E_u s + F_u v
    if nd > 0:
        E_u[ns - 1] = 1.0
    else:
        F_u = 1.0
        if nc:
            E_u[iw] = 1.0
    Cy = np.zeros(ns)
    Cy[ix] = gamma * model.C
    Cy += gamma * model.D * E_u
    Dy = gamma * model.D * F_u
    A, B = np.zeros((ns, ns)), np.zeros(ns)
    A[ix, ix] = model.Phi
    A[ix] += np.outer(model.Gamma, E_u)
    B[ix] = model.Gamma * F_u
    if nc:
        Ac, Bc, Cc, Dc = model.controller
        A[ie, ie] = Ac
        A[ie] += np.outer(Bc, Cy)
        B[ie] = Bc * Dy
        A[iw, ie] = Cc
        A[iw] += Dc * Cy
        B[iw] += Dc * Dy
    if nd > 0:
        q0 = npl + nc
        if nc:
            A[q0, iw] = 1.0
        B[q0] = 1.0
        for i in range(1, nd):
            A[q0 + i, q0 + i - 1] = 1.0
    return A, B, Cy, Dy


def spectral_radius(A: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def require_stable(A: np.ndarray, what: str) -> None:
    """Raise LearningError unless A is asymptotically stable (so (zI − A) is regular for
    |z| = 1)."""
    rho = spectral_radius(A)
    if not np.isfinite(rho) or rho >= 1.0 - STABILITY_MARGIN_PER_SAMPLE:
        raise LearningError(f"learning needs a stable loop to learn on, but {what} has a pole "
                            f"at |z| = {rho:.6f} (must be < 1)")


def frequency_response(A, B, C, D, z: np.ndarray) -> np.ndarray:
    """C (zI − A)⁻¹ B + D at each z (A checked stable by the caller, |z| = 1)."""
    z = np.atleast_1d(np.asarray(z, dtype=complex))
    lhs = z[:, None, None] * np.eye(A.shape[0]) - A             # (m, n, n), one batched solve
    rhs = np.broadcast_to(B.astype(complex)[:, None], (z.size, B.size, 1))
    return np.linalg.solve(lhs, rhs)[:, :, 0] @ C + D


def _loop_text(model: LoopModel, gamma: float) -> str:
    fb = ("the rod with the schedule's perturbation LQG (controller '…-lqg'; tune design.Q, "
          "design.R or run without feedback)" if model.controller is not None else "the rod")
    return f"{fb} with a plant gain {gamma:.2f} × the model's"


def model_response(model: LoopModel, z: np.ndarray, gamma: float = 1.0) -> np.ndarray:
    """T(z) (m/N) of the assembled loop; raises LearningError if that loop is not stable."""
    A, B, C, D = closed_loop(model, gamma)
    require_stable(A, _loop_text(model, gamma))
    return frequency_response(A, B, C, D, z)


def loop_response(sched: Schedule, z: np.ndarray, gamma: float = 1.0, *,
                  feedback: bool = True, j: int = 0) -> np.ndarray:
    """T(z) (m/N): table force v (added to the setpoint of sample m) → measured tip y_m
    (module docstring), finite on the unit circle, T(1) = 0 under integral action."""
    return model_response(loop_model(sched, feedback=feedback, j=j), z, gamma)


def rod_dc_gain_m_per_N(sched: Schedule) -> float:
    """G_dc = C (I − Φ)⁻¹ (Γ0 + Γ1): static tip displacement per newton (= 1/(YA/L + kL))."""
    Phi = np.asarray(sched.Phi, dtype=float)
    require_stable(Phi, "the rod model (its discrete Φ)")
    rhs = np.asarray(sched.Gamma0, dtype=float) + np.asarray(sched.Gamma1, dtype=float)
    return float(np.asarray(sched.C, dtype=float) @ np.linalg.solve(np.eye(Phi.shape[0]) - Phi,
                                                                   rhs))


# ---------------------------------------------------------------------------- stability
@dataclass(frozen=True)
class StabilityReport:
    """Per-harmonic contraction factors ρ_k of Eq. (2) (worst over the γ band)."""
    harmonics_hz: np.ndarray
    factor: np.ndarray           # max_γ ρ_k(γ)
    learned: np.ndarray          # bool: harmonics the learner acts on
    worst: float                 # over the learned harmonics
    worst_hz: float
    required: float              # 1 − margin
    feedback_effect: float       # max_k≥1 |T_k − T_open,k| / |T_open,k| (the LQG's share)


def stability_report(design: LearningDesign, sched: Schedule, *,
                     model_uncertainty: float = 0.3, margin: float = 0.05) -> StabilityReport:
    """ρ_k of Eq. (2) at the period's harmonics k = 0..N/2 from the schedule's model.

    Raises LearningError if the loop itself is unstable somewhere in the γ band."""
    n = design.period_samples
    k = np.arange(n // 2 + 1)
    z = np.exp(2j * np.pi * k / n)
    nominal = np.abs(design.learn * design.loop_response_m_per_N)
    learned = nominal >= 0.01 * max(design.gain, 1e-12) * design.q
    worst = np.zeros(k.size)
    model = loop_model(sched, feedback=design.feedback, j=design.learn_first)
    for gamma in np.linspace(1.0 - model_uncertainty, 1.0 + model_uncertainty, 7):
        T = model_response(model, z, gamma)
        worst = np.maximum(worst, np.abs(design.q - design.learn * T))
    t_open = model_response(loop_model(sched, feedback=False), z[1:], 1.0)
    effect = (float(np.max(np.abs(design.loop_response_m_per_N[1:] - t_open) / np.abs(t_open)))
              if t_open.size else 0.0)
    masked = np.where(learned, worst, 0.0)
    i = int(np.argmax(masked))
    return StabilityReport(k * design.rate_hz / n, worst, learned, float(masked[i]),
                           float(k[i] * design.rate_hz / n), 1.0 - margin, effect)


def check_stability(design: LearningDesign, sched: Schedule, *,
                    model_uncertainty: float = 0.3, margin: float = 0.05) -> StabilityReport:
    """Eq. (2) at start-up; raises LearningError naming the settings if it fails."""
    rep = stability_report(design, sched, model_uncertainty=model_uncertainty, margin=margin)
    bad = (rep.learned & (rep.factor > rep.required)) | (~rep.learned & (rep.factor > 1 + 1e-9))
    if not np.any(bad):
        return rep
    i = int(np.argmax(np.where(bad, rep.factor, -1.0)))
    hint = "" if design.lead_cycles == 1 else (
        ", or set learning.lead_cycles = 1 (the command delay the model already covers)")
    raise LearningError(
        f"learning.gain = {design.gain!r}, learning.lead_cycles = {design.lead_cycles!r}, "
        f"learning.filter_hz = {design.filter_hz!r} would not converge: the error at "
        f"{rep.harmonics_hz[i]:.0f} Hz changes by a factor {rep.factor[i]:.3f} per period "
        f"(needs ≤ {rep.required:.3f} with the plant gain anywhere within "
        f"±{model_uncertainty:.0%} of the model); lower learning.gain or learning.filter_hz"
        f"{hint}")
