"""Polar part profiles: the radius deviation against spindle angle, read from a file.

A lathe programs an out-of-round part as a polar table: the radius deviation d(θ) against the
spindle angle θ, optionally in several sections along the part's axis. The tool follows
r = reference.offset_m + e(t)·d(θ, z) above its rest position (e: the ramp envelope, z: the
axial position, feed per revolution × revolutions).

File formats (`reference.profile_file`, a path relative to the current directory):

TOML::

    units = "um"            # radius unit: m (default), mm, um
    angle_units = "deg"     # deg (default) or rad
    [[section]]
    z_m = 0.0               # axial position of the section (m); ascending; default 0
    points = [[0, 0.0], [5, 1.9], [10, 7.5]]     # [angle, radius deviation], one revolution
    [[section]]
    z_m = 0.02
    mean = 50.0                                  # or a Fourier series:
    harmonics = [[2, -50.0, 0.0], [4, 5.0, 0.3]] # d = mean + Σ a cos(n θ + φ), φ in rad

CSV (a header names the columns; `#` starts a comment; rows of one section together)::

    z_m,angle_deg,radius_um
    0,0,0.0
    0,5,1.9

columns: `angle_deg` or `angle_rad`; `radius_m`, `radius_mm` or `radius_um`; optional `z_m`.

Tables are interpolated by a periodic cubic spline (C², exact through the points, any
resolution, no need for equal spacing); the angles cover at most one revolution, strictly
increasing; a point at the angle one revolution after the first must repeat its value (else
the profile is not periodic). Sections are blended along the axis with a smooth step
(3w² − 2w³ of the relative position between two sections: C¹ in z); before the first and after
the last the end section holds.

`check_profile` refuses (ProfileError, a ConfigError: exit 78) an unreadable file, a
non-finite value, a non-periodic table, a file profile whose peak-to-peak exceeds
reference.stroke_m, and one too steep for the amplifier's slew at the top of the speed band;
each message names the file, the line (where there is one) and the reason.

The built-in machining profile (`machining_profile`) is the polar profile
d(θ) = (s/2)(1 − cos(lobes θ)) + Σ a_i (s/2) cos(i·lobes θ + φ_i), the same numbers as
`reference.kind = "machining"`.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from rtctl.config.errors import ConfigError
from rtctl.config.schema import Config, ReferenceConfig

TWO_PI = 2.0 * math.pi
RADIUS_UNITS = {"m": 1.0, "mm": 1e-3, "um": 1e-6}
ANGLE_UNITS = {"deg": math.pi / 180.0, "rad": 1.0}
#: Tolerance of the periodicity check: the value one revolution on may differ from the first
#: by this fraction of the profile's peak-to-peak (plus 1 pm), the rounding of a printed table.
PERIODIC_TOLERANCE = 1e-6
#: Points evaluated per revolution to find a profile's peak-to-peak and steepest slope.
CHECK_POINTS = 4096
#: The steepness check's margin on the tip's field gain: the quasi-static gain with the
#: reversible susceptibility at the field limit, doubled for the irreversible part. A profile
#: faster than that gain times the field slew limit cannot be followed by any schedule.
GAIN_MARGIN = 2.0


class ProfileError(ConfigError):
    """A polar profile file that cannot be used: the message names the file, line, reason."""

    exit_code = 78


@dataclass(frozen=True)
class Section:
    """One axial section: d(θ) from a periodic spline of points or a Fourier series."""
    z_m: float
    angles_rad: tuple = ()             # table points (one revolution)
    radii_m: tuple = ()
    mean_m: float = 0.0                # Fourier form
    harmonics: tuple = ()              # ((order, amplitude_m, phase_rad), ...)

    def spline(self) -> CubicSpline | None:
        if not self.angles_rad:
            return None
        a = np.asarray(self.angles_rad, dtype=float)
        d = np.asarray(self.radii_m, dtype=float)
        return CubicSpline(np.append(a, a[0] + TWO_PI), np.append(d, d[0]),
                           bc_type="periodic")

    def radius_m(self, theta_rad: np.ndarray, nu: int = 0) -> np.ndarray:
        """d(θ) (nu = 0) or its nu-th derivative in θ (m/rad^nu), any θ (periodic)."""
        th = np.asarray(theta_rad, dtype=float)
        sp = self.spline()
        if sp is not None:
            a0 = self.angles_rad[0]
            return sp(a0 + np.mod(th - a0, TWO_PI), nu)
        out = np.full(th.shape, self.mean_m if nu == 0 else 0.0)
        for n, amp, ph in self.harmonics:
            arg = n * th + ph
            out = out + amp * n ** nu * {0: np.cos, 1: lambda x: -np.sin(x),
                                         2: lambda x: -np.cos(x)}[nu](arg)
        return out


@dataclass(frozen=True)
class PolarProfile:
    """The part: sections along the axis, blended by a smooth step (module docstring)."""
    sections: tuple
    source: str

    @property
    def z_m(self) -> np.ndarray:
        return np.array([s.z_m for s in self.sections])

    def blend(self, z_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(i, w): the profile at z is (1 − w)·section i + w·section i+1 (w = 0 past the ends;
        i+1 is clipped to the last section)."""
        z = np.asarray(z_m, dtype=float)
        zs = self.z_m
        n = len(self.sections)
        if n == 1:
            return np.zeros(z.shape, dtype=int), np.zeros(z.shape)
        i = np.clip(np.searchsorted(zs, z, side="right") - 1, 0, n - 2)
        span = zs[i + 1] - zs[i]
        s = np.clip((z - zs[i]) / span, 0.0, 1.0)
        return i, s * s * (3.0 - 2.0 * s)

    def radius_m(self, theta_rad: np.ndarray, z_m: np.ndarray | float = 0.0,
                 nu: int = 0) -> np.ndarray:
        """d(θ, z) (m) or its nu-th θ-derivative; θ in rad (any), z in m."""
        th = np.asarray(theta_rad, dtype=float)
        z = np.broadcast_to(np.asarray(z_m, dtype=float), th.shape)
        if len(self.sections) == 1:
            return self.sections[0].radius_m(th, nu)
        i, w = self.blend(z)
        out = np.zeros(th.shape)
        for k in np.unique(i):
            sel = i == k
            a = self.sections[k].radius_m(th[sel], nu)
            b = self.sections[k + 1].radius_m(th[sel], nu)
            out[sel] = a + w[sel] * (b - a)
        return out

    def content_hash(self) -> str:
        """SHA-256 of the profile's numbers (what a schedule designed from it depends on)."""
        data = [[s.z_m, list(s.angles_rad), list(s.radii_m), s.mean_m,
                 [list(h) for h in s.harmonics]] for s in self.sections]
        return hashlib.sha256(json.dumps(data).encode()).hexdigest()


def machining_profile(ref: ReferenceConfig) -> PolarProfile:
    """The built-in machining part as a polar profile (same numbers as kind = machining)."""
    half = 0.5 * ref.stroke_m
    harm = [(int(ref.lobes), -half, 0.0)]
    harm += [(int(order) * int(ref.lobes), float(rel) * half, float(phase))
             for order, rel, phase in ref.harmonics]
    return PolarProfile((Section(0.0, mean_m=half, harmonics=tuple(harm)),),
                        f"built-in machining profile ({ref.lobes} lobes)")


# ---------------------------------------------------------------------------------- reading

def _err(path: Path, line: int | None, reason: str) -> ProfileError:
    where = f"{path}:{line}" if line else f"{path}"
    return ProfileError(f"reference.profile_file {where}: {reason}")


def read_profile(path: str | Path) -> tuple[PolarProfile, dict]:
    """Read a TOML or CSV profile: (profile, lines) where lines maps (section, point) to the
    file's line number (for messages). Raises ProfileError."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise _err(path, None, "no such file; give the polar profile's path (relative to the "
                   "current directory)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise _err(path, None, f"unreadable ({e}); give a UTF-8 TOML or CSV file") from None
    if path.suffix.lower() == ".toml":
        return _read_toml(path, text)
    if path.suffix.lower() == ".csv":
        return _read_csv(path, text)
    raise _err(path, None, "unknown format: name the file *.toml or *.csv")


def _number(path: Path, line: int | None, what: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _err(path, line, f"{what} = {value!r} is not a number")
    v = float(value)
    if not math.isfinite(v):
        raise _err(path, line, f"{what} = {value!r} is not finite")
    return v


_PAIR_RE = re.compile(r"\[\s*([^\[\],]+?)\s*,\s*([^\[\],]+?)\s*\]")


def _toml_point_lines(text: str) -> dict:
    """(section, point) → line: the [angle, radius] pairs of each [[section]]'s `points`."""
    out, sec, k, inside = {}, -1, 0, False
    for no, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0]
        if line.strip().startswith("[[section]]"):
            sec, k, inside = sec + 1, 0, False
            continue
        if re.match(r"\s*points\s*=", line):
            inside = True
            line = line.split("=", 1)[1]
        elif inside and re.match(r"\s*[A-Za-z_]+\s*=", line):
            inside = False
        if inside:
            for _ in _PAIR_RE.finditer(line):
                out[(max(sec, 0), k)] = no
                k += 1
    return out


def _read_toml(path: Path, text: str) -> tuple[PolarProfile, dict]:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        raise _err(path, int(m.group(1)) if m else None, f"not valid TOML ({e})") from None
    unit = _unit(path, None, data.get("units", "m"), RADIUS_UNITS, "units")
    aunit = _unit(path, None, data.get("angle_units", "deg"), ANGLE_UNITS, "angle_units")
    lines = _toml_point_lines(text)
    secs = data.get("section")
    if not isinstance(secs, list) or not secs:
        raise _err(path, None, "no [[section]]: give at least one section with `points` or "
                   "`mean` and `harmonics`")
    unknown = set(data) - {"units", "angle_units", "section"}
    if unknown:
        raise _err(path, None, f"unknown keys {', '.join(sorted(unknown))} (allowed: units, "
                   f"angle_units, section)")
    sections = []
    for i, s in enumerate(secs):
        bad = set(s) - {"z_m", "points", "mean", "harmonics"}
        if bad:
            raise _err(path, None, f"section {i + 1}: unknown keys {', '.join(sorted(bad))} "
                       f"(allowed: z_m, points, mean, harmonics)")
        z = _number(path, None, f"section {i + 1} z_m", s.get("z_m", 0.0))
        if "points" in s:
            if "harmonics" in s or "mean" in s:
                raise _err(path, None, f"section {i + 1}: give either points or mean and "
                           f"harmonics, not both")
            pts = s["points"]
            if not isinstance(pts, list):
                raise _err(path, None, f"section {i + 1}: points must be a list of "
                           f"[angle, radius] pairs")
            rows = []
            for k, p in enumerate(pts):
                ln = lines.get((i, k))
                if not isinstance(p, list) or len(p) != 2:
                    raise _err(path, ln, f"section {i + 1} point {k + 1}: {p!r} is not an "
                               f"[angle, radius] pair")
                rows.append((ln, _number(path, ln, "angle", p[0]) * aunit,
                             _number(path, ln, "radius", p[1]) * unit))
            sections.append(_table_section(path, i, z, rows))
        else:
            harm = []
            for k, h in enumerate(s.get("harmonics", [])):
                if not isinstance(h, list) or len(h) != 3:
                    raise _err(path, None, f"section {i + 1} harmonic {k + 1}: {h!r} is not "
                               f"[order, amplitude, phase_rad]")
                n = _number(path, None, "harmonic order", h[0])
                if n != int(n) or n < 1:
                    raise _err(path, None, f"section {i + 1} harmonic {k + 1}: order {h[0]!r}"
                               f" must be a whole number ≥ 1 (per revolution: periodic)")
                harm.append((int(n), _number(path, None, "amplitude", h[1]) * unit,
                             _number(path, None, "phase", h[2])))
            mean = _number(path, None, f"section {i + 1} mean", s.get("mean", 0.0)) * unit
            sections.append(Section(z, mean_m=mean, harmonics=tuple(harm)))
    return _assemble(path, sections, [None] * len(sections)), lines


def _unit(path, line, name, table, key) -> float:
    if name not in table:
        raise _err(path, line, f"{key} = {name!r}: use one of {', '.join(table)}")
    return table[name]


def _read_csv(path: Path, text: str) -> tuple[PolarProfile, dict]:
    rows = [(no, r) for no, r in enumerate(csv.reader(io.StringIO(text)), start=1)
            if r and r[0].strip() and not r[0].strip().startswith("#")]
    if not rows:
        raise _err(path, None, "empty: give a header (e.g. z_m,angle_deg,radius_um) and rows")
    hno, header = rows[0]
    names = [h.strip() for h in header]
    ang = [n for n in names if n in ("angle_deg", "angle_rad")]
    rad = [n for n in names if n in ("radius_m", "radius_mm", "radius_um")]
    if len(ang) != 1 or len(rad) != 1 or set(names) - {*ang, *rad, "z_m"}:
        raise _err(path, hno, f"header {','.join(names)}: name one angle column (angle_deg or "
                   f"angle_rad), one radius column (radius_m, radius_mm or radius_um) and "
                   f"optionally z_m")
    ia, ir = names.index(ang[0]), names.index(rad[0])
    iz = names.index("z_m") if "z_m" in names else None
    aunit = ANGLE_UNITS[ang[0].split("_")[1]]
    unit = RADIUS_UNITS[rad[0].split("_")[1]]
    groups: list[tuple[float, list, int]] = []
    for no, r in rows[1:]:
        if len(r) != len(names):
            raise _err(path, no, f"{len(r)} values, the header names {len(names)}")
        vals = []
        for v, what in zip(r, names, strict=True):
            try:
                x = float(v)
            except ValueError:
                raise _err(path, no, f"{what} = {v.strip()!r} is not a number") from None
            if not math.isfinite(x):
                raise _err(path, no, f"{what} = {v.strip()!r} is not finite")
            vals.append(x)
        z = vals[iz] if iz is not None else 0.0
        if not groups or groups[-1][0] != z:
            if any(g[0] == z for g in groups):
                raise _err(path, no, f"z_m = {z!r} again after another section: keep each "
                           f"section's rows together")
            groups.append((z, [], no))
        groups[-1][1].append((no, vals[ia] * aunit, vals[ir] * unit))
    if not groups:
        raise _err(path, hno, "no data rows after the header")
    sections = [_table_section(path, i, z, pts) for i, (z, pts, _) in enumerate(groups)]
    lines = {(i, k): p[0] for i, (_, pts, _) in enumerate(groups) for k, p in enumerate(pts)}
    return _assemble(path, sections, [g[2] for g in groups]), lines


def _table_section(path: Path, i: int, z: float, rows: list) -> Section:
    """A spline section from [(line, angle_rad, radius_m)], checked (module docstring)."""
    if len(rows) < 4:
        raise _err(path, rows[0][0] if rows else None, f"section {i + 1} has {len(rows)} "
                   f"points: a periodic spline needs at least 4 per revolution")
    for (ln0, a0, _), (ln1, a1, _) in zip(rows[:-1], rows[1:], strict=True):
        if not a1 > a0:
            raise _err(path, ln1, f"section {i + 1}: angle {a1:.9g} rad does not increase "
                       f"(previous {a0:.9g} rad, line {ln0}): give the angles in increasing "
                       f"order over one revolution")
    ln_first, a_first, d_first = rows[0]
    ln_last, a_last, d_last = rows[-1]
    span = a_last - a_first
    ptp = max(r[2] for r in rows) - min(r[2] for r in rows)
    if span > TWO_PI * (1 + 1e-12):
        raise _err(path, ln_last, f"section {i + 1}: the angles span {math.degrees(span):.6g}°,"
                   f" more than one revolution: a polar profile covers one revolution")
    if abs(span - TWO_PI) <= 1e-9 * TWO_PI:
        if abs(d_last - d_first) > PERIODIC_TOLERANCE * ptp + 1e-12:
            raise _err(path, ln_last, f"section {i + 1} is not periodic: the value one "
                       f"revolution on ({d_last:.9g} m) differs from the first ({d_first:.9g} "
                       f"m, line {ln_first}); a part repeats after one revolution")
        rows = rows[:-1]
    return Section(z, angles_rad=tuple(r[1] for r in rows), radii_m=tuple(r[2] for r in rows))


def _assemble(path: Path, sections: list, lines: list) -> PolarProfile:
    for k in range(1, len(sections)):
        if not sections[k].z_m > sections[k - 1].z_m:
            raise _err(path, lines[k], f"section {k + 1}: z_m = {sections[k].z_m!r} does not "
                       f"increase (previous {sections[k - 1].z_m!r}): give the sections in "
                       f"increasing axial order")
    return PolarProfile(tuple(sections), str(path))


# ---------------------------------------------------------------------------------- checks

def profile_of(ref: ReferenceConfig) -> PolarProfile:
    """The part of a machining or polar reference (a polar file is read, not checked)."""
    if ref.kind == "machining":
        return machining_profile(ref)
    if ref.kind != "polar":
        raise ValueError(f"reference.kind = {ref.kind!r} has no polar profile")
    if not ref.profile_file:
        raise ProfileError("reference.profile_file is empty: reference.kind = \"polar\" needs "
                           "a TOML or CSV file of radius deviation against angle")
    return read_profile(ref.profile_file)[0]


def tip_speed_limit_m_per_s(cfg: Config) -> float:
    """An upper bound on the tip speed any schedule reaches (m/s): the field slew limit times
    GAIN_MARGIN × the quasi-static tip gain 2 A a1 M χ_m / (Y A / L + kL) at the field limit
    (M = M0 + χ_m H_max + M_R)."""
    p, a, h = cfg.plant, cfg.actuator, cfg.hysteresis
    H_max = a.current_limit_A * a.turns_per_m
    M = a.M0 + h.chi_m * H_max + h.MR
    gain = 2.0 * p.A * a.a1 * M * h.chi_m / (p.YM * p.A / p.L + p.kL)
    return GAIN_MARGIN * gain * a.slew_limit_A_per_s * a.turns_per_m


def check_profile(cfg: Config) -> PolarProfile:
    """Read and check the configured polar profile (the machining built-in for kind =
    machining); raises ProfileError (exit 78) naming the file, line and reason. Call before
    any design."""
    ref = cfg.reference
    lines: dict = {}
    if ref.kind == "polar" and ref.profile_file:
        prof, lines = read_profile(ref.profile_file)
    else:
        prof = profile_of(ref)
    th = np.linspace(0.0, TWO_PI, CHECK_POINTS, endpoint=False)
    omega = TWO_PI * ref.rpm / 60.0 * (1.0 + ref.rpm_band)
    v_lim = tip_speed_limit_m_per_s(cfg)
    for i, s in enumerate(prof.sections):
        d = s.radius_m(th)
        where = _worst_line(s, lines, i, th[int(np.argmax(np.abs(s.radius_m(th, 1))))])
        if not np.all(np.isfinite(d)):
            raise _err(Path(prof.source), where, f"section {i + 1} is not finite")
        ptp = float(np.max(d) - np.min(d))
        if ref.kind == "polar" and ptp > ref.stroke_m * (1.0 + 1e-9):
            w = _worst_line(s, lines, i, th[int(np.argmax(d))])
            raise _err(Path(prof.source), w, f"section {i + 1} spans {ptp * 1e6:.6g} µm peak "
                       f"to peak, more than reference.stroke_m = {ref.stroke_m * 1e6:.6g} µm: "
                       f"scale the profile or raise the stroke")
        v = float(np.max(np.abs(s.radius_m(th, 1)))) * omega
        if v > v_lim:
            raise _err(Path(prof.source), where, f"section {i + 1} is too steep: the tip must "
                       f"move at {v:.4g} m/s at {ref.rpm * (1 + ref.rpm_band):.6g} rpm (the top "
                       f"of reference.rpm_band), above the {v_lim:.4g} m/s that the amplifier's "
                       f"slew limit (actuator.slew_limit_A_per_s = "
                       f"{cfg.actuator.slew_limit_A_per_s:g}) can give; smooth the profile or "
                       f"lower reference.rpm")
    return prof


def _worst_line(s: Section, lines: dict, i: int, theta: float) -> int | None:
    """The file line of the table point nearest θ (None for a Fourier section)."""
    if not s.angles_rad:
        return None
    a = np.asarray(s.angles_rad)
    k = int(np.argmin(np.abs(np.angle(np.exp(1j * (a - theta))))))
    return lines.get((i, k))
