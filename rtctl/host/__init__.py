"""Process-level pieces shared by the controller (`rtctl`) and the emulator (`plant-sim`).

Both command lines need the same exit codes, the same command-line helpers and the same
operating-system realtime settings; they live here so that neither side imports the other.
This package imports nothing of rtctl but `rtctl.config` (see docs/architecture.md).
"""
