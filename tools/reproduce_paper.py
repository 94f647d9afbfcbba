"""Reproduce section 4 of the paper (Figs. 4–8) on the paper's own numerical settings.

    python tools/reproduce_paper.py [--out docs] [--quick]

Writes `<out>/paper_reproduction.md` and `<out>/figures/fig*.png`. Every case runs on the
sampled transducer of `rtctl.model.transducer` (HEM hysteresis Eqs. 5–7, FE rod Eqs. 17–21 in
the first-order-hold discretization, force law Eq. 11 with bias unless a case says Eq. 28) at
Δt = 0.01 s, with the paper's weights (Q, R, P = CΠCᵀ; q1, q2, R; V, W). Errors are taken at
the sample instants t_k = kΔt.

Cases (the paper's figure each one stands in for):
- Fig. 4: linear LQ (Eqs. 34–36) on a 2 µm p-p reference, applied to the hysteretic model;
- Fig. 5: the same design on the 100 µm reference (hysteresis and the quadratic coupling);
- Fig. 6: nonlinear optimal tracking (Eqs. 37–46) designed with the linearized coupling
  (Eq. 28, as the paper did) and applied to the quadratic model (Eq. 11); and designed with the
  quadratic coupling (rtctl's default) on the same model;
- Fig. 7: the open-loop schedule started δt = 0.03 s late relative to the reference;
- Fig. 8: the same with perturbation LQG (Eqs. 47–57) — rtctl's runtime control law
  (`rtctl.runtime.controller.LQGController`: a steady-state filterpy Kalman filter on
  δy = y_meas − y*, the regulator designed in force coordinates, δF_{k+1} =
  −K_fb·[ẑ_k; δF_k + d̂_k] − d̂_k, converted to field with the schedule's local tangent gain,
  δu_{k+1} = δF_{k+1}/g*_{k+1}) (+ the paper's δν feedforward, Eqs. 50–51), without and with
  measurement noise; plus an estimator whose W matches the simulated sensor.

The closed-loop simulation steps the plant one sample at a time (a pure step function over
explicit state) and calls the controller exactly as `rtctl.runtime.loop.ControlLoop` does: at
cycle k it measures y_k and decides δu_{k+1} (one sample of input delay, see
`rtctl.design.lqg`). The paper cases set design.delay_s = 0: the delay of Figs. 7–8 is the
fault being simulated, and its compensation here is the paper's δν, not rtctl's delay model.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rtctl.config import Config, load_config  # noqa: E402
from rtctl.design.lqg import delay_feedforward, delay_samples, design_lqg  # noqa: E402
from rtctl.design.pipeline import design_schedule  # noqa: E402
from rtctl.design.reference import reference_m, time_grid_s  # noqa: E402
from rtctl.design.schedule import Schedule  # noqa: E402
from rtctl.model.hysteresis import HEMState  # noqa: E402
from rtctl.model.transducer import SampledTransducer  # noqa: E402
from rtctl.runtime.controller import LQGController  # noqa: E402

#: The paper's numerical settings (sections 4.1.1, 4.2.1, 4.3.1) as config overrides.
PAPER_SETS = (
    "loop.rate_hz=100", "reference.kind=paper",
    "design.Q=1e12", "design.R=1e-10", "design.P=-1",
    "design.q1=1e16", "design.q2=1e11", "design.R_fb=1e-12",
    "design.V=1e8", "design.W=1e-7", "design.delay_s=0",
    # The closed-loop plant below starts demagnetized (plant_start), so the design does too.
    "design.initial_state=demagnetized",
)
DELAY_S = 0.03                  # the paper's δt (section 4.3.1)
NOISE_AMPLITUDE_M = 1e-6        # Fig. 8(b) caption: "random signal with an amplitude of 1 µm"
SMALL_STROKE_M = 2e-6           # Fig. 4: linear regime
LARGE_STROKE_M = 100e-6         # Figs. 5–8
SEED = 20240611
FAST_RATE_HZ = 2000.0           # illustration: the same loop at the machining rate
M0 = 2.75e5                     # Table 1 bias magnetization, A/m (for the text only)
CHI_M = 15.0                    # Table 1 χ_m (for the text only)


@dataclass(frozen=True)
class Profile:
    """The ramp–oscillate–ramp reference (section 4.1.1); the paper does not give numbers."""
    duration_s: float
    ramp_s: float
    frequency_hz: float

    def sets(self) -> tuple[str, ...]:
        return (f"reference.duration_s={self.duration_s}", f"reference.ramp_s={self.ramp_s}",
                f"reference.frequency_hz={self.frequency_hz}")


#: 0.5 s ramp up, three 2 Hz periods, 0.5 s ramp down (an integer number of periods, so
#: the oscillation ends at zero phase and the profile has no jump).
FULL_PROFILE = Profile(2.5, 0.5, 2.0)
QUICK_PROFILE = Profile(1.5, 0.25, 2.0)


@dataclass(frozen=True)
class Trace:
    """One simulated case: sampled reference, tip position, field and magnetization."""
    key: str
    label: str
    design: str
    plant: str
    t_s: np.ndarray
    r_m: np.ndarray
    y_m: np.ndarray
    u_A_per_m: np.ndarray
    M_A_per_m: np.ndarray

    @property
    def error_m(self) -> np.ndarray:
        return self.y_m - self.r_m

    @property
    def rms_m(self) -> float:
        e = self.error_m
        return float(np.sqrt(np.mean(e * e)))

    @property
    def max_m(self) -> float:
        return float(np.max(np.abs(self.error_m)))


def paper_config(profile: Profile, stroke_m: float, extra: tuple[str, ...] = ()) -> Config:
    """The paper's settings, the chosen profile, a stroke and further overrides."""
    return load_config(None, PAPER_SETS + profile.sets() + (f"reference.stroke_m={stroke_m}",)
                       + tuple(extra))


def open_loop_trace(key: str, label: str, design: str, plant_name: str,
                    plant: SampledTransducer, sched: Schedule, u_A_per_m: np.ndarray,
                    dt_s: float) -> Trace:
    """Apply a field sequence to a plant from the demagnetized state and record the case."""
    resp = plant.respond(u_A_per_m)
    t = np.arange(u_A_per_m.size) * dt_s
    return Trace(key, label, design, plant_name, t, sched.r_m, resp.y_m, u_A_per_m,
                 resp.M_A_per_m)


# --------------------------------------------------------------------------- closed loop
@dataclass(frozen=True)
class PlantState:
    """Explicit state of the sampled plant: hysterons, rod state x_k and force F_k."""
    hem: HEMState
    x: np.ndarray
    F_N: float


def plant_start(plant: SampledTransducer) -> PlantState:
    """At rest, demagnetized, F = 0."""
    return PlantState(plant.hem.demagnetized(), np.zeros(plant.disc.Phi.shape[0]), 0.0)


def plant_step(plant: SampledTransducer, s: PlantState, u_A_per_m: float,
               first: bool) -> tuple[float, float, PlantState]:
    """Apply u_k: M_k (HEM), F_k (force law), x_k = Φx_{k−1} + Γ0F_{k−1} + Γ1F_k; (y_k, M_k)."""
    M_hem, hem = plant.hem.step(s.hem, u_A_per_m)
    M = plant.M0_A_per_m + M_hem
    F = float(plant.law.force_N(M))
    d = plant.disc
    x = s.x if first else d.Phi @ s.x + d.Gamma0 * s.F_N + d.Gamma1 * F
    return float(d.C @ x), M, PlantState(hem, x, F)


@dataclass(frozen=True)
class LoopSettings:
    """Delayed-schedule loop: plant input u_k = u*_{k−d} + δu_k (+ δν_k)."""
    delay_steps: int
    feedback: bool
    feedforward_A_per_m: np.ndarray | None
    noise_amplitude_m: float
    seed: int


def simulate_delayed_loop(sched: Schedule, plant: SampledTransducer,
                          ls: LoopSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the loop over the schedule; returns (y_m, u_A_per_m, M_A_per_m) per sample.

    Each cycle is `rtctl.runtime.loop.ControlLoop._command` with the runtime's own
    `LQGController` (no current or slew limits, so the field applied is the field commanded):
    correct with y_j, δu_{j+1} = feedback_field(j), command u*_{j+1} + δu_{j+1} (+ the δν
    feedforward of this reproduction, added like the loop's learned correction), predict with
    the δu really applied. The simulated fault is that the plant receives the schedule
    `delay_steps` late relative to the reference (the paper's δt): the controller does not
    know it; the feedback path itself is not delayed. Measurement noise is uniform in
    ±amplitude (seeded).
    """
    rng = np.random.default_rng(ls.seed)
    T = sched.steps
    us = sched.u_star_A_per_m
    nd = ls.delay_steps

    def late(i: int) -> float:                      # what the late schedule delivers at t_i
        return float(us[i - nd]) if i >= nd else 0.0

    ctrl = LQGController(sched, feedback=ls.feedback)
    ff = np.zeros(T + 1) if ls.feedforward_A_per_m is None else ls.feedforward_A_per_m
    y, u, M = np.zeros(T + 1), np.zeros(T + 1), np.zeros(T + 1)
    s = plant_start(plant)
    u[0] = late(0)
    for j in range(T + 1):
        y[j], M[j], s = plant_step(plant, s, u[j], j == 0)
        noise = ls.noise_amplitude_m * rng.uniform(-1.0, 1.0)
        if j == T:
            break
        ctrl.correct(j, y[j] + noise)
        u_star = ctrl.scheduled_field(j + 1)
        du = ctrl.feedback_field(j)
        field = u_star + ff[j + 1] + du             # what the loop sends
        ctrl.predict(j, field - u_star - ff[j + 1])  # δu applied, as in ControlLoop
        u[j + 1] = field - u_star + late(j + 1)     # the plant gets the schedule δt late
    return y, u, M


def _loop_radius(K_fb: np.ndarray, F: np.ndarray, B: np.ndarray, H: np.ndarray,
                 L: np.ndarray, lead: int, disturbance: bool, gain_scale: float) -> float:
    K = np.asarray(K_fb, dtype=float)
    m, ne = K.size, F.shape[0]
    As, Bs, Cs = F[:m, :m], B[:m] * gain_scale, H[:, :m]
    Gc = np.zeros((1, ne))
    Gc[0, :m] = -K
    if disturbance:
        Gc[0, m] = -float(np.sum(K[m - 1 - lead:])) - 1.0
    post_s, post_x = L @ Cs, np.eye(ne) - L @ H
    top = np.hstack([As + Bs @ Gc @ post_s, Bs @ Gc @ post_x])
    bot = np.hstack([(F + B @ Gc) @ post_s, (F + B @ Gc) @ post_x])
    return float(np.max(np.abs(np.linalg.eigvals(np.vstack([top, bot])))))


def loop_spectral_radius(sched: Schedule, gain_scale: float = 1.0) -> float:
    """Largest |eigenvalue| of the linear perturbation loop (plant force = scale · commanded).

    In force coordinates (`rtctl.design.lqg`) the perturbation plant is the estimator's own
    model without the disturbance state: s_{k+1} = A_s s_k + B_s δF_{k+1}, δy_k = C_s s_k,
    s = [δz; δF; q_1..q_nd]. The controller is `LQGController.feedback_field` in force:
    δF_{k+1} = −K_fb (ŝ + d̂ on δF and on the commands in flight) − d̂, from x̂_{k|k}; the loop
    converts it to field with the local gain, so a plant whose gain is `gain_scale` × the
    schedule's turns it into scale · δF. State [s_k; x̂_{k|k−1}]. A radius near 1 means the
    feedback is inert (time constant −Δt/ln ρ).
    """
    return _loop_radius(sched.K_fb, sched.kf_F, sched.kf_B, sched.kf_H, sched.kf_K,
                        int(sched.meta.get("delay_samples", 0)),
                        bool(sched.meta["disturbance_state"]), gain_scale)


def default_weights_loop(profile: Profile, g_bar: float) -> tuple[float, float, Config]:
    """rtctl's default q2, V, W, Vd at its default rate: (loop radius, Kalman gain on d, cfg).

    The gains depend on the schedule only through ḡ (the field penalty's scale), so the
    paper schedule's ḡ is used and no second schedule is designed.
    """
    cfg = load_config(None, ("reference.kind=paper",) + profile.sets()
                      + (f"reference.stroke_m={LARGE_STROKE_M}",))
    g = design_lqg(SampledTransducer.from_config(cfg).disc, g_bar, cfg.design,
                   cfg.plant.elements)
    rho = _loop_radius(g.K_fb, g.kf_F, g.kf_B, g.kf_H, g.kf_K,
                       delay_samples(cfg.design, cfg.dt_s), g.disturbance_state, 1.0)
    return rho, float(g.kf_K[-1, 0]), cfg


# --------------------------------------------------------------------------- cases
def linear_cases(profile: Profile) -> list[Trace]:
    """Figs. 4–5: linear LQ designs applied to the hysteretic model."""
    out = []
    for key, stroke in (("fig4", SMALL_STROKE_M), ("fig5", LARGE_STROKE_M)):
        cfg = paper_config(profile, stroke)
        sched = design_schedule(cfg, "linear")
        quad = SampledTransducer.from_config(cfg, law="quadratic")
        um = stroke * 1e6
        out.append(open_loop_trace(key, f"linear LQ, {um:g} µm p-p", "linear LQ (Eq. 30)",
                                   "HEM + Eq. 11", quad, sched, sched.u_star_A_per_m, cfg.dt_s))
        if key == "fig5":
            lin = SampledTransducer.from_config(cfg, law="linear")
            out.append(open_loop_trace("fig5-eq28", f"linear LQ, {um:g} µm p-p",
                                       "linear LQ (Eq. 30)", "HEM + Eq. 28", lin, sched,
                                       sched.u_star_A_per_m, cfg.dt_s))
    return out


def nonlinear_cases(profile: Profile) -> tuple[list[Trace], Schedule, Config]:
    """Fig. 6: nonlinear designs with Eq. 28 and with Eq. 11 in the input operator."""
    cfg_lin = paper_config(profile, LARGE_STROKE_M, ("actuator.force_law=linear",))
    cfg_quad = paper_config(profile, LARGE_STROKE_M)
    s_lin = design_schedule(cfg_lin, "nonlinear")
    s_quad = design_schedule(cfg_quad, "nonlinear")
    quad = SampledTransducer.from_config(cfg_quad)
    lin = SampledTransducer.from_config(cfg_lin)
    fine_cfg = paper_config(profile, LARGE_STROKE_M,
                            ("hysteresis.points=128", "plant.elements=16"))
    fine = SampledTransducer.from_config(fine_cfg)
    dt = cfg_quad.dt_s
    out = [
        open_loop_trace("fig6-eq28-own", "nonlinear, Eq. 28 design", "nonlinear, Eq. 28",
                        "HEM + Eq. 28 (its own model)", lin, s_lin, s_lin.u_star_A_per_m, dt),
        open_loop_trace("fig6-eq28", "nonlinear, Eq. 28 design on Eq. 11", "nonlinear, Eq. 28",
                        "HEM + Eq. 11", quad, s_lin, s_lin.u_star_A_per_m, dt),
        open_loop_trace("fig6-eq11", "nonlinear, Eq. 11 design on Eq. 11", "nonlinear, Eq. 11",
                        "HEM + Eq. 11", quad, s_quad, s_quad.u_star_A_per_m, dt),
        open_loop_trace("fig6-eq11-fine", "nonlinear, Eq. 11 design on finer model",
                        "nonlinear, Eq. 11", "HEM 128² pts, N = 16 + Eq. 11", fine, s_quad,
                        s_quad.u_star_A_per_m, dt),
    ]
    return out, s_quad, cfg_quad


@dataclass(frozen=True)
class LoopCase:
    key: str
    label: str
    design: str
    feedback: bool
    feedforward: bool
    noise: bool


def backward_delay_feedforward(sched: Schedule, cfg: Config, delay_s: float) -> np.ndarray:
    """δν feedforward (Eq. 51) as field (A/m) for a schedule that starts δt late.

    `rtctl.design.lqg.delay_feedforward` gives the force δF_ff (N) for δr = r(t) − r(t − δt)
    (what the late schedule misses); the local tangent gain g*_k of the schedule converts it
    to field, as the loop converts its feedback. rtctl's own loop does not use δν: a known
    command delay (design.delay_s) is modelled in the LQG and the schedule is played ahead.
    """
    t = time_grid_s(cfg.reference, cfg.dt_s)
    r = reference_m(cfg.reference, t)
    r_late = np.where(t >= delay_s, reference_m(cfg.reference, t - delay_s), 0.0)
    model = SampledTransducer.from_config(cfg)
    dF = delay_feedforward(model.disc, sched.meta["g_bar_N_per_A_per_m"], cfg.design,
                           cfg.plant.elements, r_late, r)
    return dF / np.asarray(sched.g_star_N_per_A_per_m, dtype=float)


def run_loop_case(case: LoopCase, sched: Schedule, cfg: Config, seed: int) -> Trace:
    """One delayed-schedule case (Figs. 7–8) on the quadratic hysteretic model."""
    plant = SampledTransducer.from_config(cfg)
    ff = backward_delay_feedforward(sched, cfg, DELAY_S) if case.feedforward else None
    ls = LoopSettings(int(round(DELAY_S / cfg.dt_s)), case.feedback, ff,
                      NOISE_AMPLITUDE_M if case.noise else 0.0, seed)
    y, u, M = simulate_delayed_loop(sched, plant, ls)
    t = np.arange(y.size) * cfg.dt_s
    return Trace(case.key, case.label, case.design, "HEM + Eq. 11, schedule 0.03 s late",
                 t, sched.r_m, y, u, M)


def delay_cases(profile: Profile, s_quad: Schedule, cfg: Config) -> list[Trace]:
    """Figs. 7–8: open loop, LQG (paper V, W), LQG + δν, LQG with W matched to the sensor."""
    paper = "Eq. 11 schedule + LQG (paper V, W)"
    cases = [
        LoopCase("fig7", "open loop, delayed", "Eq. 11 schedule", False, False, False),
        LoopCase("fig8a", "LQG feedback, no noise", paper, True, False, False),
        LoopCase("fig8b", "LQG feedback, 1 µm noise", paper, True, False, True),
        LoopCase("fig8c", "LQG + δν feedforward, no noise", paper + " + δν", True, True, False),
        LoopCase("fig8d", "LQG + δν feedforward, 1 µm noise", paper + " + δν", True, True,
                 True),
    ]
    out = [run_loop_case(c, s_quad, cfg, SEED + i) for i, c in enumerate(cases)]
    cfg_m, s_m = matched_estimator(profile)
    out.append(run_loop_case(LoopCase("fig8e", "LQG, W matched to sensor, 1 µm noise",
                                      "Eq. 11 schedule + LQG (V = 1, W = σ²Δt)", True,
                                      False, True), s_m, cfg_m, SEED + 10))
    return out


def matched_estimator(profile: Profile, rate_hz: float = 100.0) -> tuple[Config, Schedule]:
    """The same design with a Kalman filter told the truth: no white tip force, W = σ²Δt."""
    sigma2 = NOISE_AMPLITUDE_M ** 2 / 3.0          # variance of uniform ±amplitude noise
    cfg = paper_config(profile, LARGE_STROKE_M,
                       (f"loop.rate_hz={rate_hz}", "design.V=1.0",
                        f"design.W={sigma2 / rate_hz:.6g}"))
    return cfg, design_schedule(cfg, "nonlinear")


def fast_rate_cases(profile: Profile) -> list[Trace]:
    """The paper's V, W at 2 kHz: open loop and LQG with the delayed schedule."""
    cfg = paper_config(profile, LARGE_STROKE_M, (f"loop.rate_hz={FAST_RATE_HZ}",))
    sched = design_schedule(cfg, "nonlinear")
    d = "Eq. 11 schedule @ 2 kHz"
    return [run_loop_case(LoopCase("2k-ol", "open loop, delayed, 2 kHz", d, False, False,
                                   False), sched, cfg, SEED + 20),
            run_loop_case(LoopCase("2k-fb", "LQG feedback, no noise, 2 kHz",
                                   d + " + LQG (paper V, W)", True, False, False),
                          sched, cfg, SEED + 21)]


# --------------------------------------------------------------------------- figures
def _tracking_row(axes, tr: Trace, tag: str, hm: bool) -> None:
    ax = axes[0]
    ax.plot(tr.t_s, tr.r_m * 1e6, "k--", lw=1.0, label="reference r")
    ax.plot(tr.t_s, tr.y_m * 1e6, "C0", lw=1.2, label="tip y")
    ax.set_ylabel("position (µm)")
    ax.set_title(f"({tag}) {tr.label}", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    ax = axes[1]
    ax.plot(tr.t_s, tr.error_m * 1e6, "C3", lw=1.0)
    ax.set_ylabel("error y − r (µm)")
    ax.set_title(f"RMS {tr.rms_m * 1e6:.3g} µm, max {tr.max_m * 1e6:.3g} µm", fontsize=9)
    for a in axes[:2]:
        a.set_xlabel("t (s)")
        a.grid(alpha=0.3)
    if hm:
        ax = axes[2]
        ax.plot(tr.u_A_per_m * 1e-3, tr.M_A_per_m * 1e-3, "C2", lw=0.9)
        ax.set_xlabel("H (kA/m)")
        ax.set_ylabel("M (kA/m)")
        ax.set_title("H–M (Eq. 6)", fontsize=9)
        ax.grid(alpha=0.3)


def tracking_figure(traces: list[Trace], tags: str, path: Path, title: str,
                    hm: bool = True) -> None:
    """One row per case (panel letters `tags`): tracking, error and optionally H–M."""
    cols = 3 if hm else 2
    fig, axes = plt.subplots(len(traces), cols, figsize=(4.2 * cols, 3.0 * len(traces)),
                             squeeze=False)
    for i, tr in enumerate(traces):
        _tracking_row(axes[i], tr, tags[i], hm)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


#: (file, case keys, panel letters, title, with H–M column)
FIGURES = (
    ("fig4_linear_small.png", ("fig4",), "a", "Fig. 4: linear LQ tracking, linear regime",
     True),
    ("fig5_linear_hysteretic.png", ("fig5", "fig5-eq28"), "ab",
     "Fig. 5: linear LQ tracking of 100 µm on the hysteretic model", True),
    ("fig6_nonlinear.png", ("fig6-eq28", "fig6-eq11"), "ab",
     "Fig. 6: nonlinear optimal tracking on the quadratic-coupling model", True),
    ("fig7_delay_open_loop.png", ("fig7",), "a",
     "Fig. 7: open-loop schedule started 0.03 s late", False),
    ("fig8_lqg.png", ("fig8a", "fig8b"), "ab",
     "Fig. 8: perturbation LQG with the paper's V, W", False),
    ("fig8_lqg_feedforward.png", ("fig8c", "fig8d"), "cd",
     "Fig. 8 with the δν feedforward of Eqs. 50–51 (δt known)", False),
    ("fig8_matched_estimator.png", ("fig8e",), "e",
     "Fig. 8 with a Kalman filter whose W matches the sensor (not the paper's V, W)", False),
)


def write_figures(traces: dict[str, Trace], fig_dir: Path) -> list[str]:
    fig_dir.mkdir(parents=True, exist_ok=True)
    names = []
    for name, keys, tags, title, hm in FIGURES:
        tracking_figure([traces[k] for k in keys], tags, fig_dir / name, title, hm)
        names.append(name)
    return names


# --------------------------------------------------------------------------- markdown
FIGURE_OF = {"fig4": "4", "fig5": "5", "fig5-eq28": "5 (b)", "fig6-eq28-own": "6 (own model)",
             "fig6-eq28": "6 (a)", "fig6-eq11": "6 (b)", "fig6-eq11-fine": "6 (check)",
             "fig7": "7", "fig8a": "8 (a)", "fig8b": "8 (b)", "fig8c": "8 (c)",
             "fig8d": "8 (d)", "fig8e": "8 (e)", "2k-ol": "7 @ 2 kHz", "2k-fb": "8 (a) @ 2 kHz"}


def error_table(traces: list[Trace]) -> str:
    rows = ["| case | figure | design | plant | RMS error (µm) | max error (µm) |",
            "|---|---|---|---|---:|---:|"]
    for tr in traces:
        rows.append(f"| `{tr.key}` | {FIGURE_OF[tr.key]} | {tr.design} | {tr.plant} | "
                    f"{tr.rms_m * 1e6:.3f} | {tr.max_m * 1e6:.3f} |")
    return "\n".join(rows)


def parse_error_table(text: str) -> dict[str, tuple[float, float]]:
    """Read the table back: case key → (RMS µm, max µm). Used by the test."""
    out = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 6 and cells[0].startswith("`"):
            out[cells[0].strip("`")] = (float(cells[4]), float(cells[5]))
    return out


@dataclass(frozen=True)
class Diagnostics:
    """Numbers the text quotes: loop radii, gains, gain spread, Φ, runtime."""
    rho_paper: float
    rho_matched: float
    rho_matched_low_gain: float
    rho_matched_high_gain: float
    kf_d_gain_paper: float
    kf_d_gain_matched: float
    k_dz_max: float              # largest |K_fb| on δz (N per state unit), paper weights
    k_dF: float                  # K_fb on δF (N/N), paper weights
    gain_ratio: float
    phi_radius: float
    dt_s: float
    Vd: float                    # disturbance random-walk intensity of the paper cases
    rho_default: float           # rtctl's default weights at its default rate
    kf_d_gain_default: float
    default_cfg: Config
    runtime_s: float
    quick: bool
    profile: Profile


def diagnostics(s_quad: Schedule, s_matched: Schedule, cfg: Config, runtime_s: float,
                quick: bool, profile: Profile) -> Diagnostics:
    g = s_quad.g_star_N_per_A_per_m[1:]
    n = s_quad.Phi.shape[0]
    rho_def, kd_def, cfg_def = default_weights_loop(profile, s_quad.meta["g_bar_N_per_A_per_m"])
    return Diagnostics(
        loop_spectral_radius(s_quad), loop_spectral_radius(s_matched),
        loop_spectral_radius(s_matched, 0.5), loop_spectral_radius(s_matched, 2.0),
        float(s_quad.kf_K[-1, 0]), float(s_matched.kf_K[-1, 0]),
        float(np.max(np.abs(s_quad.K_fb[:n]))), float(s_quad.K_fb[n]),
        float(np.max(g) / np.min(g)), float(np.max(np.abs(np.linalg.eigvals(s_quad.Phi)))),
        cfg.dt_s, cfg.design.Vd, rho_def, kd_def, cfg_def, runtime_s, quick, profile)


def _irreversible_A_per_m(tr: Trace) -> float:
    """Largest departure of M from the reversible line M0 + χ_m H along a case."""
    return float(np.max(np.abs(tr.M_A_per_m - M0 - CHI_M * tr.u_A_per_m)))


def _tau_s(rho: float, dt_s: float) -> float:
    return float("inf") if rho >= 1.0 else -dt_s / np.log(rho)


def _e(tr: dict[str, Trace], key: str) -> str:
    t = tr.get(key)
    return "n/a" if t is None else f"{_um(t.rms_m)} RMS (max {_um(t.max_m)})"


def _sci(x: float) -> str:
    """3.2e4 style (no '+0' in the exponent)."""
    m, e = f"{x:.2g}e0".split("e")[:2] if "e" not in f"{x:.2g}" else f"{x:.2g}".split("e")
    return m if int(e) == 0 else f"{m}e{int(e)}"


def _neg(x: float, digits: int) -> str:
    """A number with a typographic minus."""
    return f"{x:.{digits}f}".replace("-", "−")


def _um(x_m: float) -> str:
    """A length in µm to three significant digits."""
    return f"{x_m * 1e6:#.3g} µm".replace(". µm", " µm")


def _change(before: Trace, after: Trace) -> str:
    """How `after` compares with `before` in RMS, in words with the numbers."""
    rel = (after.rms_m - before.rms_m) / before.rms_m
    if abs(rel) < 0.02:
        return (f"no measurable change ({before.rms_m * 1e6:.4g} → {after.rms_m * 1e6:.4g} µm "
                f"RMS)")
    word = "lower" if rel < 0 else "higher"
    return f"{abs(rel) * 100:.0f} % {word} RMS ({_um(before.rms_m)} → {_um(after.rms_m)})"


def _settings_rows(dg: Diagnostics) -> list[tuple[str, str, str]]:
    p = dg.profile
    periods = (p.duration_s - 2 * p.ramp_s) * p.frequency_hz
    sf, sw = np.sqrt(1e8 / dg.dt_s), np.sqrt(1e-7 / dg.dt_s)
    return [
        ("step Δt", "0.01 s", f"`loop.rate_hz=100` (Δt = {dg.dt_s:g} s)"),
        ("model", "Table 1",
         "Table 1, ρ = 9250 kg/m³, N = 8 elements, HEM 64 × 64 quadrature; design model = "
         "plant unless a row says otherwise; rod discretized for the amplifier's linear ramp "
         "(first-order hold)"),
        ("reference", "ramp up, oscillate, ramp down (no numbers given)",
         f"`reference.kind=paper`, 0 → 100 µm: {p.ramp_s:g} s linear ramp of the mean, "
         f"{periods:g} periods at {p.frequency_hz:g} Hz (±50 µm about 50 µm), {p.ramp_s:g} s "
         f"ramp down; {p.duration_s:g} s in all. Fig. 4 uses the same shape at 2 µm p-p. An "
         f"integer number of periods, so the profile has no jump."),
        ("tracking weights", "Q = 1e12, R = 1e-10, P = CΠCᵀ",
         "`design.Q=1e12`, `design.R=1e-10`, `design.P=-1` (= CΠCᵀ, Π of Eq. 34)"),
        ("perturbation weights", "q1 = 1e16, q2 = 1e11, R = 1e-12",
         "`design.q1=1e16`, `design.q2=1e11`, `design.R_fb=1e-12`"),
        ("Kalman filter", "V = 1e8 (cov. of δG), W = 1e-7 (cov. of w), no units",
         f"`design.V=1e8`, `design.W=1e-7`. rtctl reads V as the intensity of a white tip "
         f"force (N²·s; per-sample covariance ΓΓᵀ V/Δt, σ_F = {_sci(sf)} N) and W as a "
         f"measurement intensity (m²·s; variance W/Δt, σ_w = {sw * 1e3:.3g} mm), and adds a "
         f"constant-force disturbance state (`design.Vd={_sci(dg.Vd)}` N²/s, rtctl's "
         f"default). Read as "
         f"a plain variance, W = 1e-7 m² is still σ_w = 316 µm: in either reading the filter "
         f"is told the sensor is ≥ 500× noisier than the ±1 µm of Fig. 8(b)."),
        ("perturbation feedback", "Eqs. 47–50 in field coordinates δu",
         "rtctl's runtime law (`LQGController`), designed in force coordinates: "
         "s = [δz; δF], δF_(k+1) = −K_fb·[ẑ_k; δF_k + d̂_k] − d̂_k, sent as "
         "δu_(k+1) = δF_(k+1)/g*_(k+1) with the schedule's local tangent gain g* = dF/du "
         "(the perturbation system is then exactly linear; field penalty R scaled by the "
         "mean gain ḡ)"),
        ("delay", "δt = 0.03 s",
         "the schedule u* starts 3 samples late relative to r, unknown to the controller; "
         "the feedback path is not delayed; `design.delay_s=0` (rtctl's delay model, which "
         "plays the schedule ahead, is not what the paper does)"),
        ("noise", "Fig. 8(b) caption: amplitude 1 µm; the text of 4.3.1 says 100 µm",
         "uniform in ±1 µm (RMS 0.58 µm), seeded; we follow the caption"),
        ("initial state", "\"a large input field\" magnetizes the rod first",
         "AC-demagnetized HEM at H = 0 with the bias M0 = 2.75e5 A/m, the same in design and "
         "plant"),
        ("disturbance forces F_d", "zero", "zero"),
    ]


def _settings_md(dg: Diagnostics) -> str:
    rows = ["| quantity | paper | here |", "|---|---|---|"]
    rows += [f"| {a} | {b} | {c} |" for a, b, c in _settings_rows(dg)]
    return ("## Settings\n\n" + "\n".join(rows) + "\n\n"
            "Errors are taken at the sample instants; at Δt = 0.01 s the rod settles within a "
            f"sample\n(spectral radius of Φ: {dg.phi_radius:.1e}), so the sampled model is "
            "quasi-static.\n")


def _figures_md(tr: dict[str, Trace], figs: list[str]) -> str:
    f = dict(zip(("4", "5", "6", "7", "8", "8cd", "8e"), figs, strict=True))
    q = tr["fig6-eq11"]
    return f"""## Figures

### Fig. 4 — linear LQ tracking in the linear regime

![Fig. 4](figures/{f['4']})

Linear LQ (Eqs. 34–36, coupling F ≈ 2Aa1M0χ_m H of Eq. 30) on a 2 µm p-p profile, applied to
the hysteretic model with the quadratic coupling: {_e(tr, 'fig4')}. The peak field is
{np.max(np.abs(tr['fig4'].u_A_per_m)):.0f} A/m and the magnetization leaves the reversible
line M0 + χ_m H by at most {_irreversible_A_per_m(tr['fig4']):.3g} A/m (the irreversible
part), so the H–M curve is the line of slope χ_m. As in the paper: excellent tracking.

### Fig. 5 — linear LQ tracking of 100 µm on the hysteretic model

![Fig. 5](figures/{f['5']})

(a) The same design on the 100 µm profile, plant with the quadratic coupling (Eq. 11):
{_e(tr, 'fig5')}. (b) On the hysteretic model with the linearized coupling (Eq. 28), which
isolates the hysteresis: {_e(tr, 'fig5-eq28')}. Poor tracking, as in the paper.

### Fig. 6 — nonlinear optimal tracking

![Fig. 6](figures/{f['6']})

(a) Designed as the paper did, with the linearized coupling Eq. 28 in the input operator, and
applied to the quadratic model Eq. 11: {_e(tr, 'fig6-eq28')} (on its own Eq. 28 model the
same schedule tracks to {_e(tr, 'fig6-eq28-own')}). (b) Designed with the quadratic coupling
(rtctl's default) and applied to the same model: {_e(tr, 'fig6-eq11')}; on a finer plant
(HEM 128 × 128, N = 16) {_e(tr, 'fig6-eq11-fine')}. The schedule sweeps the field over
{np.min(q.u_A_per_m) * 1e-3:.1f} … {np.max(q.u_A_per_m) * 1e-3:.1f} kA/m and raises the
magnetization up to ΔM = {(np.max(q.M_A_per_m) - M0) * 1e-3:.1f} kA/m above M0; the loops in
the H–M plane are the minor loops of the HEM (M_R = 3.7e4 A/m against χ_m H ≈ 2.5e5 A/m, so
they are slim).

### Fig. 7 — open-loop schedule started δt = 0.03 s late

![Fig. 7](figures/{f['7']})

The Eq. 11 schedule applied 3 samples late: {_e(tr, 'fig7')}. The error is the phase shift,
≈ δt·ṙ(t), largest where the profile is steepest.

### Fig. 8 — perturbation LQG

![Fig. 8](figures/{f['8']})

rtctl's runtime control law, `rtctl.runtime.controller.LQGController`, called each cycle as
`rtctl.runtime.loop.ControlLoop` calls it (correct with y_k, feedback, command, predict with
the δu applied): a steady-state filterpy Kalman filter (the schedule's `kf_F`, `kf_B`, `kf_H`,
`kf_K`) on δy = y_meas − y*, and δF_(k+1) = −K_fb·[ẑ_k; δF_k + d̂_k] − d̂_k sent as
δu_(k+1) = δF_(k+1)/g*_(k+1), with the paper's q1, q2, R, V, W.
(a) no noise: {_e(tr, 'fig8a')} — against the open loop, {_change(tr['fig7'], tr['fig8a'])};
(b) 1 µm noise: {_e(tr, 'fig8b')}.

![Fig. 8 with δν](figures/{f['8cd']})

Eq. 50 also contains the feedforward δν of Eq. 51, computed from the known δt (here
δr = r(t) − r(t − δt), what the late schedule misses) as a force by
`rtctl.design.lqg.delay_feedforward`, converted to field with g*_k and added to the command
the way the loop adds its learned correction (the estimator is told only the feedback δu):
(c) no noise {_e(tr, 'fig8c')}, (d) 1 µm noise {_e(tr, 'fig8d')} —
{_change(tr['fig7'], tr['fig8c'])} against the open loop. rtctl's own loop does not use δν:
a known command delay (`design.delay_s`) is modelled in its LQG as a delay line and
compensated by playing the schedule ahead.

![Fig. 8 with a matched estimator](figures/{f['8e']})

(e) Not the paper's numbers: the same loop with the filter told what is really there — no
white tip force (V = 1 N²·s) and W = σ_w²Δt for the ±1 µm sensor — and no δν: {_e(tr, 'fig8e')},
{_change(tr['fig7'], tr['fig8e'])} against the open loop, by the disturbance state's integral
action alone.
"""


def _disagree_md(tr: dict[str, Trace], dg: Diagnostics) -> str:
    tau_p = _tau_s(dg.rho_paper, dg.dt_s)
    tau_m = _tau_s(dg.rho_matched, dg.dt_s)
    sub = ", under one sample" if tau_m < dg.dt_s else ""
    fast = ""
    if "2k-fb" in tr:
        fast = (f" The rate is not the cause: at 2 kHz with the same V, W the open loop is "
                f"{_e(tr, '2k-ol')} and the LQG loop {_e(tr, '2k-fb')}.")
    eq28_ratio = tr["fig6-eq28"].rms_m / tr["fig6-eq11-fine"].rms_m
    coupling_ratio = tr["fig5"].rms_m / tr["fig5-eq28"].rms_m
    dM = np.max(tr["fig6-eq11"].M_A_per_m) - M0
    noise_ratio = tr["fig8b"].rms_m / NOISE_AMPLITUDE_M
    return f"""## Where we disagree with the paper

1. **The quadratic coupling is not a small error at 100 µm (section 4.2.1, Fig. 6).** The
   paper designs with Eq. 28 and says the error from the unmodelled quadratic coupling is
   minimal. In our model that schedule is {_e(tr, 'fig6-eq28')} off on the quadratic plant,
   although it tracks its own Eq. 28 model to {_e(tr, 'fig6-eq28-own')}; the design with the
   quadratic coupling in the input operator tracks the same plant to {_e(tr, 'fig6-eq11')}
   (and a finer plant, 128² hysterons and N = 16, to {_e(tr, 'fig6-eq11-fine')}:
   {eq28_ratio:.0f}× better): a schedule designed with the linearized coupling tracks the
   quadratic plant tens of µm off a 100 µm profile (~30 µm RMS). Why: Eq. 11 minus Eq. 28
   is A·a1·ΔM², relative size ΔM/(2M0); the 100 µm stroke above the rest position needs ΔM up
   to {dM * 1e-3:.0f} kA/m, i.e. {dM / (2 * M0) * 100:.0f} % more force at the top than
   Eq. 28 predicts, and the tangent gain dF/du along the schedule varies {dg.gain_ratio:.1f}×
   over the stroke.
2. **Most of Fig. 5's error is the coupling, not the hysteresis.** With Eq. 28 in the plant
   (hysteresis is then the only nonlinearity) the linear design is {_e(tr, 'fig5-eq28')}
   off; with Eq. 11, {_e(tr, 'fig5')}, {coupling_ratio:.1f}× more. The paper attributes the
   degradation of Fig. 5 to hysteresis; in this model the coupling dominates.
3. **The perturbation feedback has no authority with the paper's V, W (Fig. 8).** At
   Δt = 0.01 s the rod is static between samples (|eig Φ| ≤ {_sci(dg.phi_radius)}), so the
   perturbation state carries no memory and the regulator gain on ẑ is ≈ 0 (|K_fb| ≤
   {_sci(dg.k_dz_max)} N per state unit; {_neg(dg.k_dF, 3)} on δF); what remains is
   the disturbance state, whose Kalman gain is {_sci(dg.kf_d_gain_paper)} N per metre of
   innovation because V/Δt (σ_F = {_sci(np.sqrt(1e8 / dg.dt_s))} N of white tip force) and W/Δt
   (σ_w = {np.sqrt(1e-7 / dg.dt_s) * 1e3:.1f} mm) drown it. The linear perturbation loop's
   spectral radius is {dg.rho_paper:.5f}, a time constant of {tau_p:.0f} s against a
   {dg.profile.duration_s:g} s run: feedback alone gives {_change(tr['fig7'], tr['fig8a'])}.{fast}
   With the paper's V, W the improvement the paper shows appears only with the δν feedforward of
   Eqs. 50–51, i.e. with δt known in advance: {_e(tr, 'fig8c')}. A filter whose W matches the
   1 µm sensor (and V ≈ 0) has a disturbance gain of {_sci(dg.kf_d_gain_matched)} N/m, a loop
   radius of {dg.rho_matched:.3f} (τ = {tau_m * 1e3:.0f} ms{sub}) and reaches {_e(tr, 'fig8e')}
   without knowing δt — but that is our choice, not the paper's numbers (the loop stays
   stable with the plant gain at 0.5× and 2× the schedule's g*: radius
   {dg.rho_matched_low_gain:.3f} and {dg.rho_matched_high_gain:.3f}). The perturbation state
   of a rod that settles within a sample has no memory, so feedback cannot correct an error
   that repeats every period; against a timing offset the useful feedback is integral action,
   and it needs an estimator that trusts the sensor.
4. **"The Kalman filter limits the error to approximately the amplitude of w(t)" (Fig. 8(b)).**
   With the paper's W the filter ignores the measurement, so the noise changes nothing
   ({_e(tr, 'fig8a')} without, {_e(tr, 'fig8b')} with 1 µm noise); the error stays at the
   open-loop delay error, {noise_ratio:.0f}× the noise amplitude. The noise amplitude itself is
   inconsistent in the paper: 100 µm in the text of section 4.3.1, 1 µm in the caption.
"""


def _rtctl_md(dg: Diagnostics) -> str:
    d, dd = dg.default_cfg.design, dg.default_cfg
    tau = _tau_s(dg.rho_default, dd.dt_s)
    return f"""## rtctl's own loop versus the paper's LQG

The cases above set the paper's q2, V, W explicitly; rtctl's defaults differ. Its
perturbation feedback is designed in force coordinates (δF = g*·δu, so the perturbation
system is linear time-invariant although g* varies {dg.gain_ratio:.1f}× over the stroke), the
regulator acts on the total force δF + d̂, a known command delay is modelled rather than
fed forward, and the weights are `design.q2={_sci(d.q2)}` (the config documents the paper's
1e11 as slow and 1e10 as keeping the loop stable with one unmodelled sample of delay at twice
the gain), `design.V={_sci(d.V)}` N²·s and `design.W={_sci(d.W)}` m²·s (a filter that trusts
a sensor of {np.sqrt(d.W * dd.loop.rate_hz) * 1e6:.1f} µm RMS at {dd.loop.rate_hz:g} Hz,
instead of the paper's V, W, which leave it no authority: item 3 below) and
`design.Vd={_sci(d.Vd)}` N²/s, at {dd.loop.rate_hz:g} Hz. With these the same linear
perturbation loop has a spectral radius of {dg.rho_default:.3f} (τ = {tau * 1e3:.1f} ms) and a
disturbance Kalman gain of {_sci(dg.kf_d_gain_default)} N/m, against {dg.rho_paper:.5f} and
{_sci(dg.kf_d_gain_paper)} N/m with the paper's weights at 0.01 s.
"""


def write_markdown(path: Path, traces: list[Trace], figs: list[str], dg: Diagnostics) -> None:
    """The reproduction report: settings, figures, the error table, disagreements."""
    tr = {t.key: t for t in traces}
    mode = "`--quick` (shortened profile, no 2 kHz case)" if dg.quick else "full"
    head = f"""# Reproduction of the paper's section 4 (Figs. 4–8)

Generated by `python tools/reproduce_paper.py --out docs` ({mode} run, {dg.runtime_s:.1f} s);
do not edit by hand, rerun the tool. The paper is "Optimal Tracking Using Magnetostrictive
Actuators Operating in Nonlinear and Hysteretic Regimes"; equation numbers are its own.

"""
    table = "## Tracking errors\n\nAt the sample instants, over the whole run.\n\n"
    table += error_table(traces) + "\n"
    body = head + _settings_md(dg) + "\n" + _figures_md(tr, figs) + "\n" + table + "\n"
    path.write_text(body + _rtctl_md(dg) + "\n" + _disagree_md(tr, dg) + _kept_by_hand(path))


#: Everything from this line on in the report is written by hand and kept by a rerun.
HAND_MARKER = "<!-- Maintained by hand"


def _kept_by_hand(path: Path) -> str:
    """The hand-maintained tail of an existing report (from HAND_MARKER on), else ''."""
    try:
        old = path.read_text()
    except FileNotFoundError:
        return ""
    i = old.find(HAND_MARKER)
    return "" if i < 0 else "\n" + old[i:]


# --------------------------------------------------------------------------- main
def reproduce(out_dir: Path, quick: bool) -> list[Trace]:
    """Run every case, write the figures and the markdown; returns the traces."""
    t0 = time.perf_counter()
    profile = QUICK_PROFILE if quick else FULL_PROFILE
    traces = linear_cases(profile)
    nl, s_quad, cfg_quad = nonlinear_cases(profile)
    traces += nl
    traces += delay_cases(profile, s_quad, cfg_quad)
    if not quick:
        traces += fast_rate_cases(profile)
    figs = write_figures({t.key: t for t in traces}, out_dir / "figures")
    _, s_matched = matched_estimator(profile)
    dg = diagnostics(s_quad, s_matched, cfg_quad, time.perf_counter() - t0, quick,
                     profile)
    write_markdown(out_dir / "paper_reproduction.md", traces, figs, dg)
    return traces


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="docs", help="output folder (markdown + figures/)")
    ap.add_argument("--quick", action="store_true", help="short profile, no 2 kHz case")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    traces = reproduce(out, args.quick)
    print(error_table(traces))
    print(f"\nwrote {out / 'paper_reproduction.md'} and {out / 'figures'} "
          f"in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
