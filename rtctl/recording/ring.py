"""Single-producer single-consumer ring of fixed-size records in shared memory.

Layout of the block (all integers little-endian int64 in a 256-byte header, then the slots)::

    byte   0  magic, layout version, capacity [records], itemsize [bytes], dtype crc32
    byte  64  write_idx   (producer-owned, monotonic: records ever stored)
    byte  72  dropped     (producer-owned, monotonic: records discarded because full)
    byte 128  read_idx    (consumer-owned, monotonic: records ever popped)
    byte 256  capacity x itemsize bytes of records, slot = index & (capacity - 1)

The producer and consumer indices live on separate 64-byte cache lines. Indices never wrap
(2**63 records at 5 kHz is ~58 million years), so ``write_idx - read_idx`` is the fill.

Memory ordering. The producer writes the slot, then stores ``write_idx``; the consumer loads
``write_idx``, copies the slots, then stores ``read_idx``. Each index is one aligned 8-byte
store/load (atomic on x86-64 and aarch64). On x86-64 (TSO) stores become visible in program
order, so a consumer that sees the new ``write_idx`` sees the slot. CPython issues no memory
barrier, so on weakly ordered CPUs (aarch64) this relies on the hundreds of interpreter
instructions between the two stores; targets other than x86-64 should check ``cycle`` numbers
(the reader's gap report does) rather than trust this.

Prefaulting. A new block is a hole in tmpfs: the first write to each 4 KiB page allocates it
inside a page fault (~3 µs on these VMs), one fault every ~24 cycle records for the whole
first lap of the ring. The owner writes every slot once at creation, and the owner is the
producer (the loop's process starts its recorder), so no cycle pays for it.

The producer never blocks and never waits on the consumer: when the ring is full ``push``
increments ``dropped`` and discards the record (the oldest data, already in the ring, wins).
"""

from __future__ import annotations

import zlib

import numpy as np

from rtctl.recording.shm import attach_block, close_block, create_block, unlink_block

_MAGIC = 0x52_54_43_52_49_4E_47_31  # "RTCRING1"
_VERSION = 1
_HEADER_BYTES = 256
_I_MAGIC, _I_VERSION, _I_CAPACITY, _I_ITEMSIZE, _I_DTYPE_CRC = 0, 1, 2, 3, 4
_I_WRITE, _I_DROPPED = 8, 9
_I_READ = 16


def dtype_crc(dtype: np.dtype) -> int:
    """Fingerprint of a structured dtype's layout (names, types, offsets) for attach checks."""
    return zlib.crc32(repr(np.dtype(dtype).descr).encode()) & 0x7FFF_FFFF


class Ring:
    """SPSC ring of ``dtype`` records; build with ``Ring.create`` (owner) or ``Ring.attach``.

    Exactly one process pushes and exactly one process pops. The owner (creator) calls
    ``unlink`` once everyone is done; every side calls ``close`` on its own mapping.
    """

    def __init__(self, shm, dtype: np.dtype, capacity: int, owner: bool) -> None:
        """Wrap an existing block; use ``create``/``attach`` instead of calling this."""
        self._shm = shm
        self._owner = owner
        self.dtype = np.dtype(dtype)
        self.capacity = capacity
        self._mask = capacity - 1
        self._hdr = shm.buf[:_HEADER_BYTES].cast("q")
        # One-slot views of the three indices: `push` indexes them at [0] (a constant), as
        # cheap as the literal header offsets it used, with the offsets named once above.
        self._write_idx = self._hdr[_I_WRITE:_I_WRITE + 1]
        self._dropped_idx = self._hdr[_I_DROPPED:_I_DROPPED + 1]
        self._read_idx = self._hdr[_I_READ:_I_READ + 1]
        self._data = np.ndarray((capacity,), dtype=self.dtype, buffer=shm.buf, offset=_HEADER_BYTES)

    @classmethod
    def create(cls, capacity: int, dtype: np.dtype, tag: str = "ring") -> Ring:
        """Create a new ring of ``capacity`` records (a power of two) and own it."""
        if capacity < 2 or capacity & (capacity - 1):
            raise ValueError(f"ring capacity must be a power of two >= 2, got {capacity}")
        dtype = np.dtype(dtype)
        shm = create_block(_HEADER_BYTES + capacity * dtype.itemsize, tag)
        hdr = shm.buf[:_HEADER_BYTES].cast("q")
        hdr[_I_VERSION] = _VERSION
        hdr[_I_CAPACITY] = capacity
        hdr[_I_ITEMSIZE] = dtype.itemsize
        hdr[_I_DTYPE_CRC] = dtype_crc(dtype)
        hdr[_I_MAGIC] = _MAGIC  # last: marks the header complete
        hdr.release()
        ring = cls(shm, dtype, capacity, owner=True)
        ring._data.view(np.uint8)[:] = 0     # prefault (see the module docstring)
        return ring

    @classmethod
    def attach(cls, name: str, dtype: np.dtype) -> Ring:
        """Attach to a ring created elsewhere; checks magic, version and dtype layout."""
        dtype = np.dtype(dtype)
        shm = attach_block(name)
        hdr = shm.buf[:_HEADER_BYTES].cast("q")
        magic, version, capacity = hdr[_I_MAGIC], hdr[_I_VERSION], hdr[_I_CAPACITY]
        itemsize, crc = hdr[_I_ITEMSIZE], hdr[_I_DTYPE_CRC]
        hdr.release()
        problem = ""
        if magic != _MAGIC or version != _VERSION:
            problem = "not an rtctl ring (bad magic/version)"
        elif itemsize != dtype.itemsize or crc != dtype_crc(dtype):
            problem = f"record layout differs (itemsize {itemsize} vs {dtype.itemsize})"
        if problem:
            close_block(shm)
            raise ValueError(f"shared memory {name}: {problem}")
        return cls(shm, dtype, capacity, owner=False)

    @property
    def name(self) -> str:
        """System-wide name to pass to ``Ring.attach`` in another process."""
        return self._shm.name

    def push(self, record) -> bool:
        """Copy one record (``np.void`` or 1-element array of ``dtype``) into the ring.

        O(1), never blocks, allocates nothing beyond numpy's scalar temporaries. Returns
        False (and counts it in ``dropped``) when the ring is full. Producer side only.
        """
        write = self._write_idx
        w = write[0]
        if w - self._read_idx[0] >= self.capacity:
            self._dropped_idx[0] += 1
            return False
        self._data[w & self._mask] = record
        write[0] = w + 1  # publish after the slot is written (see module doc)
        return True

    def pop_batch(self, max_n: int) -> np.ndarray:
        """Remove and return up to ``max_n`` of the oldest records (a copy). Consumer only."""
        hdr = self._hdr
        r = hdr[_I_READ]
        n = min(hdr[_I_WRITE] - r, max_n)
        if n <= 0:
            return np.empty(0, dtype=self.dtype)
        start = r & self._mask
        first = min(n, self.capacity - start)
        out = np.empty(n, dtype=self.dtype)
        out[:first] = self._data[start : start + first]
        if n > first:
            out[first:] = self._data[: n - first]
        hdr[_I_READ] = r + n  # release the slots only after copying them
        return out

    def fill(self) -> int:
        """Records pushed but not yet popped."""
        return self._hdr[_I_WRITE] - self._hdr[_I_READ]

    @property
    def written(self) -> int:
        """Records ever stored (the write index)."""
        return self._hdr[_I_WRITE]

    @property
    def read(self) -> int:
        """Records ever popped (the read index)."""
        return self._hdr[_I_READ]

    @property
    def dropped(self) -> int:
        """Records discarded by ``push`` because the ring was full."""
        return self._hdr[_I_DROPPED]

    def close(self) -> None:
        """Release this process's mapping (idempotent). The ring is unusable afterwards."""
        if self._hdr is None:
            return
        for view in (self._write_idx, self._dropped_idx, self._read_idx, self._hdr):
            view.release()
        self._hdr = None
        self._data = None
        close_block(self._shm)

    def unlink(self) -> None:
        """Remove the block from the system; owner only, call after ``close`` everywhere."""
        if not self._owner:
            raise RuntimeError(f"ring {self.name}: only the creating process may unlink")
        unlink_block(self._shm)

    def __enter__(self) -> Ring:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
        if self._owner:
            self.unlink()
