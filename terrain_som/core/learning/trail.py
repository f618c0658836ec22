"""Durable, append-only store of the training trail (stamped descriptors).

Records are CRC-checked and fsync'ed before they are acknowledged; a torn or damaged tail
is repaired at open, keeping every acknowledged record.  Stamps [s], descriptors in the
profile's units.  docs/design/learner.md (trail).
"""

from __future__ import annotations

import fcntl
import logging
import os
import struct
import threading
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terrain_som.core.atomic import fsync_dir, unique_backup_path, write_atomic
from terrain_som.core.descriptor import DIM, PROFILES

logger = logging.getLogger(__name__)

MAGIC = b'TSOMTRAL'
FORMAT_VERSION = 1
_HEADER = struct.Struct('<8sHHII8s')  # 28 bytes, followed by the CRC32 (u32)
HEADER_SIZE = _HEADER.size + 4


def record_dtype(dim: int = DIM) -> np.dtype:
    """Layout of one record holding a ``dim``-dimensional descriptor."""
    return np.dtype([('stamp', '<f8'), ('d', '<f8', (int(dim),)), ('seq', '<u8'), ('crc', '<u4')])


#: Record of the paper's 8-D descriptors (84 bytes); other profiles' records differ in dim.
RECORD_DTYPE = record_dtype(DIM)
RECORD_SIZE = RECORD_DTYPE.itemsize  # 84 bytes


def _named(dim: int) -> str:
    """'8 values (descriptor 'paper')': a descriptor dimension and the profile that has it."""
    names = [n for n, p in PROFILES.items() if p.dim == dim]
    return f'{dim} values' + (f" (descriptor '{names[0]}')" if names else '')


class TrailError(RuntimeError):
    """The trail file cannot be used (not a trail, other version, locked, I/O error)."""


@dataclass(frozen=True)
class TrailRecovery:
    """What was dropped when a damaged trail file was opened.

    ``offset`` [bytes] is where the damage starts (the file was truncated there),
    ``records_kept`` the valid records before it, ``records_dropped`` the number of
    (whole or partial) record slots after it, ``bytes_dropped`` their size and
    ``backup`` the file holding a copy of the dropped bytes.
    """

    offset: int
    records_kept: int
    records_dropped: int
    bytes_dropped: int
    reason: str
    backup: Path


def _header_bytes(dim: int = DIM) -> bytes:
    head = _HEADER.pack(
        MAGIC, FORMAT_VERSION, HEADER_SIZE, record_dtype(dim).itemsize, int(dim), bytes(8)
    )
    return head + struct.pack('<I', zlib.crc32(head))


def encode_records(stamps: np.ndarray, X: np.ndarray, first_seq: int) -> bytes:
    """Encode n records (stamps [s], descriptors (n, dim)) with sequence numbers and CRCs."""
    n = len(stamps)
    dt = record_dtype(np.asarray(X).reshape(n, -1).shape[1] if n else DIM)
    size, span = dt.itemsize, dt.itemsize - 4
    rec = np.zeros(n, dtype=dt)
    rec['stamp'] = stamps
    rec['d'] = X
    rec['seq'] = np.arange(first_seq, first_seq + n, dtype=np.uint64)
    raw = bytearray(rec.tobytes())
    for i in range(n):
        start = i * size
        crc = zlib.crc32(raw[start : start + span])
        raw[start + span : start + size] = struct.pack('<I', crc)
    return bytes(raw)


def _first_invalid(body: bytes, dim: int = DIM) -> tuple[int, str]:
    """Index of the first damaged record in ``body`` (whole records) and why; n if none."""
    dt = record_dtype(dim)
    size, span = dt.itemsize, dt.itemsize - 4
    n = len(body) // size
    rec = np.frombuffer(body, dtype=dt, count=n)
    seq = rec['seq']
    crc = rec['crc']
    view = memoryview(body)
    for i in range(n):
        start = i * size
        if zlib.crc32(view[start : start + span]) != int(crc[i]):
            return i, f'CRC mismatch in record {i}'
        if int(seq[i]) != i:
            return i, f'record {i} carries sequence number {int(seq[i])}'
    return n, ''


class TrailStore:
    """Append-only, fsync'ed, CRC-checked file of stamped training descriptors.

    ``TrailStore(path)`` opens (or atomically creates) the file, validates the header,
    recovers from a torn or corrupted tail (see the module docstring) and keeps all
    records in memory for fast snapshots.  Thread-safe; one process at a time.
    """

    def __init__(self, path: str | os.PathLike, dim: int = DIM) -> None:
        self.path = Path(path)
        #: Descriptor dimensions of the records (8: the paper's profile).
        self.dim = int(dim)
        self._rdtype = record_dtype(self.dim)
        self._rsize = self._rdtype.itemsize
        self.recovered: TrailRecovery | None = None
        self._lock = threading.Lock()
        self._fd: int | None = None
        if not self.path.exists():
            self._create()
        try:
            fd = os.open(self.path, os.O_RDWR)
        except OSError as exc:
            raise TrailError(f'cannot open trail file {self.path}: {exc}') from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            os.close(fd)
            raise TrailError(f'trail file {self.path} is locked by another process') from exc
        self._fd = fd
        try:
            self._open_existing()
        except BaseException:
            self.close()
            raise

    # -- opening --------------------------------------------------------------------
    def _create(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(self.path, _header_bytes(self.dim))

    def _check_header(self, head: bytes) -> None:
        if len(head) < HEADER_SIZE:
            raise TrailError(
                f'{self.path}: not a terrain_som trail file '
                f'({len(head)} bytes, shorter than the {HEADER_SIZE}-byte header)'
            )
        magic, version, hsize, rsize, dim, _ = _HEADER.unpack(head[: _HEADER.size])
        if magic != MAGIC:
            raise TrailError(
                f'{self.path}: not a terrain_som trail file (magic {magic!r}, expected {MAGIC!r})'
            )
        if version != FORMAT_VERSION:
            raise TrailError(
                f'{self.path}: trail format version {version} is not supported '
                f'(this code reads version {FORMAT_VERSION})'
            )
        (crc,) = struct.unpack('<I', head[_HEADER.size : HEADER_SIZE])
        if crc != zlib.crc32(head[: _HEADER.size]):
            raise TrailError(f'{self.path}: trail header is corrupted (CRC mismatch)')
        if hsize == HEADER_SIZE and dim != self.dim:
            raise TrailError(
                f'{self.path}: the trail holds descriptors of {_named(dim)}, this learner '
                f"learns {_named(self.dim)}: set the descriptor parameter to the trail's "
                'profile, or give a new state_dir (profiles are never mixed)'
            )
        if (hsize, rsize, dim) != (HEADER_SIZE, self._rsize, self.dim):
            raise TrailError(
                f'{self.path}: unexpected trail layout (header {hsize} B, '
                f'record {rsize} B, dim {dim}); expected '
                f'({HEADER_SIZE}, {self._rsize}, {self.dim})'
            )

    def _open_existing(self) -> None:
        assert self._fd is not None
        size = os.fstat(self._fd).st_size
        data = os.pread(self._fd, size, 0) if size else b''
        self._check_header(data[:HEADER_SIZE])
        body = data[HEADER_SIZE:]
        n_whole = len(body) // self._rsize
        n_valid, reason = _first_invalid(body[: n_whole * self._rsize], self.dim)
        if n_valid == n_whole and len(body) % self._rsize:
            reason = (
                f'torn tail: {len(body) % self._rsize} bytes of a partial record '
                f'after record {n_whole - 1}'
            )
        valid_end = HEADER_SIZE + n_valid * self._rsize
        if valid_end < size:
            self._recover(data, valid_end, n_valid, reason)
        rec = np.frombuffer(body, dtype=self._rdtype, count=n_valid)
        cap = max(1024, n_valid * 2)
        self._stamps = np.empty(cap)
        self._X = np.empty((cap, self.dim))
        self._stamps[:n_valid] = rec['stamp']
        self._X[:n_valid] = rec['d']
        self._n = n_valid

    def _recover(self, data: bytes, offset: int, n_valid: int, reason: str) -> None:
        assert self._fd is not None
        dropped = data[offset:]
        backup = unique_backup_path(self.path)
        with open(backup, 'wb') as fh:
            fh.write(dropped)
            fh.flush()
            os.fsync(fh.fileno())
        os.ftruncate(self._fd, offset)
        os.fsync(self._fd)
        fsync_dir(self.path.parent)
        slots = -(-len(dropped) // self._rsize)
        self.recovered = TrailRecovery(
            offset=offset,
            records_kept=n_valid,
            records_dropped=slots,
            bytes_dropped=len(dropped),
            reason=reason,
            backup=backup,
        )
        logger.error(
            'trail %s was damaged (%s): kept %d valid records, dropped %d record '
            'slot(s) = %d bytes from offset %d; copy of the dropped bytes in %s',
            self.path,
            reason,
            n_valid,
            slots,
            len(dropped),
            offset,
            backup,
        )

    # -- access ---------------------------------------------------------------------
    def __len__(self) -> int:
        return self._n

    def append(self, stamps: np.ndarray, X: np.ndarray) -> int:
        """Append n descriptors (stamps (n,) [s], X (n, 8)), fsync, return the new count.

        Only once this returns are the records acknowledged (on disk).  On an I/O error
        the file is cut back to its previous valid length and :class:`TrailError` is raised.
        """
        stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
        X = np.asarray(X, dtype=np.float64)
        if X.ndim == 1 and X.size == self.dim:
            X = X.reshape(1, self.dim)
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise ValueError(f'descriptors must have shape (n, {self.dim}), got {X.shape}')
        if len(stamps) != len(X):
            raise ValueError(f'got {len(stamps)} stamps for {len(X)} descriptors')
        if not (np.all(np.isfinite(stamps)) and np.all(np.isfinite(X))):
            raise ValueError('stamps and descriptors must be finite (no NaN/inf)')
        n = len(X)
        with self._lock:
            if self._fd is None:
                raise TrailError(f'trail {self.path} is closed')
            if n == 0:
                return self._n
            raw = encode_records(stamps, X, self._n)
            offset = HEADER_SIZE + self._n * self._rsize
            try:
                view = memoryview(raw)
                written = 0
                while written < len(raw):
                    written += os.pwrite(self._fd, view[written:], offset + written)
                os.fsync(self._fd)
            except OSError as exc:
                try:
                    os.ftruncate(self._fd, offset)
                except OSError:
                    pass
                raise TrailError(f'cannot append to trail {self.path}: {exc}') from exc
            if self._n + n > len(self._stamps):
                cap = max(2 * len(self._stamps), self._n + n)
                stamps_new = np.empty(cap)
                X_new = np.empty((cap, self.dim))
                stamps_new[: self._n] = self._stamps[: self._n]
                X_new[: self._n] = self._X[: self._n]
                self._stamps, self._X = stamps_new, X_new
            self._stamps[self._n : self._n + n] = stamps
            self._X[self._n : self._n + n] = X
            self._n += n
            return self._n

    def load(self, start: int = 0, stop: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Return copies of the stamps (m,) [s] and descriptors (m, 8) of records [start, stop)."""
        with self._lock:
            n = self._n
            stop = n if stop is None else min(stop, n)
            start = max(0, min(start, stop))
            return self._stamps[start:stop].copy(), self._X[start:stop].copy()

    def close(self) -> None:
        """Release the lock and close the file (idempotent)."""
        with self._lock:
            if self._fd is not None:
                try:
                    fcntl.flock(self._fd, fcntl.LOCK_UN)
                finally:
                    os.close(self._fd)
                    self._fd = None

    def __enter__(self) -> TrailStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
