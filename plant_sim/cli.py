"""`plant-sim` command line (the emulator's commands)."""

from __future__ import annotations

import argparse
import sys


def build_parser() -> argparse.ArgumentParser:
    return argparse.ArgumentParser(prog="plant-sim", description="Emulated amplifier, "
                                   "Terfenol-D transducer and position sensor on CAN.")


def main(argv: list[str] | None = None) -> int:
    build_parser().parse_args(argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
