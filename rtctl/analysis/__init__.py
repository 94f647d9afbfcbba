"""Offline analysis of recorded sessions: metrics and the session figure, from the logs alone.

Shared by `rtctl sim` (its report) and the log tools (`rtctl inspect`, `compare`, `replay`);
it imports only numpy, matplotlib, the configuration, the reference profile and the
recording formats, so that reading a log loads neither the emulator nor the runtime.
"""
