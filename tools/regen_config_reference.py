"""Rewrite the README's configuration reference from the schema (between its markers).

Usage: python tools/regen_config_reference.py   (run after changing rtctl/config/schema.py)
"""

from pathlib import Path

from rtctl.config.reference import BEGIN, END, render_config_reference

README = Path(__file__).resolve().parents[1] / "README.md"


def main() -> None:
    text = README.read_text()
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    body = render_config_reference()
    if body.startswith(BEGIN):
        new = head + body + tail
    else:
        new = head + BEGIN + "\n" + body + END + tail
    README.write_text(new)


if __name__ == "__main__":
    main()
