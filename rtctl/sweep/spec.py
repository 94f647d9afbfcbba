"""What a sweep varies: `--vary key=lo:hi` ranges and the seeded uniform draws over them.

A range names one numeric configuration key (any `--set` key, e.g.
`plant_sim.mismatch.kL=0.9:1.1`); lo ≤ hi, both numbers. Float keys are drawn uniformly on
[lo, hi]; integer keys (e.g. `reference.lobes`) uniformly on the integers lo..hi. The draws
of N samples are a pure function of (ranges in the given order, N, seed): column by column
from `numpy.random.default_rng(seed)`. Every drawn configuration is validated with
`load_config` before anything runs, so a value outside a key's allowed range is a
ConfigError (exit 78) naming the sample, not a failed session.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rtctl.config import ConfigError, config_to_dict, load_config


@dataclass(frozen=True)
class VaryRange:
    """One varied key: inclusive range, whether its values are integers, and its nominal
    value (the base configuration's; 1 for an unset mismatch factor, 0 for other unset
    table entries such as drifts)."""
    key: str
    lo: float
    hi: float
    integer: bool = False
    nominal: float | None = None

    def set_item(self, value) -> str:
        """The `--set` override for one drawn value."""
        return f"{self.key}={int(value)}" if self.integer else f"{self.key}={float(value)!r}"


def parse_vary(text: str) -> VaryRange:
    """Parse `key=lo:hi` (numbers; lo ≤ hi); the key itself is checked by `resolve_ranges`."""
    if "=" not in text:
        raise ConfigError(f"--vary {text!r}: expected key=lo:hi, e.g. "
                          f"plant_sim.mismatch.kL=0.9:1.1")
    key, rng = (part.strip() for part in text.split("=", 1))
    parts = rng.split(":")
    if not key or len(parts) != 2:
        raise ConfigError(f"--vary {text!r}: expected key=lo:hi, e.g. "
                          f"plant_sim.mismatch.kL=0.9:1.1")
    try:
        lo, hi = float(parts[0]), float(parts[1])
    except ValueError:
        raise ConfigError(f"--vary {text!r}: lo and hi must be numbers, got "
                          f"{parts[0]!r} and {parts[1]!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ConfigError(f"--vary {text!r}: lo and hi must be finite numbers")
    if lo > hi:
        raise ConfigError(f"--vary {text!r}: lo = {lo:g} is above hi = {hi:g}")
    return VaryRange(key, lo, hi)


def _lookup(data: dict, key: str):
    node = data
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def resolve_ranges(config: str | Path | None, sets: tuple | list,
                   ranges: list[VaryRange]) -> list[VaryRange]:
    """Check each key against the schema (unknown, non-numeric, out-of-range ends → ConfigError)
    and mark integer keys; returns the ranges to draw from."""
    if not ranges:
        raise ConfigError("sweep: give at least one --vary key=lo:hi")
    keys = [r.key for r in ranges]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise ConfigError(f"--vary: {', '.join(dup)} given more than once")
    base = config_to_dict(load_config(config, list(sets)))
    out = []
    for r in ranges:
        current = _lookup(base, r.key)
        if isinstance(current, bool) or isinstance(current, (str, list, dict)):
            raise ConfigError(f"--vary {r.key}: not a numeric key (its value is "
                              f"{current!r})")
        integer = isinstance(current, int)
        if integer and (r.lo != int(r.lo) or r.hi != int(r.hi)):
            raise ConfigError(f"--vary {r.key}={r.lo:g}:{r.hi:g}: {r.key} is an integer key; "
                              f"give integer ends")
        if current is None:
            current = 1.0 if r.key.startswith("plant_sim.mismatch.") else 0.0
        rr = VaryRange(r.key, r.lo, r.hi, integer, float(current))
        for end in (rr.lo, rr.hi):
            try:
                load_config(config, [*sets, rr.set_item(end)])
            except ConfigError as e:
                raise ConfigError(f"--vary {r.key}={r.lo:g}:{r.hi:g}: {e}") from None
        out.append(rr)
    return out


def draw(ranges: list[VaryRange], samples: int, seed: int) -> list[dict]:
    """N parameter dicts {key: value}, uniform over the ranges, reproducible from the seed."""
    if samples < 1:
        raise ConfigError(f"--samples {samples}: must be >= 1")
    rng = np.random.default_rng(seed)
    cols = {}
    for r in ranges:
        if r.integer:
            cols[r.key] = [int(v) for v in rng.integers(int(r.lo), int(r.hi) + 1, samples)]
        else:
            cols[r.key] = [float(v) for v in rng.uniform(r.lo, r.hi, samples)]
    return [{r.key: cols[r.key][i] for r in ranges} for i in range(samples)]


def sample_sets(ranges: list[VaryRange], params: dict) -> list[str]:
    """The `--set` overrides of one sample."""
    return [r.set_item(params[r.key]) for r in ranges]


def validate_samples(config: str | Path | None, sets: tuple | list, ranges: list[VaryRange],
                     draws: list[dict]) -> None:
    """load_config every drawn configuration; the first invalid one raises ConfigError."""
    for i, params in enumerate(draws):
        try:
            load_config(config, [*sets, *sample_sets(ranges, params)])
        except ConfigError as e:
            raise ConfigError(f"sweep sample {i} ({_fmt(params)}): {e}") from None


def _fmt(params: dict) -> str:
    return ", ".join(f"{k}={v:.6g}" for k, v in params.items())
