"""Load, override, validate and print the configuration.

One TOML format for every command: built-in defaults (the machining scenario), then the
scenario named by `plant_sim.scenario` (`rtctl.config.scenario`), then a `--config FILE`, then
repeated `--set section.key=value` overrides (values parsed as TOML values; a bare word is a
string). Anything unknown, mistyped or out of range raises
`ConfigError`, whose message names the key, the value and what is allowed; the CLI turns it
into exit code 78 (EX_CONFIG).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import json
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import tomli_w

from rtctl.config.checks import (
    SYNC_DESIGN_KEYS,
    check_cross,
    check_wire,
    sync_design_latencies,
)
from rtctl.config.errors import ConfigError
from rtctl.config.scenario import (
    DEFAULT_SCENARIO,
    SCENARIO_KEY,
    located,
    parse_scenario,
    resolve_scenario,
)
from rtctl.config.schema import TABLE1_KEYS, Config

#: Fault kinds the emulator can inject (see plant_sim.faults).
FAULT_KINDS = (
    "sensor_stop", "sensor_stuck", "sensor_garbage", "bad_crc", "counter_jump",
    "sensor_delay", "noise_burst", "amp_heartbeat_loss", "amp_fault", "bus_flood",
    "amp_stuck", "amp_gain", "spindle_step", "encoder_stop",
)
#: Faults whose second number is a value, not a duration: 'spindle_step@t_s:relative' steps the
#: spindle speed by that relative amount at t_s (a cutting-load event; it stays).
VALUE_FAULTS = {"spindle_step": (-0.5, 0.5)}
_FAULT_RE = re.compile(r"^([a-z_]+)@([0-9.eE+-]+)(?::([0-9.eE+-]+))?$")
#: The parameters the emulator can drift while running (plant_sim.drift.<name>_per_s).
DRIFTABLE = ("M0", "a1", "chi_m", "MR")
_DRIFT_KEYS = tuple(f"{k}_per_s" for k in DRIFTABLE)
_DISTURBANCE_KEYS = ("force_N", "start_s")

#: Sections whose content defines the design model and so the schedule.
MODEL_SECTIONS = ("plant", "hysteresis", "actuator", "reference", "design")


def default_config() -> Config:
    """The built-in machining scenario (Table 1, 3000 rpm, 2 lobes, 100 µm)."""
    return Config()


@dataclasses.dataclass(frozen=True)
class _Field:
    name: str
    type_cls: type
    metadata: Any


def _fields(cls: type) -> list[_Field]:
    """The fields of a schema dataclass with their Python types (from the defaults)."""
    out = []
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        out.append(_Field(f.name, type(default), f.metadata))
    return out


def parse_set(item: str) -> tuple[list[str], Any]:
    """Parse one `section.key[.sub]=value` override into (path, value)."""
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected section.key=value")
    key, raw = item.split("=", 1)
    path = [p for p in key.strip().split(".")]
    if len(path) < 2 or not all(path):
        raise ConfigError(f"--set {item!r}: key must be section.key (e.g. loop.rate_hz)")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return path, value


def _merge(base: dict, path: list[str], value: Any) -> None:
    node = base
    for p in path[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise ConfigError(f"{'.'.join(path)}: {p} is a value, not a table")
        node = nxt
    node[path[-1]] = value


def _deep_update(base: dict, new: dict, prefix: str = "") -> None:
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(base.get(k), dict):
            _deep_update(base[k], v, f"{prefix}{k}.")
        else:
            base[k] = v


def load_config(path: str | Path | None = None, sets: list[str] | tuple = ()) -> Config:
    """Defaults ← scenario ← TOML file ← `--set` overrides, validated. Raises ConfigError.

    The scenario is the last `plant_sim.scenario` given (by the overrides, else the file,
    else "default"); its name is recorded in that key of the result.
    """
    file_data = _read_config_file(Path(path)) if path is not None else {}
    overrides = []
    for item in sets:
        keypath, value = parse_set(item)
        _check_unknown(_nest(keypath, value), f"--set {item}")
        overrides.append((keypath, value))
    spec = file_data.get(SCENARIO_KEY[0], {}).get(SCENARIO_KEY[1], DEFAULT_SCENARIO)
    for keypath, value in overrides:
        spec = value if keypath == list(SCENARIO_KEY) else spec
    data, given = _scenario_layer(spec)
    _deep_update(data, file_data)
    given |= _keys(file_data)
    for keypath, value in overrides:
        _merge(data, keypath, value)
        given.add(".".join(keypath))
    _fill_sync_latencies(data, given)
    return config_from_dict(data)


def _keys(data: dict) -> set[str]:
    """The 'section.key' names a layer (scenario, file) gives."""
    return {f"{sec}.{k}" for sec, body in data.items() if isinstance(body, dict) for k in body}


def _fill_sync_latencies(data: dict, given: set[str]) -> None:
    """can.sync = true fixes the design's latencies (`checks.sync_design_latencies`): the
    ones no layer gives are set to them, so that sync mode needs no arithmetic from the user
    (a value given that contradicts them is still refused by `check_sync_design`)."""
    if data.get("can", {}).get("sync") is not True:
        return
    missing = [k for k in SYNC_DESIGN_KEYS if k not in given]
    if not missing:
        return
    probe = copy.deepcopy(data)
    probe["can"]["sync"] = False          # the rest is checked as it will be, this one below
    want = sync_design_latencies(config_from_dict(probe))
    for key in missing:
        sec, name = key.split(".")
        data[sec][name] = want[key]


def _read_config_file(p: Path) -> dict:
    """A `--config` file's TOML as a dict (keys checked against the schema)."""
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"--config {p}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"--config {p}: not a UTF-8 text (TOML) file ({e.reason} at "
                          f"byte {e.start})") from None
    try:
        file_data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"--config {p}: not valid TOML: {e}") from None
    _check_unknown(file_data, str(p))
    return file_data


def _scenario_layer(spec) -> tuple[dict, set[str]]:
    """Defaults with the scenario `spec` applied, validated on its own (so an error names the
    scenario's file and line), its name recorded in plant_sim.scenario; and the keys the
    scenario gives."""
    src = resolve_scenario(spec)
    scen = parse_scenario(src)
    data = config_to_dict(default_config())
    try:
        _check_unknown(scen, "scenario")
        _deep_update(data, scen)
        data[SCENARIO_KEY[0]][SCENARIO_KEY[1]] = src.name
        given = _keys(scen)
        probe = copy.deepcopy(data)
        _fill_sync_latencies(probe, given)
        config_from_dict(probe)
    except ConfigError as e:
        raise located(src, ConfigError(str(e).removeprefix("scenario: "))) from None
    return data, given


def _nest(path: list[str], value: Any) -> dict:
    out: dict = {}
    _merge(out, path, value)
    return out


def _check_unknown(data: dict, where: str) -> None:
    sections = {f.name: f for f in _fields(Config)}
    for sec, body in data.items():
        if sec not in sections:
            raise ConfigError(f"{where}: unknown section [{sec}]; allowed: "
                              f"{', '.join(sections)}")
        if not isinstance(body, dict):
            raise ConfigError(f"{where}: [{sec}] must be a table, got {body!r}")
        keys = {f.name for f in _fields(sections[sec].type_cls)}
        for k in body:
            if k not in keys:
                raise ConfigError(f"{where}: unknown key {sec}.{k}; allowed in [{sec}]: "
                                  f"{', '.join(sorted(keys))}")


def config_from_dict(data: dict) -> Config:
    """Build and validate a Config from a plain nested dict (all sections present)."""
    _check_unknown(data, "configuration")
    sections = {}
    for sf in _fields(Config):
        body = data.get(sf.name, {})
        kwargs = {}
        for f in _fields(sf.type_cls):
            key = f"{sf.name}.{f.name}"
            value = body.get(f.name, getattr(sf.type_cls(), f.name))
            kwargs[f.name] = _validate(key, value, f)
        sections[sf.name] = sf.type_cls(**kwargs)
    cfg = Config(**sections)
    check_wire(cfg)
    check_cross(cfg)
    return cfg


def _validate(key: str, value: Any, f) -> Any:
    meta, want = f.metadata, f.type_cls
    if want is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, want) or (want in (int, float) and isinstance(value, bool)):
        raise ConfigError(f"{key} = {value!r}: expected {want.__name__}"
                          f"{' (' + meta['unit'] + ')' if meta['unit'] else ''}")
    if want is float and not math.isfinite(value):
        raise ConfigError(f"{key} = {value!r}: must be a finite number{_range_text(meta)}")
    if want in (int, float):
        lo, hi = meta["lo"], meta["hi"]
        if (lo is not None and (value < lo or (meta["lo_open"] and value == lo))
                or hi is not None and value > hi):
            raise ConfigError(f"{key} = {value!r}: must be{_range_text(meta)}")
    if meta["choices"] and value not in meta["choices"]:
        raise ConfigError(f"{key} = {value!r}: must be one of {', '.join(meta['choices'])}")
    checker = _SPECIAL.get(key)
    if checker is not None:
        value = checker(key, value)
    return value


def _range_text(meta: dict) -> str:
    """' > 0 N/m, <= 1e9 N/m' for a field's lo/hi (empty when unbounded)."""
    unit = f" {meta['unit']}" if meta["unit"] else ""
    parts = []
    if meta["lo"] is not None:
        parts.append(f"{'>' if meta['lo_open'] else '>='} {meta['lo']}{unit}")
    if meta["hi"] is not None:
        parts.append(f"<= {meta['hi']}{unit}")
    return (" " + " and ".join(parts)) if parts else ""


def _finite_number(key: str, v: Any) -> float:
    """v as a float; ConfigError unless it is a finite int or float (not a bool)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f"{key} = {v!r}: expected a finite number")
    return float(v)


#: Mismatch factors: beyond 0.1 … 10 the truth is another actuator, not a mismatch.
MISMATCH_RANGE = (0.1, 10.0)
#: Drift rates (relative per second): beyond ±1 /s a parameter doubles within a second, and
#: 1e300 /s overflowed the emulator's magnetization to NaN.
DRIFT_RANGE = (-1.0, 1.0)
#: Fault start and duration: their sum in nanoseconds must fit a signed 64-bit integer.
FAULT_TIME_MAX_S = 1e9


def _check_factor_table(allowed: tuple, bounds: tuple[float, float] | None, rule: str):
    def check(key: str, table: dict) -> dict:
        out = {}
        for k, v in table.items():
            if k not in allowed:
                raise ConfigError(f"{key}.{k}: unknown key; allowed: {', '.join(allowed)}")
            v = _finite_number(f"{key}.{k}", v)
            if bounds is not None and not bounds[0] <= v <= bounds[1]:
                raise ConfigError(f"{key}.{k} = {v!r}: {rule}")
            out[k] = v
        return out
    return check


#: Truth parameters that may be zero (damping); every other one must be > 0.
_MAY_BE_ZERO = ("cL", "cD")


def _check_truth_parameters(key: str, table: dict) -> dict:
    out = {}
    for k, v in table.items():
        if k not in TABLE1_KEYS:
            raise ConfigError(f"{key}.{k}: unknown key; allowed: {', '.join(TABLE1_KEYS)}")
        v = _finite_number(f"{key}.{k}", v)
        if v < 0 or (v == 0 and k not in _MAY_BE_ZERO):
            raise ConfigError(f"{key}.{k} = {v!r}: the truth's value must be > 0"
                              + (" (or 0)" if k in _MAY_BE_ZERO else ""))
        out[k] = v
    return out


def parse_fault(spec: str) -> tuple[str, float, float]:
    """Parse 'kind@start_s[:duration_s]' into (kind, start_s, duration_s); inf if open."""
    m = _FAULT_RE.match(spec.strip()) if isinstance(spec, str) else None
    if not m:
        raise ConfigError(f"plant_sim.faults: {spec!r} is malformed; expected "
                          f"'kind@start_s[:duration_s]', e.g. 'sensor_stop@0.2:0.05'")
    kind, start, dur = m.group(1), m.group(2), m.group(3)
    if kind not in FAULT_KINDS:
        raise ConfigError(f"plant_sim.faults: unknown fault kind {kind!r} in {spec!r}; "
                          f"allowed: {', '.join(FAULT_KINDS)}")
    if kind in VALUE_FAULTS:
        return _parse_value_fault(spec, kind, start, dur)
    try:
        start_s = float(start)
        duration_s = float(dur) if dur is not None else float("inf")
    except ValueError:
        raise ConfigError(f"plant_sim.faults: {spec!r}: start and duration must be "
                          f"numbers of seconds") from None
    if not (math.isfinite(start_s) and (dur is None or math.isfinite(duration_s))):
        raise ConfigError(f"plant_sim.faults: {spec!r}: start and duration must be finite "
                          f"(leave the duration out for a fault that never ends)")
    if start_s > FAULT_TIME_MAX_S or (dur is not None and duration_s > FAULT_TIME_MAX_S):
        raise ConfigError(f"plant_sim.faults: {spec!r}: start and duration must be <= "
                          f"{FAULT_TIME_MAX_S:g} s (leave the duration out for a fault that "
                          f"never ends)")
    if start_s < 0 or duration_s <= 0:
        raise ConfigError(f"plant_sim.faults: {spec!r}: start must be >= 0 s and "
                          f"duration > 0 s")
    return kind, start_s, duration_s


def _parse_value_fault(spec: str, kind: str, start: str, value: str | None):
    lo, hi = VALUE_FAULTS[kind]
    try:
        start_s, v = float(start), float(value) if value is not None else float("nan")
    except ValueError:
        start_s, v = float("nan"), float("nan")
    if not (math.isfinite(start_s) and 0 <= start_s <= FAULT_TIME_MAX_S and math.isfinite(v)
            and lo <= v <= hi and v != 0):
        raise ConfigError(f"plant_sim.faults: {spec!r}: expected '{kind}@start_s:relative', "
                          f"start 0 … {FAULT_TIME_MAX_S:g} s and a relative step within "
                          f"{lo:g} … {hi:g}, not 0 (e.g. '{kind}@0.3:0.01' = 1 % faster "
                          f"from 0.3 s)")
    return kind, start_s, v


def _check_faults(key: str, faults: list) -> list:
    for spec in faults:
        parse_fault(spec)
    return list(faults)


def _check_harmonics(key: str, harmonics: list) -> list:
    for h in harmonics:
        ok = (isinstance(h, list) and len(h) == 3
              and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                      and math.isfinite(x) for x in h))
        if not ok or h[0] < 1 or int(h[0]) != h[0]:
            raise ConfigError(f"{key}: {h!r} must be [order >= 1 (integer), relative "
                              f"amplitude, phase_rad] (finite numbers)")
    return [[int(h[0]), float(h[1]), float(h[2])] for h in harmonics]


_SPECIAL = {
    "plant_sim.mismatch": _check_factor_table(
        TABLE1_KEYS, MISMATCH_RANGE, f"a factor must be > 0, within {MISMATCH_RANGE[0]:g} … "
        f"{MISMATCH_RANGE[1]:g}"),
    "plant_sim.drift": _check_factor_table(
        _DRIFT_KEYS, DRIFT_RANGE, f"a drift rate must be within {DRIFT_RANGE[0]:g} … "
        f"{DRIFT_RANGE[1]:g} (relative per second)"),
    "plant_sim.disturbance": _check_factor_table(_DISTURBANCE_KEYS, None, ""),
    "plant_sim.truth_parameters": _check_truth_parameters,
    "plant_sim.faults": _check_faults,
    "reference.harmonics": _check_harmonics,
}


def config_to_dict(cfg: Config) -> dict:
    """The configuration as a plain nested dict (TOML-serializable)."""
    return dataclasses.asdict(cfg)


def config_to_toml(cfg: Config) -> str:
    """The effective configuration as TOML text."""
    return tomli_w.dumps(config_to_dict(cfg))


def section_hash(cfg: Config, sections: tuple[str, ...] = MODEL_SECTIONS,
                 extra: dict | None = None) -> str:
    """SHA-256 (hex) of the canonical JSON of the named sections (and extra values)."""
    data = config_to_dict(cfg)
    body = {s: data[s] for s in sections}
    if extra:
        body["_extra"] = extra
    text = json.dumps(body, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def model_hash(cfg: Config) -> str:
    """Hash of everything that defines the schedule: model sections, rate and hold mode."""
    return section_hash(cfg, MODEL_SECTIONS, {"rate_hz": cfg.loop.rate_hz})
