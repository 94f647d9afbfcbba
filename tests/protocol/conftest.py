"""Fixtures: freshly loaded protocols (classic and FD) at the default IDs."""

from __future__ import annotations

import pytest

from rtctl.protocol import Protocol, load_protocol


@pytest.fixture
def protocol() -> Protocol:
    return load_protocol()


@pytest.fixture
def protocol_fd() -> Protocol:
    return load_protocol(fd=True)
