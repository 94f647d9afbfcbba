"""What a schedule leaves between its samples: the design model refined in time.

The design model (`rtctl.model.transducer`) is exact at the samples only under its own
assumption that the force is linear between them (the first-order hold of Eqs. 20–21 applied
to F). The amplifier ramps the *field* linearly (or holds it), and the force is a nonlinear
function of the magnetization, which follows the field through the hysteresis (Eqs. 5–7, 11):
so the rod is driven by a curved force between samples, and the tool tip, which the part
sees at every instant, runs between the samples where the design never looked. Both grow
quickly with the part's frequency against the rate: at 2 kHz a 4-lobe part at 6000 rpm
(400 Hz, five samples a lobe) is designed to 0.15 nm at the samples and cut to 2.6 µm RMS.

`refined_tip` plays a field schedule u_0 … u_T through the same HEM, force law and rod at
`SUBSTEPS` points a period: the field as the amplifier makes it (linear ramp or hold), the
HEM at every substep (rate-independent: along a monotone ramp no extremum is missed), and the
rod discretized exactly over each substep for a force linear there, so what is left of the
design model's assumption shrinks by SUBSTEPS² (Van Loan, `rtctl.model.rod.hold_segment`; a
held field holds the force, exactly).
`intersample_error` compares its tip with the target r(t + τ_c) at every substep of a judged
window. Measured against the emulator (BENCHMARKS.md, "Parts near the rate"): it predicts the
open-loop truth's revolution RMS (2.60 µm predicted, 2.60 µm on the design-model truth and
2.62 µm on the independent truth for 6000 rpm × 4 lobes at 2 kHz). The error falls as about
the rate's −2.3 … −2.7th power on that part (2 → 5 kHz); `rate_for` assumes the square, so the
rate it names is on the safe side.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from rtctl.model.rod import discretize
from rtctl.model.transducer import SampledTransducer, simulate_rod

#: Substeps a period of the refined model.
SUBSTEPS = 8
#: The power of the rate the error is assumed to fall with when naming a rate (`rate_for`),
#: by amplifier hold: a linear ramp's error is second order in the period (it falls faster
#: where measured: module docstring), a held field's first order (its steps).
RATE_POWER = {"linear": 2.0, "zero": 1.0}
#: The design's own error at its samples (on the sampled model) above which a predicted
#: error is the design's, not the rate's, as a fraction of the limit: no rate is named then
#: (e.g. the paper's linear design on the hysteretic model, 43 µm at every rate).
OWN_ERROR_FRACTION = 0.5


def refined_field(u_A_per_m: np.ndarray, hold: str, substeps: int = SUBSTEPS) -> np.ndarray:
    """The field at `substeps` points a period as the amplifier makes it from the setpoints
    u_0 … u_T (A/m): "linear" ramps from u_k to u_{k+1} over period k, "zero" holds u_k; the
    last point is u_T (length T·substeps + 1)."""
    u = np.asarray(u_A_per_m, dtype=float)
    frac = np.arange(substeps) / substeps
    if hold == "linear":
        fine = u[:-1, None] + (u[1:] - u[:-1])[:, None] * frac
    elif hold == "zero":
        fine = np.repeat(u[:-1, None], substeps, axis=1)
    else:
        raise ValueError(f"unknown amplifier hold {hold!r}; use linear or zero")
    return np.append(fine.ravel(), u[-1])


def refined_tip(model: SampledTransducer, rod, hold: str, dt_s: float,
                u_A_per_m: np.ndarray, substeps: int = SUBSTEPS) -> tuple[np.ndarray, np.ndarray]:
    """(t, tip) of the design model refined in time, from rest (module docstring): t at
    dt_s/substeps from 0 (s), the tip position there (m). `rod` is the design's
    `rtctl.model.rod.RodModel`."""
    u_fine = refined_field(u_A_per_m, hold, substeps)
    M, _ = model.magnetization(u_fine)
    force = model.law.force_N(M)
    method = "foh" if hold == "linear" else "zoh"       # a held field holds the force
    _, tip = simulate_rod(discretize(rod, dt_s / substeps, method), force)
    return np.arange(u_fine.size) * (dt_s / substeps), tip


def intersample_error(model: SampledTransducer, rod, hold: str, dt_s: float,
                      u_A_per_m: np.ndarray, target_m: Callable[[np.ndarray], np.ndarray],
                      judged: Callable[[np.ndarray], np.ndarray],
                      substeps: int = SUBSTEPS) -> dict:
    """The refined model's tip against target_m(t) over the instants where judged(t) is
    true: RMS and max over every substep, RMS at the samples alone (m)."""
    t, tip = refined_tip(model, rod, hold, dt_s, u_A_per_m, substeps)
    e = tip - target_m(t)
    sel = judged(t)
    if not np.any(sel):
        raise ValueError("the intersample check's judged window holds no instant")
    at = sel & (np.arange(t.size) % substeps == 0)
    return {"substeps": int(substeps), "hold": hold,
            "tip_rms_m": float(np.sqrt(np.mean(e[sel] ** 2))),
            "tip_max_m": float(np.max(np.abs(e[sel]))),
            "at_samples_rms_m": float(np.sqrt(np.mean(e[at] ** 2))) if np.any(at) else math.nan}


def rate_for(tip_rms_m: float, rate_hz: float, limit_m: float, hold: str = "linear") -> float:
    """A loop rate at which the predicted error would be within limit_m, assuming it falls
    as the rate's RATE_POWER[hold] power, rounded up to 100 Hz; the rate itself when
    already within."""
    if not (tip_rms_m > limit_m > 0.0):
        return float(rate_hz)
    ratio = (tip_rms_m / limit_m) ** (1.0 / RATE_POWER[hold])
    return 100.0 * math.ceil(rate_hz * ratio / 100.0 - 1e-9)


def schedule_check(sched) -> dict | None:
    """The intersample check a schedule (`rtctl.design.schedule.Schedule`) carries, with the
    design's own RMS error at its samples (`design_rms_m`, the sampled model; of the nominal
    orbit for an orbit schedule); None: designed before it existed."""
    meta = sched.meta
    if getattr(sched, "layout", "time") == "orbit":
        check = meta.get("orbit", {}).get("intersample_check")
    else:
        check = meta.get("intersample_check")
    return None if check is None else dict(check, design_rms_m=meta["design_rms_error_m"])


def limit_note(check: dict | None, rate_hz: float, limit_m: float) -> str:
    """What to tell the user when a schedule's intersample check is above
    safety.predicted_error_limit_m (0 = never) because of the rate, else "" (also when the
    design misses the part at its own samples: OWN_ERROR_FRACTION; the report shows it)."""
    if not check or limit_m <= 0.0 or not check["tip_rms_m"] > limit_m:
        return ""
    if check.get("design_rms_m", 0.0) > OWN_ERROR_FRACTION * limit_m:
        return ""
    hold = check.get("hold", "linear")
    rate = rate_for(check["tip_rms_m"], rate_hz, limit_m, hold)
    held = ("; with actuator.hold = \"zero\" the field steps between samples: the linear "
            "hold leaves far less" if hold == "zero" else "")
    return (f"the schedule is predicted to leave {check['tip_rms_m'] * 1e6:.2f} um RMS "
            f"({check['tip_max_m'] * 1e6:.2f} um max) of tip error open loop "
            f"{check['window']} (the design model refined to {check['substeps']} points a "
            f"period, the field as the amplifier makes it), above "
            f"safety.predicted_error_limit_m = {limit_m:g} m: the part is too fast for "
            f"loop.rate_hz = {rate_hz:g}; about {rate:.0f} Hz or more would hold it "
            f"(loop.rate_hz; a rate the classic bus cannot carry needs can.fd = true), or "
            f"turn the part slower{held}")
