"""Scenarios: named TOML layers under the user's configuration (`--scenario NAME|PATH`).

A scenario is a configuration file like any other (same sections, same keys, same checks)
that describes the world a session runs in: sensor noise and latency, model mismatch, drifts,
disturbances, the machine around the rod. The built-in ones are package data in
`rtctl/config/scenarios/<name>.toml`; a user's scenario is a path to a TOML file.

Layering, lowest first (each layer overrides the ones before it):

    built-in defaults  <  scenario  <  --config FILE  <  --set section.key=value

The scenario is chosen by the key `plant_sim.scenario` ("default" unless set): `--scenario
NAME` sets it with the precedence of a `--set`, a `--config` file may set it (the file then
says what it builds on), and a scenario file may not (a scenario does not build on another).
The loader applies the scenario's keys under the file's and the overrides' and records the
scenario's name (a built-in name, or the path as given) in `plant_sim.scenario`, so it is in
`rtctl config show`, every log's stored configuration and every report.

This module resolves a name or path and reads the file; errors name the file, the line and
the reason (`ConfigError`, exit 78), a missing file is `ScenarioNotFound` (exit 66).
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from rtctl.config.errors import ConfigError

#: The configuration key naming the scenario.
SCENARIO_KEY = ("plant_sim", "scenario")
DEFAULT_SCENARIO = "default"
_PACKAGE = "rtctl.config"
_FOLDER = "scenarios"
_NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_-]*$")


class ScenarioNotFound(ConfigError):
    """A scenario file that does not exist or cannot be read (exit 66, EX_NOINPUT)."""

    exit_code = 66


@dataclass(frozen=True)
class ScenarioSource:
    """A resolved scenario: its name (built-in name or the path as given), where it was read
    from (for messages) and its TOML text."""

    name: str
    where: str
    text: str


def builtin_scenarios() -> tuple[str, ...]:
    """Names of the built-in scenarios (the `.toml` files shipped in rtctl/config/scenarios)."""
    folder = resources.files(_PACKAGE).joinpath(_FOLDER)
    return tuple(sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml")))


def is_path(spec: str) -> bool:
    """A scenario given as a file (ends in .toml or holds a path separator), not a name."""
    return spec.endswith(".toml") or "/" in spec or "\\" in spec


def resolve_scenario(spec: str) -> ScenarioSource:
    """The scenario named `spec` (a built-in name) or stored at `spec` (a path).

    Raises ConfigError for an unknown name (listing the built-in ones) and ScenarioNotFound
    for a file that is missing or unreadable.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError(f"plant_sim.scenario = {spec!r}: expected a scenario name "
                          f"({', '.join(builtin_scenarios())}) or a path to a .toml file")
    spec = spec.strip()
    if is_path(spec):
        return _read_file(spec)
    names = builtin_scenarios()
    if spec not in names or not _NAME_RE.match(spec):
        raise ConfigError(f"unknown scenario {spec!r}; built-in scenarios: {', '.join(names)}"
                          f" (a scenario file is given by its path, ending in .toml)")
    res = resources.files(_PACKAGE).joinpath(_FOLDER, f"{spec}.toml")
    return ScenarioSource(spec, f"built-in scenario {spec} ({res})",
                          res.read_text(encoding="utf-8"))


def _read_file(spec: str) -> ScenarioSource:
    p = Path(spec).expanduser()
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioNotFound(f"scenario file {p} does not exist (give a built-in name: "
                               f"{', '.join(builtin_scenarios())}, or a TOML file's path)"
                               ) from None
    except IsADirectoryError:
        raise ScenarioNotFound(f"scenario file {p} is a folder, not a TOML file") from None
    except OSError as e:
        raise ScenarioNotFound(f"scenario file {p}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"scenario file {p}: not a UTF-8 text (TOML) file ({e.reason} at "
                          f"byte {e.start})") from None
    return ScenarioSource(spec, f"scenario file {p}", text)


def parse_scenario(src: ScenarioSource) -> dict:
    """The scenario's TOML as a dict; ConfigError naming the file and line if it is not
    TOML or if it names a scenario itself."""
    try:
        data = tomllib.loads(src.text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{src.where}: not valid TOML: {e}") from None
    if SCENARIO_KEY[1] in data.get(SCENARIO_KEY[0], {}):
        raise located(src, ConfigError(f"{'.'.join(SCENARIO_KEY)}: a scenario cannot build on "
                                       f"another scenario; remove the key (the name is "
                                       f"recorded by the loader)"))
    return data


def located(src: ScenarioSource, err: ConfigError) -> ConfigError:
    """`err` restated with the scenario's file and the line of the key it names (if found)."""
    msg = str(err)
    line = None
    for token in re.findall(r"\[?([A-Za-z_][\w-]*(?:\.[A-Za-z_][\w-]*)*)\]?", msg):
        line = key_line(src.text, token.split("."))
        if line is not None:
            break
    where = f"{src.where}, line {line}" if line is not None else src.where
    return type(err)(f"{where}: {msg}")


def key_line(text: str, path: list[str]) -> int | None:
    """1-based line of the TOML key `path` (or of the deepest table/key on its way) in `text`:
    a `[table]` header sets the prefix, `a.b = ...` keys extend it. None if absent."""
    best, best_depth = None, 0
    prefix: list[str] = []
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        header = re.match(r"^\[\s*([^\[\]]+?)\s*\]$", line)
        if header:
            prefix = [p.strip().strip('"') for p in header.group(1).split(".")]
            full = prefix
        else:
            m = re.match(r"^([A-Za-z0-9_.\"\- ]+?)\s*=", line)
            if not m:
                continue
            full = prefix + [p.strip().strip('"') for p in m.group(1).split(".")]
        depth = _common(full, path)
        if depth > best_depth and depth == min(len(full), len(path)):
            best, best_depth = n, depth
            if depth == len(path):
                return n
    return best if best_depth >= 2 else None


def _common(a: list[str], b: list[str]) -> int:
    n = 0
    for x, y in zip(a, b, strict=False):
        if x != y:
            break
        n += 1
    return n
