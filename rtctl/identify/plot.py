"""The fit's figure: measured against fitted loops (tip against field), major and minor."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def loops_figure(path: Path, u_A_per_m: np.ndarray, y_meas_m: np.ndarray,
                 y_fit_m: np.ndarray, segments, title: str) -> Path:
    """Four panels: the major loops, the minor loops, the validation segment in time and the
    residual over the whole session (matplotlib, Agg backend). Written to a temporary file
    beside `path`, then renamed (nothing half-written)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(12, 7.5))
    by = {s.name: s for s in segments}
    um, kA = 1e6, 1e-3
    for s in segments:
        sl = slice(s.start, s.stop)
        if s.name == "major" or (s.name == "run" and "major" not in by):
            a = ax[0, 0]
        elif s.name.startswith("minor"):
            a = ax[0, 1]
        else:
            continue
        a.plot(u_A_per_m[sl] * kA, y_meas_m[sl] * um, ".", ms=1.5, alpha=0.5,
               color="tab:blue")
        a.plot(u_A_per_m[sl] * kA, y_fit_m[sl] * um, lw=0.8, color="tab:orange")
    t_ms = np.arange(u_A_per_m.size) * 0.0
    for s in segments:
        if s.validation:
            sl = slice(s.start, s.stop)
            t_ms = np.arange(s.start, s.stop)
            ax[1, 0].plot(t_ms, y_meas_m[sl] * um, ".", ms=1.5, label="measured")
            ax[1, 0].plot(t_ms, y_fit_m[sl] * um, lw=0.8, label="fitted model")
    ax[1, 1].plot((y_fit_m - y_meas_m) * um, lw=0.4)
    for s in segments:
        ax[1, 1].axvspan(s.start, s.stop, alpha=0.08 if not s.validation else 0.2,
                         color="tab:green" if s.validation else "tab:gray")
    ax[0, 0].set(xlabel="H (kA/m)", ylabel="tip (µm)",
                 title="major loops: measured (dots), fitted (line)")
    ax[0, 1].set(xlabel="H (kA/m)", ylabel="tip (µm)", title="minor loops")
    ax[1, 0].set(xlabel="sample", ylabel="tip (µm)", title="validation segment (held out)")
    ax[1, 1].set(xlabel="sample", ylabel="fitted − measured (µm)",
                 title="residual (validation shaded green)")
    ax[1, 0].legend(loc="upper right", fontsize=8)
    for a in ax.ravel():
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
