"""The session figure (one PNG): reference and true tip, the part's error against time, the
H–M loop, current, and, when the truth log carries the spindle's angle, the part's error
against the spindle angle and a heat map of revolution × angle (what a machinist reads).

The error is the part's surface error of `rtctl.analysis.metrics` (edge − runout − r(θ, t) at
the true angle; against r(t) for logs without the angle).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rtctl.analysis.metrics import by_angle, judged, revolution_angle_map
from rtctl.config.schema import Config


def session_figure(path: Path, truth: np.ndarray, cycles: np.ndarray,
                   window_ns: tuple[int, int] | None, cfg: Config | None,
                   title: str) -> Path:
    """Write the figure to `path` (matplotlib, Agg backend): four panels, six with the
    spindle's angle in the truth."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    angle = bool(window_ns and cfg is not None and truth.size and by_angle(truth, cfg))
    rows = 3 if angle else 2
    fig, ax = plt.subplots(rows, 2, figsize=(12, 3.75 * rows))
    try:
        _time_panels(ax, truth, cycles, window_ns, cfg)
        if angle:
            _angle_panels(fig, ax[2], truth, window_ns, cfg)
        for a in ax.ravel():
            a.grid(alpha=0.3)
        fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)
    return path


def _time_panels(ax, truth, cycles, window_ns, cfg) -> None:
    t0 = window_ns[0] if window_ns else (int(truth["t_ns"][0]) if truth.size else 0)
    t_s = (truth["t_ns"] - t0) * 1e-9 if truth.size else np.zeros(0)
    if truth.size:
        ax[0, 0].plot(t_s * 1e3, truth["tip_m"] * 1e6, lw=0.8, label="true tip")
        ax[1, 0].plot(truth["field_A_per_m"] / 1e3, truth["magnetization_A_per_m"] / 1e3,
                      lw=0.6)
        ax[1, 1].plot(t_s * 1e3, truth["current_A"], lw=0.8, label="amplifier output")
    if window_ns and cfg is not None and truth.size:
        sel, e, r, _, _ = judged(truth, window_ns, cfg)
        t_sel = (sel["t_ns"] - t0) * 1e-9
        ax[0, 0].plot(t_sel * 1e3, r * 1e6, "--", lw=0.8, label="reference (part)")
        ax[0, 1].plot(t_sel * 1e3, e * 1e6, lw=0.6)
    if cycles.size:
        tc = (cycles["t_ns"] - t0) * 1e-9
        ax[1, 1].plot(tc * 1e3, cycles["current_cmd_A"], lw=0.6, alpha=0.7,
                      label="command")
    ax[0, 0].set(xlabel="t (ms)", ylabel="tip (µm)", title="reference and true tip")
    ax[0, 1].set(xlabel="t (ms)", ylabel="error (µm)", title="the part's error (true, "
                 "intersample)")
    ax[1, 0].set(xlabel="H (kA/m)", ylabel="M (kA/m)", title="H–M loop (truth)")
    ax[1, 1].set(xlabel="t (ms)", ylabel="current (A)", title="current")
    for a in (ax[0, 0], ax[1, 1]):
        a.legend(loc="upper right", fontsize=8)


def _angle_panels(fig, ax, truth, window_ns, cfg) -> None:
    _, e, _, phi, _ = judged(truth, window_ns, cfg)
    if phi is None:          # the schedule's window holds no truth with the spindle's angle
        for a in ax:
            a.text(0.5, 0.5, "no truth with the spindle's angle in the schedule's window",
                   ha="center", va="center", transform=a.transAxes)
        return
    deg = np.degrees(np.mod(phi, 2.0 * np.pi))
    ax[0].scatter(deg, e * 1e6, s=1, alpha=0.3, lw=0)
    ax[0].set(xlabel="spindle angle (°)", ylabel="error (µm)", xlim=(0, 360),
              title="the part's error against the true angle")
    revs, centres, grid = revolution_angle_map(truth, window_ns, cfg)
    if grid.size:
        lim = float(np.nanmax(np.abs(grid))) * 1e6 or 1.0
        im = ax[1].imshow(grid * 1e6, aspect="auto", origin="lower", cmap="coolwarm",
                          vmin=-lim, vmax=lim, interpolation="nearest",
                          extent=(0.0, 360.0, revs[0] - 0.5, revs[-1] + 0.5))
        fig.colorbar(im, ax=ax[1], label="mean error (µm)")
    ax[1].set(xlabel="spindle angle (°)", ylabel="revolution",
              title="revolution × angle (5° bins)")
