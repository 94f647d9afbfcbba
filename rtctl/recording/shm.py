"""Small helpers around ``multiprocessing.shared_memory`` with explicit ownership.

Ownership rule used by the whole recording package: the process that *creates* a block
owns it and is the only one that calls ``unlink``; every process (owner included) calls
``close`` on its own mapping when done.

Python < 3.13 registers every mapping (also attached ones) with the resource tracker. That
is harmless when the attaching process was started by ``multiprocessing`` from the owner
(spawn/forkserver children share the owner's tracker, and registration is a set), which is
how the recorder process attaches. An unrelated process attaching on Python < 3.13 would
make its own tracker unlink the block at its exit, so do not do that.
"""

from __future__ import annotations

import secrets
import sys
from multiprocessing import shared_memory

#: Prefix of every block this package creates (find leftovers with ``ls /dev/shm/rtctl_*``).
SHM_PREFIX = "rtctl_"


def create_block(size_bytes: int, tag: str) -> shared_memory.SharedMemory:
    """Create a new shared-memory block named ``rtctl_<tag>_<random>``.

    POSIX shared memory is sized with ``ftruncate``, so a new block reads as zeros.
    """
    name = f"{SHM_PREFIX}{tag}_{secrets.token_hex(6)}"
    return shared_memory.SharedMemory(name=name, create=True, size=size_bytes)


def attach_block(name: str) -> shared_memory.SharedMemory:
    """Attach to an existing block by name (not tracked for unlinking where Python allows)."""
    if sys.version_info >= (3, 13):
        return shared_memory.SharedMemory(name=name, create=False, track=False)
    return shared_memory.SharedMemory(name=name, create=False)


def close_block(shm: shared_memory.SharedMemory) -> None:
    """Close this process's mapping; tolerant of a second call."""
    try:
        shm.close()
    except BufferError as exc:  # a numpy view over the block is still alive somewhere
        raise RuntimeError(f"shared memory {shm.name}: views still exported; drop them") from exc


def unlink_block(shm: shared_memory.SharedMemory) -> None:
    """Remove the block's name from the system (owner only); tolerant of a second call."""
    try:
        shm.unlink()
    except FileNotFoundError:
        pass
