"""tools/reproduce_paper.py in --quick mode: files written and the paper's cases hold as numbers.

The qualitative results checked here are the ones docs/paper_reproduction.md argues from:
linear LQ fails on the hysteretic model, the nonlinear design fixes it, the linearized coupling
(Eq. 28) leaves tens of µm on the quadratic plant, and with the paper's V, W the perturbation
feedback does not change the delayed-schedule error while the δν feedforward does. The loop is
rtctl's runtime `LQGController` (force coordinates); its linear loop radius is checked against
the controller's own decay.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg

ROOT = Path(__file__).resolve().parents[2]


def _load_tool():
    name = "reproduce_paper_under_test"
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / "reproduce_paper.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod          # dataclasses look their module up here
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    tool = _load_tool()
    out = tmp_path_factory.mktemp("repro")
    assert tool.main(["--out", str(out), "--quick"]) == 0
    text = (out / "paper_reproduction.md").read_text()
    return tool, out, text, tool.parse_error_table(text)


def test_figures_and_markdown_exist(quick_run):
    tool, out, text, table = quick_run
    for name, *_ in tool.FIGURES:
        png = out / "figures" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert png.stat().st_size > 10_000, name
        assert f"](figures/{name})" in text
    assert "## Tracking errors" in text and "## Where we disagree with the paper" in text
    expected = {"fig4", "fig5", "fig5-eq28", "fig6-eq28-own", "fig6-eq28", "fig6-eq11",
                "fig6-eq11-fine", "fig7", "fig8a", "fig8b", "fig8c", "fig8d", "fig8e"}
    assert expected <= set(table)


def test_linear_vs_nonlinear_design(quick_run):
    *_, t = quick_run
    rms = {k: v[0] for k, v in t.items()}
    assert rms["fig4"] < 0.1                              # linear regime: excellent
    assert rms["fig5"] > 10 * rms["fig6-eq11"]            # hysteretic + quadratic plant
    assert rms["fig5"] > 10 * rms["fig6-eq11-fine"]
    assert rms["fig5-eq28"] > 10 * rms["fig6-eq28-own"]   # hysteresis alone


def test_quadratic_aware_design_beats_linearized_coupling(quick_run):
    *_, t = quick_run
    assert t["fig6-eq28"][0] > 10.0                       # Eq. 28 design: tens of µm off (~30)
    assert t["fig6-eq11"][0] < 0.01 * t["fig6-eq28"][0]
    assert t["fig6-eq11-fine"][0] < 0.1                   # not only on its own model


def test_delay_and_feedback(quick_run):
    *_, t = quick_run
    ol = t["fig7"][0]
    assert ol > 5.0
    assert abs(t["fig8a"][0] - ol) < 0.05 * ol            # paper V, W: feedback inert
    assert abs(t["fig8b"][0] - ol) < 0.05 * ol
    assert t["fig8c"][0] < 0.5 * ol                       # δν with known δt helps
    assert t["fig8e"][0] < 0.5 * ol                       # integral action, matched W


def test_seeded_noise_is_reproducible(quick_run):
    tool, *_ = quick_run
    profile = tool.QUICK_PROFILE
    cfg = tool.paper_config(profile, tool.LARGE_STROKE_M)
    sched = tool.design_schedule(cfg, "nonlinear")
    case = tool.LoopCase("fig8b", "x", "x", True, False, True)
    a = tool.run_loop_case(case, sched, cfg, seed=7)
    b = tool.run_loop_case(case, sched, cfg, seed=7)
    c = tool.run_loop_case(case, sched, cfg, seed=8)
    assert (a.y_m == b.y_m).all()
    assert (a.y_m != c.y_m).any()                         # the noise does reach the loop


def test_loop_without_delay_reproduces_the_schedule(quick_run):
    """Plant stepping = `SampledTransducer.respond`; with no perturbation δu stays ~0."""
    tool, *_ = quick_run
    cfg = tool.paper_config(tool.QUICK_PROFILE, tool.LARGE_STROKE_M)
    sched = tool.design_schedule(cfg, "nonlinear")
    plant = tool.SampledTransducer.from_config(cfg)
    for feedback in (False, True):
        ls = tool.LoopSettings(0, feedback, None, 0.0, 1)
        y, u, _ = tool.simulate_delayed_loop(sched, plant, ls)
        assert abs(y - sched.y_star_m).max() < 1e-9
        assert abs(u - sched.u_star_A_per_m).max() < 1e-3


def _runtime_loop_matrix(tool, sched, scale: float, j: int = 10) -> np.ndarray:
    """One cycle of `LQGController` on the linear perturbation plant, as a matrix.

    State [s; ê]: s = ê's model without d (the plant, force = scale × commanded), ê the
    controller's Kalman estimate. Column i is the cycle applied to the i-th unit vector; the
    map is linear and (in force coordinates) the same at every j. Unit vectors keep δy = 0 or
    O(1 m), so y* + δy loses nothing to the rounding of y* (|y*| ≈ 1e-4 m)."""
    F, B, H = sched.kf_F, sched.kf_B, sched.kf_H
    g = sched.g_star_N_per_A_per_m
    m, ne = sched.K_fb.size, F.shape[0]
    ctrl = tool.LQGController(sched)
    M = np.zeros((m + ne, m + ne))
    for i in range(m + ne):
        v = np.zeros(m + ne)
        v[i] = 1.0
        ctrl.kf.x = v[m:, None].copy()
        ctrl.correct(j, sched.y_star_m[j] + float(H[0, :m] @ v[:m]))
        du = ctrl.feedback_field(j)
        ctrl.predict(j, du)
        M[:m, i] = F[:m, :m] @ v[:m] + B[:m, 0] * (scale * du * g[j + 1])
        M[m:, i] = ctrl.kf.x[:, 0]
    return M


def _decay_fit(tool, sched, scale: float, first: int, samples: int = 60):
    """Least-squares slope of log|δy_k| of the runtime loop after a constant 1 N tip force,
    over the samples from `first` on where δy is ≥ 1e6 ulps of y* (the controller reads
    δy = y_meas − y*, so a smaller δy is rounding, not decay): (rate, samples used)."""
    F, B, H = sched.kf_F, sched.kf_B, sched.kf_H
    g = sched.g_star_N_per_A_per_m
    ctrl = tool.LQGController(sched)
    x = np.zeros(F.shape[0])
    x[-1] = 1.0
    dy = np.zeros(samples)
    for j in range(samples):
        dy[j] = float(H[0] @ x)
        ctrl.correct(j, sched.y_star_m[j] + dy[j])
        du = ctrl.feedback_field(j)
        ctrl.predict(j, du)
        x = F @ x + B[:, 0] * (scale * du * g[j + 1])
    floor = 1e6 * np.spacing(np.abs(sched.y_star_m).max())
    above = np.cumprod(np.abs(dy[first:]) > floor).astype(bool)   # until the first below
    k_use = np.arange(first, samples)[above]
    slope = np.polyfit(k_use, np.log(np.abs(dy[k_use])), 1)[0]
    return float(np.exp(slope)), k_use.size


def test_loop_radius_is_the_runtime_controllers_decay(quick_run):
    """loop_spectral_radius (force coordinates, d̂ on the total force) is the decay rate of
    `LQGController` closing the loop on the linear perturbation plant, at 0.5× and 2× gain.

    Two independent checks: (1) the eigenvalues of the runtime controller's own one-cycle map
    (`_runtime_loop_matrix`) against the formula, within the round-off bound of a simple
    eigenvalue, n·ε·‖M‖·κ (κ its condition number; M diagonally balanced, since its states
    mix metres and newtons), with a factor 1e3 of margin (~3e-11 here); (2) a fit of
    the simulated decay over the samples that are above the rounding of y*, started once the
    second-largest mode is 1e-6 of the dominant one: each sample is then exact to ~2e-6
    relative, so the fitted rate is within 1e-4 (≥ 5 samples) of the true one. (A two-point
    estimate at samples 20 and 50 read δy ≈ 5e-22 m, below the 1.4e-20 m ulp of y*, and moved
    with the BLAS kernel.)"""
    tool, *_ = quick_run
    _, sched = tool.matched_estimator(tool.QUICK_PROFILE)
    for scale in (0.5, 2.0):
        M = _runtime_loop_matrix(tool, sched, scale)
        M, _ = scipy.linalg.matrix_balance(M, permute=False)   # D⁻¹ M D: same eigenvalues
        ev, vl, vr = scipy.linalg.eig(M, left=True, right=True)
        order = np.argsort(-np.abs(ev))
        i1, i2 = order[0], order[1]
        kappa = 1.0 / abs(vl[:, i1].conj() @ vr[:, i1])     # unit-norm eigenvectors
        tol = 1e3 * M.shape[0] * np.finfo(float).eps * np.linalg.norm(M, 2) * kappa
        rho = tool.loop_spectral_radius(sched, scale)
        assert 0.3 < rho < 0.9
        assert abs(abs(ev[i1]) - rho) <= tol, (scale, abs(ev[i1]), rho, tol)
        ratio = abs(ev[i2]) / rho
        first = int(np.ceil(np.log(1e-6) / np.log(ratio))) if ratio > 0 else 0
        rate, used = _decay_fit(tool, sched, scale, first)
        assert used >= 5, (scale, first, used)
        assert abs(rate - rho) < 1e-4, (scale, rate, rho)
    paper = tool.design_schedule(tool.paper_config(tool.QUICK_PROFILE, tool.LARGE_STROKE_M),
                                 "nonlinear")
    assert tool.loop_spectral_radius(paper) > 0.999     # paper V, W: inert


def test_a_rerun_keeps_the_hand_maintained_tail(tmp_path):
    """docs/paper_reproduction.md ends in a section maintained by hand (the two truths); the
    generator rewrites everything above its marker and keeps the rest as it is."""
    tool = _load_tool()
    path = tmp_path / "paper_reproduction.md"
    tail = f"{tool.HAND_MARKER} -->\n\n## Two implementations check each other\n\nkept.\n"
    path.write_text("# old generated text\n\n" + tail)
    assert tool._kept_by_hand(path) == "\n" + tail
    assert tool._kept_by_hand(tmp_path / "missing.md") == ""
    path.write_text("# generated only\n")
    assert tool._kept_by_hand(path) == ""
