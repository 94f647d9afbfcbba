"""The LQG design does not move with the floating-point kernel beyond round-off.

At 100 Hz the sampled rod is nilpotent to round-off (every FE mode decays by ~1e-36 in a
sample), which makes the symplectic pencil of the Schur DARE method degenerate: scipy's
`solve_discrete_are` returned an indefinite Kalman covariance whose entries changed 1e3-fold
between OpenBLAS kernels. These tests pin the properties the structured doubling solver must
have: a symmetric positive semidefinite solution that satisfies the equation, output changes
bounded by the condition of the problem under round-off-sized input changes, and the same
numbers under another OpenBLAS kernel.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from rtctl.config import load_config
from rtctl.design.lqg import design_lqg, force_units
from rtctl.design.riccati import RiccatiError, solve_dare
from rtctl.model.rod import DiscreteModel
from rtctl.model.transducer import SampledTransducer

#: The paper's regulator weights at its 100 Hz with an estimator told the sensor's noise
#: (tools/reproduce_paper.py's matched estimator): the case whose gains moved with the kernel.
#: The gains depend on the rod and the weights only; the 20 Hz profile keeps the configuration
#: below the Nyquist frequency of the 100 Hz loop (refused at load otherwise).
SLOW_SETS = ("loop.rate_hz=100", "reference.rpm=600", "design.q1=1e16", "design.q2=1e11",
             "design.R_fb=1e-12", "design.V=1.0", "design.W=3.33333e-15", "design.delay_s=0")
G_BAR = 0.5                     # N per A/m: the mean gain only scales the field penalty
EPS = np.finfo(float).eps


def _design(sets=SLOW_SETS):
    cfg = load_config(None, sets)
    disc = SampledTransducer.from_config(cfg).disc
    return cfg, disc, design_lqg(disc, G_BAR, cfg.design, cfg.plant.elements)


def test_doubling_equals_schur_on_a_well_conditioned_problem():
    rng = np.random.default_rng(20240611)
    n = 6
    A = rng.standard_normal((n, n)) * 0.6
    B = rng.standard_normal((n, 2))
    G = rng.standard_normal((n, n))
    Q = G @ G.T / n
    R = np.diag([0.5, 2.0])
    X = solve_dare(A, B, Q, R)
    ref = solve_discrete_are(A, B, Q, R)
    assert np.allclose(X, ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())
    scaled = solve_dare(A, B, Q, R, scale=np.geomspace(1e-6, 1e3, n))
    assert np.allclose(scaled, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_unstabilizable_problem_is_a_clear_error():
    A = np.diag([1.5, 0.5])
    B = np.array([[0.0], [1.0]])                   # the unstable mode gets no input
    with pytest.raises(RiccatiError, match="stabilizable"):
        solve_dare(A, B, np.eye(2), np.eye(1))


def test_kalman_covariance_is_psd_and_solves_the_dare():
    """In force units (x = diag(t) x̃) the a-priori covariance is a symmetric PSD matrix
    that satisfies P = F P Fᵀ − F P Hᵀ (H P Hᵀ + R)⁻¹ H P Fᵀ + Q to round-off."""
    _, disc, g = _design()
    t = force_units(disc, g.kf_F.shape[0])
    P = g.kf_P / np.outer(t, t)
    F = g.kf_F * t[None, :] / t[:, None]
    H = g.kf_H * t[None, :]
    Q = g.kf_Q / np.outer(t, t)
    R = g.kf_R
    scale = np.abs(P).max()
    assert np.array_equal(P, P.T)
    assert np.linalg.eigvalsh(P).min() >= -100 * P.shape[0] * EPS * scale
    S = float((H @ P @ H.T + R)[0, 0])
    resid = F @ P @ F.T - np.outer(F @ P @ H[0], H[0] @ P @ F.T) / S + Q - P
    assert np.abs(resid).max() <= 100 * P.shape[0] * EPS * scale
    K = g.kf_P @ g.kf_H.T / float((g.kf_H @ g.kf_P @ g.kf_H.T + R)[0, 0])
    assert np.allclose(g.kf_K, K, rtol=1e-12, atol=0)


def _relative_change(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(a)).max())


def test_gains_move_with_the_inputs_only_by_round_off():
    """Inputs changed by 1e-12 relative (seeded) move the gains by ≤ 1e-8 relative: a
    condition number ≤ 1e4, where the Schur solution's Kalman gain moved by O(1)."""
    cfg, disc, g0 = _design()
    rng = np.random.default_rng(13)

    def nudge(a):
        return a * (1.0 + 1e-12 * rng.uniform(-1.0, 1.0, np.shape(a)))

    disc2 = DiscreteModel(nudge(disc.Phi), nudge(disc.Gamma0), nudge(disc.Gamma1), disc.C,
                          disc.dt_s, disc.method)
    d2 = dataclasses.replace(cfg.design, V=nudge(cfg.design.V), W=nudge(cfg.design.W))
    g1 = design_lqg(disc2, G_BAR, d2, cfg.plant.elements)
    for name in ("K_fb", "kf_K", "kf_P"):
        assert _relative_change(getattr(g0, name), getattr(g1, name)) <= 1e-8, name


_DUMP = """
import json, sys
sys.path.insert(0, {root!r})
from tests.design.test_riccati_conditioning import _design, SLOW_SETS
_, _, g = _design()
print(json.dumps({{k: getattr(g, k).tolist() for k in ("K_fb", "kf_K", "kf_P")}}))
"""


def _gains_under(coretype: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    if coretype:
        env["OPENBLAS_CORETYPE"] = coretype
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = subprocess.run([sys.executable, "-c", _DUMP.format(root=root)], env=env,
                         capture_output=True, text=True, timeout=120, check=True)
    return {k: np.array(v) for k, v in json.loads(out.stdout).items()}


def test_gains_are_the_same_under_another_blas_kernel():
    """The machine's own OpenBLAS kernel against the generic SSE one (Prescott, which every
    x86-64 CPU runs): the gains agree to 1e-10 relative (round-off times the condition
    bound above). A BLAS that ignores OPENBLAS_CORETYPE runs the same kernel twice."""
    native, generic = _gains_under(None), _gains_under("Prescott")
    for name in native:
        assert _relative_change(native[name], generic[name]) <= 1e-10, name
