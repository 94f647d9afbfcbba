"""The result as a configuration: a TOML overlay of [plant], [hysteresis] and [actuator].

Every Table 1 key of the three sections is written (identified and fixed alike), so the
overlay fully defines the design model whatever the base configuration says; `rtctl design
--config identified.toml` (or `rtctl sim --scenario truth.toml --config identified.toml`)
uses it. Comments carry the log's SHA-256, the schedule hash, the fit's figures (validation
residual, 95 % intervals, the identifiable combinations) and which keys were fixed.
"""

from __future__ import annotations

import math
from pathlib import Path

from rtctl.config import Config
from rtctl.identify.fit import FIXED, FREE

#: Keys written per section: (section, key, attribute of ModelParams or None for the config's).
SECTIONS = {
    "plant": ("kL", "cL", "mL", "YM", "A", "L", "cD", "rho", "elements"),
    "hysteresis": ("c1", "b", "Hc", "c", "MR", "chi_m", "points"),
    "actuator": ("a1", "M0"),
}


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return repr(float(v))


def overlay_toml(cfg: Config, params, summary: dict) -> str:
    """The overlay's text; `params` a ModelParams, `summary` the identify report."""
    lines = ["# rtctl identify: the model fitted to the actuator at hand",
             f"# log {summary['log']}  sha256 {summary['log_sha256']}",
             f"# schedule {summary['schedule_hash']}",
             f"# validation residual RMS {summary['validation_rms_m'] * 1e6:.3f} um = "
             f"{summary['validation_rms_percent_of_stroke']:.3f} % of the stroke "
             f"({summary['stroke_m'] * 1e6:.1f} um); training "
             f"{summary['training_rms_m'] * 1e6:.3f} um; noise estimate "
             f"{summary['sigma_m'] * 1e6:.3f} um",
             f"# fitted: {', '.join(FREE)}; fixed at the configuration's (data-sheet) values: "
             f"{', '.join(FIXED)}, A, L, rho (the tip alone cannot separate them: see "
             f"docs/identify.md)",
             "# estimates, 95 % interval from the Jacobian [bootstrap over segments]:"]
    boot = summary.get("bootstrap", {}).get("parameters", {})
    for name, v in summary["parameters"].items():
        b = boot.get(name)
        extra = f" [{b['lo']:.6g} … {b['hi']:.6g}]" if b else ""
        lines.append(f"#   {name:<6} {v['value']:.6g}  ({v['lo']:.6g} … {v['hi']:.6g}){extra}")
    strong = summary.get("correlation", {}).get("strongest", [])
    if strong:
        lines.append("# strongest correlations: " + ", ".join(f"{a}-{b} {r:+.2f}"
                                                         for a, b, r in strong))
    lines.append("# identifiable combinations, 95 % interval:")
    for name, v in summary["combinations"].items():
        lines.append(f"#   {name:<17} {v['value']:.6g}  ({v['lo']:.6g} … {v['hi']:.6g})")
    values = {**{k: getattr(params, k) for k in FREE}, **{k: getattr(params, k) for k in FIXED}}
    for section, keys in SECTIONS.items():
        lines.append("")
        lines.append(f"[{section}]")
        sec = getattr(cfg, section)
        for k in keys:
            v = values.get(k, getattr(sec, k))
            if isinstance(v, float) and not math.isfinite(v):
                raise ValueError(f"{section}.{k} is not finite")
            lines.append(f"{k} = {_fmt(v)}")
    return "\n".join(lines) + "\n"


def write_text_atomic(path: Path, text: str) -> None:
    from rtctl.design.schedule import write_atomic
    write_atomic(path, text.encode("utf-8"))
