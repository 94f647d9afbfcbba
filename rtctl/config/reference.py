"""The configuration reference (markdown), rendered from the schema's field metadata.

The README embeds this between the markers below and a test checks that it matches, so the
documentation cannot drift from the code.
"""

from __future__ import annotations

import dataclasses

from rtctl.config.checks import WireBound, wire_bounds
from rtctl.config.schema import Config

BEGIN = "<!-- config-reference:begin -->"
END = "<!-- config-reference:end -->"


def _fmt(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _allowed(key: str, meta: dict, kind: type, wire: dict[str, WireBound]) -> str:
    """The "allowed" column: choices, finiteness and range, protocol bound, further rules."""
    if meta["choices"]:
        return " \\| ".join(meta["choices"])
    lo, hi = meta["lo"], meta["hi"]
    parts = ["finite"] if kind is float else []
    if lo is not None:
        parts.append(f"> {lo:g}" if meta["lo_open"] else f"≥ {lo:g}")
    if hi is not None:
        parts.append(f"≤ {hi:g}")
    b = wire.get(key)
    if b is not None:
        span = f"\\|value\\| ≤ {b.hi_si:g}" if b.symmetric else f"{b.lo_si:g} … {b.hi_si:g}"
        parts.append(f"{span} (DBC {b.source})")
    if meta["allowed"]:
        parts.append(meta["allowed"])
    return ", ".join(parts)


def render_config_reference() -> str:
    """One table per section: key, default, unit, allowed values, meaning."""
    out = [BEGIN, "", "Every number must be finite (no key takes inf or NaN, nor does any number "
           "inside a list or table); the loader refuses anything else with exit code 78."]
    wire = wire_bounds()
    for sec in dataclasses.fields(Config):
        cls = type(sec.default_factory())
        out += ["", f"**[{sec.name}]** — {cls.__doc__.strip()}", "",
                "| key | default | unit | allowed | meaning |", "|---|---|---|---|---|"]
        inst = cls()
        for f in dataclasses.fields(cls):
            m, value = f.metadata, getattr(inst, f.name)
            allowed = _allowed(f"{sec.name}.{f.name}", m, type(value), wire)
            out.append(f"| `{f.name}` | `{_fmt(value)}` | {m['unit']} | {allowed} | "
                       f"{m['doc']} |")
    out += ["", END]
    return "\n".join(out)


if __name__ == "__main__":
    print(render_config_reference())
