"""The cutting edge is not the sensed tip: the design's target for the tip.

The sensor measures the rod's tip; the tool holder between it and the cutting edge is a spring
k_h, and the chip's force F ≥ 0 pushes the edge back (`plant_sim.physics.cutting` models the
machine; this is the controller's own model of it, from its own keys):

    edge = tip − F / k_h,    F = k_c f max(0, d0 + edge(t) − μ edge(t − T_rev))

(Kienzle's force with exponent 1: k_c the specific force, f the feed per revolution, d0 the
depth at rest, μ the regenerative overlap, T_rev one revolution). For the edge to cut the
part, edge = r, the tip must be at

    r_tip(t) = r(t) + F_r(t) / k_h,   F_r(t) = k_c f max(0, d0 + r(t) − μ r(t − T_rev))

with r before the start taken at rest (the part's first revolution meets round stock). The
design tracks r_tip, so the feedback and the learner, which see only the tip, hold the edge
on the part. What this leaves to them: the same force compresses the rod by F/(Y A/L + k_L)
(~0.15 µm at 25 N on Table 1's rod) and any error of k_h, k_c or the depth.
"""

from __future__ import annotations

import numpy as np

from rtctl.config.schema import Config
from rtctl.design.reference import reference_m, revolution_s


def compensates(cfg: Config) -> bool:
    """True when the configuration asks for the holder's compensation."""
    d = cfg.design
    return d.holder_stiffness_N_per_m > 0.0 and d.cut_specific_force_N_per_m2 > 0.0


def cutting_force_N(cfg: Config, r_m: np.ndarray, r_prev_m: np.ndarray) -> np.ndarray:
    """F_r (N) for the edge on r with r_prev one revolution earlier (module docstring)."""
    d = cfg.design
    depth = d.cut_depth_m + np.asarray(r_m, dtype=float) - d.cut_overlap * np.asarray(r_prev_m)
    return d.cut_specific_force_N_per_m2 * d.cut_feed_m * np.maximum(depth, 0.0)


def tip_target_m(cfg: Config, t_s: np.ndarray) -> np.ndarray:
    """r_tip(t) (m): where the tip must be for the edge to cut r(t); r(t) itself without the
    compensation."""
    ref = cfg.reference
    r = reference_m(ref, t_s)
    if not compensates(cfg):
        return r
    t = np.asarray(t_s, dtype=float)
    t_prev = t - revolution_s(ref)
    r_prev = np.where(t_prev >= 0.0, reference_m(ref, np.maximum(t_prev, 0.0)),
                      0.0)
    return r + cutting_force_N(cfg, r, r_prev) / cfg.design.holder_stiffness_N_per_m
