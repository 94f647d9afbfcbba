"""Regenerate the generated section of docs/protocol.md from the packaged DBC.

    python -m rtctl.protocol.gendoc docs/protocol.md   # rewrite in place
    python -m rtctl.protocol.gendoc                    # print the section
"""

from __future__ import annotations

import sys
from pathlib import Path

from rtctl.protocol.markdown import render_protocol_markdown, replace_generated
from rtctl.protocol.spec import load_dbc


def main(argv: list[str] | None = None) -> int:
    """Rewrite the generated section of the document named in `argv` (or print it)."""
    args = sys.argv[1:] if argv is None else argv
    generated = render_protocol_markdown(load_dbc())
    if not args:
        print(generated)
        return 0
    path = Path(args[0])
    text = path.read_text(encoding="utf-8")
    path.write_text(replace_generated(text, generated), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
