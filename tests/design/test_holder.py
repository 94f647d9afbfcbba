"""The design's tip target for a compliant tool holder, against the emulator's cut law."""

from __future__ import annotations

import numpy as np
import pytest

from rtctl.config import load_config
from rtctl.design.holder import compensates, tip_target_m
from rtctl.design.reference import reference_m

SETS = ["design.holder_stiffness_N_per_m=2e7", "design.cut_specific_force_N_per_m2=5e8",
        "design.cut_feed_m=2e-4", "design.cut_depth_m=2e-4"]


def test_without_the_keys_the_target_is_the_part():
    cfg = load_config()
    t = np.linspace(0, cfg.reference.duration_s, 1001)
    assert not compensates(cfg)
    np.testing.assert_array_equal(tip_target_m(cfg, t), reference_m(cfg.reference, t))


@pytest.mark.parametrize("overlap", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("rpm, lobes", [(3000.0, 2), (1500.0, 3)])
def test_the_emulators_cut_on_the_target_tip_leaves_the_edge_on_the_part(overlap, rpm, lobes):
    """Solve the emulator's law (plant_sim.physics.cutting: F = k_c f max(0, d0 + tip −
    μ e_prev) / (1 + k_c f / k_h), edge = tip − F/k_h) with the tip at the target and the
    edge one revolution earlier from its own history: the edge is r at every instant."""
    cfg = load_config(sets=[*SETS, f"design.cut_overlap={overlap}", f"reference.rpm={rpm}",
                            f"reference.lobes={lobes}"])
    d = cfg.design
    dt = 1e-5
    t = np.arange(0.0, cfg.reference.duration_s, dt)
    tip = tip_target_m(cfg, t)
    kcf, kh = d.cut_specific_force_N_per_m2 * d.cut_feed_m, d.holder_stiffness_N_per_m
    lag = int(round(60.0 / rpm / dt))
    edge = np.zeros_like(t)
    for i in range(t.size):
        prev = edge[i - lag] if i >= lag else 0.0
        force = kcf * max(0.0, d.cut_depth_m + tip[i] - overlap * prev) / (1.0 + kcf / kh)
        edge[i] = tip[i] - force / kh
    r = reference_m(cfg.reference, t)
    # the emulator reads one revolution back on its own grid: the lag's rounding to dt
    assert np.max(np.abs(edge - r)) <= 1e-3 * np.max(np.abs(tip - r)) + 1e-12
    assert np.max(tip - r) > 0.5e-6                     # ~1-1.5 um of deflection compensated
