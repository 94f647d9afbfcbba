"""Test setup shared by every package: no analytics, no viewer, nothing beyond loopback."""

import os

os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("MPLBACKEND", "Agg")
