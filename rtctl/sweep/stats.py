"""The distribution of a sweep's tracking error and which varied parameters drive it.

Over the samples that ran (status "ran"; a FAULTed session counts, its error covers the time
before the fault and it is listed under `faulted`):

- for the truth RMS and the truth maximum error: median, 95th percentile (linear
  interpolation between order statistics, `numpy.percentile`), and the worst sample (value,
  index, parameters);
- for each varied parameter p and the truth RMS e: Spearman's rank correlation ρ(p, e) with
  its two-sided p-value (`scipy.stats.spearmanr`; monotonic, not only linear, dependence),
  the least-squares slope de/dp (m per unit of p) and the change it predicts over the range,
  slope × (hi − lo); and ρ(|p − p_nom|, e) against the distance from the nominal value, since
  a mismatch usually hurts in both directions (a V, which ρ(p, e) misses on a range centred
  on the nominal). The drivers are sorted by the larger of |ρ| and |ρ_dev|. A parameter that
  does not vary, or fewer than 3 samples, gives None.
"""

from __future__ import annotations

import numpy as np


def _dist(values: np.ndarray, rows: list[dict]) -> dict:
    worst = int(np.argmax(values))
    return {"median_m": float(np.median(values)), "p95_m": float(np.percentile(values, 95)),
            "worst_m": float(values[worst]), "worst_index": rows[worst]["index"],
            "worst_params": rows[worst]["params"]}


def _rho(p: np.ndarray, e: np.ndarray) -> tuple[float | None, float | None]:
    if p.size < 3 or np.ptp(p) == 0 or np.ptp(e) == 0:
        return None, None
    from scipy.stats import spearmanr

    res = spearmanr(p, e)
    return float(res.statistic), float(res.pvalue)


def driver(key: str, lo: float, hi: float, nominal: float | None, p: np.ndarray,
           e: np.ndarray) -> dict:
    """Rank correlations and linear fit of error e against parameter p."""
    rho, pv = _rho(p, e)
    rho_dev, pv_dev = _rho(np.abs(p - nominal), e) if nominal is not None else (None, None)
    out = {"key": key, "nominal": nominal, "spearman_rho": rho, "p_value": pv,
           "spearman_rho_deviation": rho_dev, "p_value_deviation": pv_dev,
           "slope_m_per_unit": None, "effect_over_range_m": None}
    if rho is not None:
        slope = float(np.polyfit(p, e, 1)[0])
        out.update(slope_m_per_unit=slope, effect_over_range_m=slope * (hi - lo))
    return out


def strength(d: dict) -> float:
    """max(|ρ|, |ρ_dev|), 0 when undefined: the sort key of the drivers."""
    return max(abs(d["spearman_rho"] or 0.0), abs(d["spearman_rho_deviation"] or 0.0))


def summarize(rows: list[dict], ranges) -> dict:
    """Summary of sample rows (see the module docstring); `ranges` are the VaryRanges."""
    ran = [r for r in rows if r["status"] == "ran" and r["truth_rms_error_m"] is not None]
    out = {"samples": len(rows), "ran": len(ran),
           "refused": [r["index"] for r in rows if r["status"] == "refused"],
           "errors": [r["index"] for r in rows if r["status"] == "error"],
           "faulted": [r["index"] for r in ran if r["final_state"] == "FAULT"],
           "rms": None, "max": None, "drivers": []}
    if not ran:
        return out
    rms = np.array([r["truth_rms_error_m"] for r in ran])
    mx = np.array([r["truth_max_error_m"] for r in ran])
    out["rms"] = _dist(rms, ran)
    out["max"] = _dist(mx, ran)
    drivers = [driver(rg.key, rg.lo, rg.hi, rg.nominal,
                      np.array([float(r["params"][rg.key]) for r in ran]), rms)
               for rg in ranges]
    out["drivers"] = sorted(drivers, key=lambda d: -strength(d))
    return out
