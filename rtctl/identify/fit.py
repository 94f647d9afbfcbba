"""The fit: bounded nonlinear least squares of the simulated tip on the measured one.

Parameters. The tip alone cannot separate every Table 1 value (docs/identify.md):

- scaling the magnetization change δM (χ_m, M_R), the bias M0 and a1 as (s, s, s, 1/s²)
  leaves the force A a1 (2 M0 δM + δM²) unchanged (exactly);
- the static tip gain is a1 A M0² / K_s with K_s = Y^M A / L + k_L: a stiffer rod with a
  larger bias gives the same stroke; only the load mass's dynamics (ζ ≈ 1 at 2 kHz
  sampling) tell k_L from M0, and weakly (its relative standard deviation came out > 1 with
  k_L free);
- c_D and c_L act nearly in parallel (c_D A / L + c_L).

So the fit estimates FREE = (χ_m, M_R, M0, b, H_c, c, c_D) with a1, k_L, Y^M, m_L, c_L
(and the geometry A, L, ρ) FIXED at the configuration's (data-sheet) values, and reports
the combinations the tip does determine, whatever is fixed (`combinations`): χ_m/M0,
M_R/M0, b, H_c, c, the stroke gain a1 A M0²/K_s and the rod's corner K_s/(c_D A/L + c_L).

Solver: `scipy.optimize.least_squares` (trust-region reflective, bounded) on
θ_i = ln(p_i / p_i,nominal) ∈ [−BOUND, BOUND], residual (y_model − y_meas) on the training
segments, finite-difference Jacobian (the model is smooth: the H_I integral is exact), from
several starting points (a local process pool, `rtctl.sweep.engine`). Intervals: from the
Jacobian at the optimum, Cov = s² (JᵀJ)⁻¹ with s² = RSS/(n − p), 95 % = ±1.96 σ (delta
method for the combinations); and by a bootstrap over blocks of the training segments (the
blocks resampled with replacement, the fit restarted at the optimum).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from rtctl.config import Config, config_from_dict, config_to_dict
from rtctl.identify.model import ModelParams, ResponseModel

FREE = ("chi_m", "MR", "M0", "b", "Hc", "c", "cD")
FIXED = ("a1", "kL", "YM", "mL", "cL")
#: Bounds of ln(p / p_nominal): a factor e^±0.5 (0.61 … 1.65) around the data sheet.
BOUND = 0.5
#: Relative spread of the starting points (ln units, seeded).
START_SPREAD = 0.15
#: A fit that ends with a parameter this close to a bound (ln units) has not converged.
AT_BOUND = 1e-3
#: Bootstrap blocks: training samples per block (0.1 s at 2 kHz).
BLOCK_SAMPLES = 200
Z95 = 1.959963984540054
#: Stopping tolerances. The loop's shape leaves two valleys (M_R with b, H_c with c, |ρ| ≈
#: 0.97): looser ones (1e-8 / 1e-10) stopped early along them, by 6 % in b (12 noise seeds).
XTOL, FTOL = 1e-10, 1e-12


class FitError(ValueError):
    """The fit did not converge (or does not explain the data); nothing is written."""

    exit_code = 65


@dataclass(frozen=True)
class Problem:
    """What a worker needs to evaluate the residual (picklable)."""
    config: dict                # config_to_dict of the session's configuration
    u_A_per_m: np.ndarray
    y_m: np.ndarray
    train: np.ndarray           # bool mask
    substeps: int
    hc_points: int


@dataclass(frozen=True)
class StartResult:
    index: int
    theta: np.ndarray
    cost: float
    nfev: int
    status: int
    message: str
    wall_s: float
    jac: np.ndarray | None = None


@dataclass
class FitResult:
    params: ModelParams
    theta: np.ndarray
    starts: list
    best: StartResult
    cov_theta: np.ndarray
    sigma_m: float
    n_train: int
    combos: dict = field(default_factory=dict)
    bootstrap: dict = field(default_factory=dict)


def nominal(cfg: Config) -> ModelParams:
    return ModelParams.from_config(cfg)


def params_of(p0: ModelParams, theta: np.ndarray) -> ModelParams:
    return p0.replace(**{n: getattr(p0, n) * math.exp(float(t))
                         for n, t in zip(FREE, theta, strict=True)})


class Residual:
    """r(θ) = y_model(θ) − y_meas on the training samples (m), optionally weighted."""

    def __init__(self, prob: Problem, weights: np.ndarray | None = None) -> None:
        self.cfg = config_from_dict(prob.config)
        self.p0 = nominal(self.cfg)
        self.model = ResponseModel(self.cfg, prob.u_A_per_m, substeps=prob.substeps,
                                   hc_points=prob.hc_points)
        self.y = prob.y_m
        self.train = prob.train
        self.w = None if weights is None else np.sqrt(weights)

    def __call__(self, theta: np.ndarray) -> np.ndarray:
        r = (self.model.tip_m(params_of(self.p0, theta)) - self.y)[self.train]
        return r if self.w is None else r * self.w


def _solve(prob: Problem, x0: np.ndarray, weights=None, max_nfev: int | None = None):
    fun = Residual(prob, weights)
    return least_squares(fun, x0, bounds=(-BOUND, BOUND), x_scale=0.1, diff_step=1e-4,
                         xtol=XTOL, ftol=FTOL, gtol=FTOL, max_nfev=max_nfev)


def run_start(task: tuple) -> StartResult:
    """One starting point (a top-level function: runs in a pool worker)."""
    prob, index, x0 = task
    t0 = time.perf_counter()
    sol = _solve(prob, np.asarray(x0, dtype=float))
    return StartResult(index, sol.x, float(sol.cost), int(sol.nfev), int(sol.status),
                       str(sol.message), time.perf_counter() - t0, sol.jac)


def run_bootstrap(task: tuple) -> np.ndarray:
    """One bootstrap refit from the optimum with block weights (pool worker)."""
    prob, x0, weights = task
    return _solve(prob, np.asarray(x0, dtype=float), weights, max_nfev=20).x


def starting_points(n: int, seed: int) -> list[np.ndarray]:
    """The data sheet, then n − 1 points spread START_SPREAD around it (seeded)."""
    rng = np.random.default_rng(seed)
    pts = [np.zeros(len(FREE))]
    for _ in range(n - 1):
        pts.append(np.clip(rng.normal(0.0, START_SPREAD, len(FREE)), -0.8 * BOUND,
                           0.8 * BOUND))
    return pts


def _map(fn, tasks, workers: int, progress, label: str, engine: str = "local"):
    """Results of fn over tasks, in task order: in this process for one local worker, else
    on the sweep's engine (`local` process pool, or `dask` bound to 127.0.0.1)."""
    out: list = [None] * len(tasks)
    if engine == "local" and (workers <= 1 or len(tasks) <= 1):
        for i, t in enumerate(tasks):
            out[i] = fn(t)
            progress(f"{label} {i + 1}/{len(tasks)}")
        return out
    from rtctl.sweep.engine import make_engine
    with make_engine(engine, min(workers, len(tasks))) as eng:
        for n, (i, res) in enumerate(eng.map_unordered(fn, tasks), start=1):
            if isinstance(res, BaseException):
                raise res
            out[i] = res
            progress(f"{label} {n}/{len(tasks)}")
    return out


def fit(prob: Problem, *, starts: int = 4, workers: int = 2, seed: int = 1,
        bootstrap: int = 0, engine: str = "local",
        progress: Callable[[str], None] | None = None) -> FitResult:
    """Multi-start fit, Jacobian covariance and (optionally) the segment bootstrap."""
    say = progress or (lambda text: None)
    tasks = [(prob, i, x0) for i, x0 in enumerate(starting_points(starts, seed))]
    results = _map(run_start, tasks, workers, say, "fit start", engine)
    ok = [r for r in results if r.status > 0 and np.all(np.isfinite(r.theta))]
    if not ok:
        worst = results[0]
        raise FitError(f"the fit did not converge from any of {starts} starting points "
                       f"({worst.message}); record a longer excitation or check the log")
    best = min(ok, key=lambda r: r.cost)
    at = [FREE[i] for i in np.flatnonzero(np.abs(best.theta) > BOUND - AT_BOUND)]
    if at:
        raise FitError(f"the fit ran into its bound on {', '.join(at)} (beyond a factor "
                       f"{math.exp(BOUND):.2f} of the configuration's value): the "
                       f"configuration's [plant]/[hysteresis]/[actuator] are too far from "
                       f"this actuator, or the fixed parameters ({', '.join(FIXED)}) are "
                       f"wrong; set them closer and identify again")
    n = int(prob.train.sum())
    J = best.jac
    s2 = 2.0 * best.cost / max(n - len(FREE), 1)
    cov = s2 * np.linalg.pinv(J.T @ J)
    cfg = config_from_dict(prob.config)
    p0 = nominal(cfg)
    res = FitResult(params_of(p0, best.theta), best.theta, results, best, cov, math.sqrt(s2),
                    n)
    res.combos = combination_intervals(cfg, p0, best.theta, cov)
    if bootstrap > 0:
        res.bootstrap = _bootstrap(prob, best.theta, bootstrap, workers, seed, say, cfg, p0,
                                   engine)
    return res


def _bootstrap(prob, theta, count, workers, seed, say, cfg, p0, engine) -> dict:
    idx = np.flatnonzero(prob.train)
    n_blocks = max(2, idx.size // BLOCK_SAMPLES)
    block_of = np.minimum(np.arange(idx.size) * n_blocks // idx.size, n_blocks - 1)
    rng = np.random.default_rng(seed + 1000)
    tasks = []
    for _ in range(count):
        pick = np.bincount(rng.integers(0, n_blocks, n_blocks), minlength=n_blocks)
        tasks.append((prob, theta, pick[block_of].astype(float)))
    thetas = np.array(_map(run_bootstrap, tasks, workers, say, "bootstrap", engine))
    values = {name: [] for name in combination_names()}
    for th in thetas:
        for name, v in combinations(cfg, params_of(p0, th)).items():
            values[name].append(v)
    out = {"count": count, "blocks": int(n_blocks), "parameters": {}, "combinations": {}}
    for i, name in enumerate(FREE):
        v = getattr(p0, name) * np.exp(thetas[:, i])
        out["parameters"][name] = _percentiles(v)
    for name, v in values.items():
        out["combinations"][name] = _percentiles(np.asarray(v))
    return out


def _percentiles(v: np.ndarray) -> dict:
    lo, hi = np.percentile(v, [2.5, 97.5])
    return {"lo": float(lo), "hi": float(hi), "std": float(np.std(v, ddof=1))}


def combination_names() -> tuple[str, ...]:
    return ("chi_m/M0", "MR/M0", "b", "Hc", "c", "stroke_gain_m", "rod_corner_per_s")


def combinations(cfg: Config, p: ModelParams) -> dict:
    """The identifiable combinations of a parameter set (see the module docstring).

    stroke_gain_m = a1 A M0² / K_s (the static tip per (M/M0)² − 1, m); rod_corner_per_s =
    K_s / (c_D A / L + c_L), K_s = Y^M A / L + k_L."""
    A, L = cfg.plant.A, cfg.plant.L
    Ks = p.YM * A / L + p.kL
    return {"chi_m/M0": p.chi_m / p.M0, "MR/M0": p.MR / p.M0, "b": p.b, "Hc": p.Hc, "c": p.c,
            "stroke_gain_m": p.a1 * A * p.M0 ** 2 / Ks,
            "rod_corner_per_s": Ks / (p.cD * A / L + p.cL)}


def combination_intervals(cfg: Config, p0: ModelParams, theta: np.ndarray,
                          cov: np.ndarray) -> dict:
    """Value and 95 % interval of each combination (delta method in θ)."""
    base = combinations(cfg, params_of(p0, theta))
    grads = np.zeros((len(base), theta.size))
    h = 1e-6
    for i in range(theta.size):
        d = theta.copy()
        d[i] += h
        c = combinations(cfg, params_of(p0, d))
        grads[:, i] = [(c[k] - base[k]) / h for k in base]
    out = {}
    for g, (name, v) in zip(grads, base.items(), strict=True):
        sd = math.sqrt(max(float(g @ cov @ g), 0.0))
        out[name] = {"value": v, "lo": v - Z95 * sd, "hi": v + Z95 * sd, "std": sd}
    return out


def parameter_intervals(res: FitResult) -> dict:
    """Value, 95 % interval (from the Jacobian, in ln p) of each free parameter."""
    out = {}
    for i, name in enumerate(FREE):
        v = getattr(res.params, name)
        sd = math.sqrt(max(float(res.cov_theta[i, i]), 0.0))
        out[name] = {"value": v, "lo": v * math.exp(-Z95 * sd), "hi": v * math.exp(Z95 * sd),
                     "rel_std": sd}
    return out


def correlation(res: FitResult) -> np.ndarray:
    sd = np.sqrt(np.maximum(np.diag(res.cov_theta), 1e-300))
    return res.cov_theta / np.outer(sd, sd)


def make_problem(cfg: Config, u: np.ndarray, y: np.ndarray, train: np.ndarray, *,
                 substeps: int = 4, hc_points: int | None = None) -> Problem:
    from rtctl.identify.model import HC_POINTS
    return Problem(config_to_dict(cfg), np.asarray(u, dtype=float), np.asarray(y, dtype=float),
                   np.asarray(train, dtype=bool), int(substeps), int(hc_points or HC_POINTS))
