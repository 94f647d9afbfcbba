"""Figures of an opened log: the ``rtctl sim`` session figure, or four panels of a lone log.

Session folders get ``rtctl.analysis.figure.session_figure`` (the same PNG ``rtctl sim`` writes).
A lone controller log: positions, measured error, current command, loop timing. A lone truth
log: true tip, H-M loop, current, and the true spindle speed (the coil field when the log has
no spindle). Time axes are ms from the first record.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rtctl.analysis.figure import session_figure
from rtctl.analysis.metrics import log_config, running_window_ns
from rtctl.logtools.source import CONTROLLER, SESSION, LoadedLog
from rtctl.recording.truth_format import has_spindle

__all__ = ["log_figure"]


def _controller_panels(ax, cycles: np.ndarray) -> None:
    t_ms = (cycles["t_ns"] - cycles["t_ns"][0]) * 1e-6
    ax[0, 0].plot(t_ms, cycles["position_ref_m"] * 1e6, "--", lw=0.8, label="reference")
    ax[0, 0].plot(t_ms, cycles["position_meas_m"] * 1e6, lw=0.8, label="measured")
    ax[0, 0].plot(t_ms, cycles["est_position_m"] * 1e6, lw=0.6, label="estimate")
    ax[0, 0].legend(loc="upper right", fontsize=8)
    ax[0, 1].plot(t_ms, (cycles["position_meas_m"] - cycles["position_ref_m"]) * 1e6, lw=0.6)
    ax[1, 0].plot(t_ms, cycles["current_cmd_A"], lw=0.8)
    ax[1, 1].plot(t_ms, cycles["lateness_ns"] * 1e-3, lw=0.6, label="lateness")
    ax[1, 1].plot(t_ms, cycles["compute_ns"] * 1e-3, lw=0.6, label="compute")
    ax[1, 1].legend(loc="upper right", fontsize=8)
    ax[0, 0].set(xlabel="t (ms)", ylabel="tip (µm)", title="reference, measured, estimate")
    ax[0, 1].set(xlabel="t (ms)", ylabel="error (µm)", title="measured − reference")
    ax[1, 0].set(xlabel="t (ms)", ylabel="current (A)", title="current command")
    ax[1, 1].set(xlabel="t (ms)", ylabel="µs", title="loop timing")


def _truth_panels(ax, truth: np.ndarray) -> None:
    t_ms = (truth["t_ns"] - truth["t_ns"][0]) * 1e-6
    ax[0, 0].plot(t_ms, truth["tip_m"] * 1e6, lw=0.8)
    ax[0, 1].plot(truth["field_A_per_m"] / 1e3, truth["magnetization_A_per_m"] / 1e3, lw=0.6)
    ax[1, 0].plot(t_ms, truth["current_cmd_A"], lw=0.6, label="command")
    ax[1, 0].plot(t_ms, truth["current_A"], lw=0.8, label="amplifier output")
    ax[1, 0].legend(loc="upper right", fontsize=8)
    ax[0, 0].set(xlabel="t (ms)", ylabel="tip (µm)", title="true tip")
    ax[0, 1].set(xlabel="H (kA/m)", ylabel="M (kA/m)", title="H–M loop (truth)")
    ax[1, 0].set(xlabel="t (ms)", ylabel="current (A)", title="current")
    if has_spindle(truth):
        ax[1, 1].plot(t_ms, truth["spindle_speed_rad_per_s"] * (60.0 / (2.0 * np.pi)), lw=0.8)
        ax[1, 1].set(xlabel="t (ms)", ylabel="rev/min", title="spindle speed (true)")
    else:
        ax[1, 1].plot(t_ms, truth["field_A_per_m"] / 1e3, lw=0.8)
        ax[1, 1].set(xlabel="t (ms)", ylabel="H (kA/m)", title="coil field")


def log_figure(path: str | Path, log: LoadedLog, title: str) -> Path:
    """Write the figure of ``log`` to ``path`` (PNG, matplotlib Agg); returns ``path``.

    Raises ``OSError`` when the file cannot be written.
    """
    path = Path(path)
    if log.kind == SESSION:
        window = running_window_ns(log.cycles) if log.cycles.size else None
        return session_figure(path, log.truth, log.cycles, window, log_config(log.meta), title)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(12, 7.5))
    try:
        if log.kind == CONTROLLER and log.cycles.size:
            _controller_panels(ax, log.cycles)
        elif log.truth.size:
            _truth_panels(ax, log.truth)
        for a in ax.ravel():
            a.grid(alpha=0.3)
        fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)
    return path
