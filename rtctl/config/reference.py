"""The configuration reference (markdown), rendered from the schema's field metadata.

The README embeds this between the markers below and a test checks that it matches, so the
documentation cannot drift from the code.
"""

from __future__ import annotations

import dataclasses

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


def _allowed(meta: dict) -> str:
    if meta["choices"]:
        return " \\| ".join(meta["choices"])
    lo, hi = meta["lo"], meta["hi"]
    if lo is None and hi is None:
        return ""
    left = "" if lo is None else (f"> {lo:g}" if meta["lo_open"] else f"≥ {lo:g}")
    right = "" if hi is None else f"≤ {hi:g}"
    return ", ".join(p for p in (left, right) if p)


def render_config_reference() -> str:
    """One table per section: key, default, unit, allowed values, meaning."""
    out = [BEGIN]
    for sec in dataclasses.fields(Config):
        cls = type(sec.default_factory())
        out += ["", f"**[{sec.name}]** — {cls.__doc__.strip()}", "",
                "| key | default | unit | allowed | meaning |", "|---|---|---|---|---|"]
        inst = cls()
        for f in dataclasses.fields(cls):
            m = f.metadata
            out.append(f"| `{f.name}` | `{_fmt(getattr(inst, f.name))}` | {m['unit']} | "
                       f"{_allowed(m)} | {m['doc']} |")
    out += ["", END]
    return "\n".join(out)


if __name__ == "__main__":
    print(render_config_reference())
