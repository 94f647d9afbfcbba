"""The schedule file: a versioned, validated, hashed container of one offline design.

Two layouts, told apart by the version (version 1 files, designed before the timing-true LQG,
are refused):

- version 2, layout "time" (`reference.sync = "time"`; files written before the orbit
  layout keep working unchanged): the time series below, index j = the cycle from start;
- version 3, layout "orbit" (`reference.sync = "angle"`, `rtctl.design.periodic`): no time
  series; `orbit_coeffs` (sections, n_theta, 3, nq), `ramp_in_coeffs` and `ramp_out_coeffs`
  (points, 3, nq) — rows of meta `orbit.columns` then the 2N rod states, as coefficients of
  the quadratic in the speed ratio — and `section_z_m` (sections,), plus the discrete model
  and the gains as in version 2. Its meta has `layout` = "orbit" and `orbit` (grid, speeds,
  ramps, repeat residual, speed-band and blending checks, profile hash). Asking an orbit
  schedule for a time series is a `LayoutError` saying to play it by angle.

Version 2, a NumPy `.npz` archive (no pickles) with
- arrays: `u_star_A_per_m`, `x_star`, `y_star_m`, `r_m`, `M_star_A_per_m`, `F_star_N`,
  `g_star_N_per_A_per_m`, `du_ff_A_per_m`, the timing series `y_meas_star_m`,
  `r_meas_m` (`rtctl.design.timing.timing_series`)
  (length T+1, or (T+1, 2N) for x*), the discrete model
  `Phi`, `Gamma0`, `Gamma1`, `C`, and the gains `K_fb`, `kf_F`, `kf_B`, `kf_H`, `kf_Q`, `kf_R`,
  `kf_K`, `kf_P`, `tip_selector`;
- `meta`: UTF-8 JSON with `format`, `version`, `kind` (nonlinear | linear), `rate_hz`, `hold`,
  `steps`, `model_hash`, `g_bar`, `disturbance_state`, `delay_samples`, `timing` (the
  modelled command and sensor delays, `rtctl.design.timing.timing_meta`), `solve` (...),
  `scenario` and `config_toml` (the configuration it came from);
- `content_hash`: SHA-256 over the meta JSON and every array's name, dtype, shape and bytes.
Loading checks the archive, version, names, shapes, finiteness and hash, and raises
`ScheduleError` (exit code 65, EX_DATAERR) with what is wrong.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import threading
import tokenize
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMAT = "rtctl-schedule"
VERSION = 2              # layout "time"
ORBIT_VERSION = 3        # layout "orbit"
VERSIONS = (VERSION, ORBIT_VERSION)
_SERIES = ("u_star_A_per_m", "y_star_m", "r_m", "M_star_A_per_m", "F_star_N",
           "g_star_N_per_A_per_m", "du_ff_A_per_m", "y_meas_star_m", "r_meas_m")
_MATRICES = ("x_star", "Phi", "Gamma0", "Gamma1", "C", "K_fb", "kf_F", "kf_B", "kf_H", "kf_Q",
             "kf_R", "kf_K", "kf_P", "tip_selector")
ARRAY_NAMES = _SERIES + _MATRICES
ORBIT_ARRAYS = ("orbit_coeffs", "ramp_in_coeffs", "ramp_out_coeffs", "section_z_m")
ORBIT_ARRAY_NAMES = ORBIT_ARRAYS + tuple(m for m in _MATRICES if m != "x_star")


class ScheduleError(ValueError):
    """A schedule file that cannot be used; the message says which file and why."""

    exit_code = 65


class LayoutError(ScheduleError, AttributeError):
    """A time series asked of an orbit schedule (or the orbit of a time schedule)."""


@dataclass(frozen=True)
class Schedule:
    """A loaded (or freshly designed) schedule: arrays by name plus metadata."""
    arrays: dict
    meta: dict

    def __getattr__(self, name: str):
        arrays = object.__getattribute__(self, "arrays")
        if name in arrays:
            return arrays[name]
        meta = object.__getattribute__(self, "meta")
        if name in _SERIES + ("x_star",) and meta.get("layout") == "orbit":
            raise LayoutError(f"this is an angle-synchronous (orbit) schedule: it has no time "
                              f"series {name!r}; play it with reference.sync = \"angle\" or "
                              f"design a time schedule (reference.sync = \"time\")")
        raise AttributeError(name)

    @property
    def layout(self) -> str:
        """"time" (version 2) or "orbit" (version 3)."""
        return str(self.meta.get("layout", "time"))

    @property
    def steps(self) -> int:
        return int(self.meta["steps"])

    @property
    def rate_hz(self) -> float:
        return float(self.meta["rate_hz"])

    @property
    def content_hash(self) -> str:
        return content_hash(self.arrays, self.meta)


def content_hash(arrays: dict, meta: dict) -> str:
    """SHA-256 hex over the canonical meta JSON and all arrays (sorted by name)."""
    h = hashlib.sha256()
    h.update(json.dumps(meta, sort_keys=True, separators=(",", ":")).encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def save_schedule(sched: Schedule, path: str | Path) -> str:
    """Write exactly `path` (atomically: temp file then rename); returns the content hash."""
    path = Path(path)
    digest = content_hash(sched.arrays, sched.meta)
    buf = io.BytesIO()
    payload = {k: np.asarray(v) for k, v in sched.arrays.items()}
    payload["meta"] = np.frombuffer(json.dumps(sched.meta, sort_keys=True).encode(),
                                    dtype=np.uint8)
    payload["content_hash"] = np.frombuffer(digest.encode(), dtype=np.uint8)
    np.savez(buf, **payload)
    try:
        write_atomic(path, buf.getvalue())
    except OSError as e:
        raise ScheduleError(f"{path}: cannot write schedule ({e.strerror})") from None
    return digest


def write_atomic(path: Path, data: bytes) -> None:
    """Write `data` to a temp file beside `path`, fsync, rename over `path` (raises OSError).

    The temp name is unique per process and thread, so concurrent writers of the same file
    (sweep workers sharing a cached schedule) never collide; the last rename wins whole.
    """
    tmp = path.with_name(f"{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def load_schedule(path: str | Path) -> Schedule:
    """Read and verify a schedule file; raises ScheduleError naming the problem."""
    path = Path(path)
    if not path.is_file():
        raise ScheduleError(f"{path}: no such schedule file")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, NotImplementedError,
            SyntaxError, tokenize.TokenError, KeyError, TypeError) as e:
        raise ScheduleError(f"{path}: not a readable schedule archive (truncated or not a "
                            f"schedule: {type(e).__name__}: {e})") from None
    for key in ("meta", "content_hash"):
        if key not in data:
            raise ScheduleError(f"{path}: not an rtctl schedule (missing {key!r})")
    try:
        meta = json.loads(bytes(data.pop("meta")).decode())
        stored = bytes(data.pop("content_hash")).decode()
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ScheduleError(f"{path}: corrupt metadata ({e})") from None
    if meta.get("format") != FORMAT:
        raise ScheduleError(f"{path}: not an rtctl schedule (format {meta.get('format')!r})")
    if meta.get("version") not in VERSIONS:
        raise ScheduleError(f"{path}: schedule format version {meta.get('version')!r} is not "
                            f"supported (this rtctl reads version {VERSION}: the timing-true "
                            f"LQG with command and sensor delays, time-indexed, and version "
                            f"{ORBIT_VERSION}: the angle-indexed orbit); redesign it with "
                            f"`rtctl design`")
    layout = meta.get("layout", "time")
    if (layout == "orbit") != (meta["version"] == ORBIT_VERSION):
        raise ScheduleError(f"{path}: layout {layout!r} does not match version "
                            f"{meta['version']!r}; redesign it with `rtctl design`")
    if layout == "orbit":
        _check_orbit_arrays(path, data, meta)
    else:
        _check_arrays(path, data, meta)
    if content_hash(data, meta) != stored:
        raise ScheduleError(f"{path}: content hash mismatch: the file was altered or damaged; "
                            f"redesign it with `rtctl design`")
    return Schedule(data, meta)


def _check_arrays(path: Path, data: dict, meta: dict) -> None:
    missing = [n for n in ARRAY_NAMES if n not in data]
    if missing:
        raise ScheduleError(f"{path}: missing arrays {', '.join(missing)}")
    steps = int(meta.get("steps", -1))
    for name in _SERIES:
        if data[name].shape != (steps + 1,):
            raise ScheduleError(f"{path}: {name} has shape {data[name].shape}, expected "
                                f"({steps + 1},) for {steps} steps")
    n = data["Phi"].shape[0]
    nq = int(meta.get("timing", {}).get("command_slots", 1))
    expected = {"x_star": (steps + 1, n), "Phi": (n, n), "Gamma0": (n,), "Gamma1": (n,),
                "C": (n,), "K_fb": (n + nq,)}
    for name, shape in expected.items():
        if data[name].shape != shape:
            raise ScheduleError(f"{path}: {name} has shape {data[name].shape}, expected {shape}")
    for name in ARRAY_NAMES:
        if not np.all(np.isfinite(data[name])):
            raise ScheduleError(f"{path}: {name} holds non-finite values")


def _check_orbit_arrays(path: Path, data: dict, meta: dict) -> None:
    missing = [n for n in ORBIT_ARRAY_NAMES if n not in data]
    if missing:
        raise ScheduleError(f"{path}: missing arrays {', '.join(missing)}")
    orbit = meta.get("orbit", {})
    n = data["Phi"].shape[0]
    nq = len(orbit.get("columns", ())) + n
    c = data["orbit_coeffs"]
    if c.ndim != 4 or c.shape[2:] != (3, nq) or c.shape[1] != orbit.get("n_theta"):
        raise ScheduleError(f"{path}: orbit_coeffs has shape {c.shape}, expected (sections, "
                            f"{orbit.get('n_theta')}, 3, {nq})")
    for name, key in (("ramp_in_coeffs", "ramp_in_points"),
                      ("ramp_out_coeffs", "ramp_out_points")):
        if data[name].shape != (orbit.get(key), 3, nq):
            raise ScheduleError(f"{path}: {name} has shape {data[name].shape}, expected "
                                f"({orbit.get(key)}, 3, {nq})")
    if data["section_z_m"].shape != (c.shape[0],):
        raise ScheduleError(f"{path}: section_z_m has shape {data['section_z_m'].shape}, "
                            f"expected ({c.shape[0]},)")
    nq_slots = int(meta.get("timing", {}).get("command_slots", 1))
    expected = {"Phi": (n, n), "Gamma0": (n,), "Gamma1": (n,), "C": (n,),
                "K_fb": (n + nq_slots,)}
    for name, shape in expected.items():
        if data[name].shape != shape:
            raise ScheduleError(f"{path}: {name} has shape {data[name].shape}, expected {shape}")
    for name in ORBIT_ARRAY_NAMES:
        if not np.all(np.isfinite(data[name])):
            raise ScheduleError(f"{path}: {name} holds non-finite values")
