"""The session figure: reference and true tip, error, H–M loop, current (one PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rtctl.config.schema import Config
from rtctl.design.reference import reference_m


def session_figure(path: Path, truth: np.ndarray, cycles: np.ndarray,
                   window_ns: tuple[int, int] | None, cfg: Config | None,
                   title: str) -> Path:
    """Write the four-panel figure to `path` (matplotlib, Agg backend)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(12, 7.5))
    t0 = window_ns[0] if window_ns else (int(truth["t_ns"][0]) if truth.size else 0)
    t_s = (truth["t_ns"] - t0) * 1e-9 if truth.size else np.zeros(0)
    if truth.size:
        ax[0, 0].plot(t_s * 1e3, truth["tip_m"] * 1e6, lw=0.8, label="true tip")
        ax[1, 0].plot(truth["field_A_per_m"] / 1e3, truth["magnetization_A_per_m"] / 1e3,
                      lw=0.6)
        ax[1, 1].plot(t_s * 1e3, truth["current_A"], lw=0.8, label="amplifier output")
    if window_ns and cfg is not None and truth.size:
        sel = (truth["t_ns"] >= window_ns[0]) & (truth["t_ns"] <= window_ns[1])
        r = reference_m(cfg.reference, t_s[sel])
        ax[0, 0].plot(t_s[sel] * 1e3, r * 1e6, "--", lw=0.8, label="reference")
        ax[0, 1].plot(t_s[sel] * 1e3, (truth["tip_m"][sel] - r) * 1e6, lw=0.6)
    if cycles.size:
        tc = (cycles["t_ns"] - t0) * 1e-9
        ax[1, 1].plot(tc * 1e3, cycles["current_cmd_A"], lw=0.6, alpha=0.7,
                      label="command")
    ax[0, 0].set(xlabel="t (ms)", ylabel="tip (µm)", title="reference and true tip")
    ax[0, 1].set(xlabel="t (ms)", ylabel="error (µm)", title="true intersample error")
    ax[1, 0].set(xlabel="H (kA/m)", ylabel="M (kA/m)", title="H–M loop (truth)")
    ax[1, 1].set(xlabel="t (ms)", ylabel="current (A)", title="current")
    for a in (ax[0, 0], ax[1, 1]):
        a.legend(loc="upper right", fontsize=8)
    for a in ax.ravel():
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
