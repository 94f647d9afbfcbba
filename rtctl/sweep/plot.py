"""The sweep figure: truth RMS error against each varied parameter, and its histogram."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def sweep_figure(path: Path, rows: list[dict], ranges, title: str) -> Path:
    """Write one PNG: a scatter per varied parameter (FAULTed samples in red) + histogram.

    Uses matplotlib's object API on an Agg canvas (no pyplot state)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ran = [r for r in rows if r["status"] == "ran" and r["truth_rms_error_m"] is not None]
    e_um = np.array([r["truth_rms_error_m"] for r in ran]) * 1e6
    fault = np.array([r["final_state"] == "FAULT" for r in ran], dtype=bool)
    n = len(ranges) + 1
    cols = min(n, 3)
    nrows = (n + cols - 1) // cols
    fig = Figure(figsize=(4.2 * cols, 3.4 * nrows))
    FigureCanvasAgg(fig)
    for i, rg in enumerate(ranges):
        ax = fig.add_subplot(nrows, cols, i + 1)
        p = np.array([float(r["params"][rg.key]) for r in ran])
        ax.scatter(p[~fault], e_um[~fault], s=14, label="done")
        if fault.any():
            ax.scatter(p[fault], e_um[fault], s=14, color="tab:red", label="FAULT")
            ax.legend(fontsize=7)
        ax.set(xlabel=rg.key, ylabel="truth RMS error (µm)")
        ax.grid(alpha=0.3)
    ax = fig.add_subplot(nrows, cols, n)
    if e_um.size:
        ax.hist(e_um, bins=max(5, min(30, e_um.size // 2)))
        for q, style in ((50, "-"), (95, "--")):
            ax.axvline(np.percentile(e_um, q), color="k", ls=style, lw=0.8,
                       label=f"p{q} {np.percentile(e_um, q):.3g} µm")
        ax.legend(fontsize=7)
    ax.set(xlabel="truth RMS error (µm)", ylabel="samples", title="distribution")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return Path(path)
