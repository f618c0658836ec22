"""sensor_msgs/PointCloud2 read straight from its serialized CDR bytes (no ROS, no copy).

:func:`read_cloud_header` reads only the stamp and frame (enough to drop a frame by its
stamp); :func:`read_cloud` reads the rest, with ``data`` a numpy view on the buffer.  The
result quacks like a PointCloud2 for :mod:`terrain_som.ros.pointcloud`.  A truncated or
inconsistent buffer raises :class:`CdrError` (a ValueError).  The CDR layout:
docs/design/messages.md.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Encapsulation identifiers of plain (XCDR1) CDR: byte 1 of the header -> byte order.
ENCAPSULATIONS = {0x00: '>', 0x01: '<'}


class CdrError(ValueError):
    """A buffer is not a serialized PointCloud2 the reader understands (text says why)."""


@dataclass(frozen=True)
class Stamp:
    """builtin_interfaces/Time: seconds and nanoseconds."""

    sec: int
    nanosec: int


@dataclass(frozen=True)
class Header:
    """std_msgs/Header: stamp and frame_id."""

    stamp: Stamp
    frame_id: str


@dataclass(frozen=True)
class Field:
    """sensor_msgs/PointField: name, offset [bytes], datatype (1..8), count."""

    name: str
    offset: int
    datatype: int
    count: int


@dataclass(frozen=True)
class CdrCloud:
    """A PointCloud2 read from CDR; ``data`` is a uint8 view on the serialized buffer."""

    header: Header
    height: int
    width: int
    fields: tuple[Field, ...]
    is_bigendian: bool
    point_step: int
    row_step: int
    data: np.ndarray
    is_dense: bool


class _Reader:
    """Cursor over a CDR buffer (alignment counted from the end of the 4-byte header)."""

    def __init__(self, buf: Any) -> None:
        self.mem = memoryview(buf).cast('B') if not isinstance(buf, bytes) else buf
        n = len(self.mem)
        if n < 4:
            raise CdrError(f'CDR buffer of {n} bytes is shorter than its 4-byte header')
        if self.mem[0] != 0 or self.mem[1] not in ENCAPSULATIONS:
            raise CdrError(
                f'CDR encapsulation {bytes(self.mem[:2]).hex()} is not plain CDR '
                '(0000 big endian, 0001 little endian)'
            )
        self.order = ENCAPSULATIONS[self.mem[1]]
        self.u32 = struct.Struct(self.order + 'I')
        self.i32 = struct.Struct(self.order + 'i')
        self.pos = 4
        self.n = n

    def _need(self, size: int, what: str) -> None:
        if self.pos + size > self.n:
            raise CdrError(
                f'CDR buffer of {self.n} bytes ends inside {what} '
                f'(needs {size} bytes at byte {self.pos})'
            )

    def align(self, size: int) -> None:
        self.pos += (-(self.pos - 4)) % size

    def _scalar(self, fmt, what: str) -> int:
        """One aligned scalar of the struct ``fmt`` (4 bytes: u32 or i32)."""
        self.align(fmt.size)
        self._need(fmt.size, what)
        (v,) = fmt.unpack_from(self.mem, self.pos)
        self.pos += fmt.size
        return v

    def uint32(self, what: str) -> int:
        return self._scalar(self.u32, what)

    def int32(self, what: str) -> int:
        return self._scalar(self.i32, what)

    def uint8(self, what: str) -> int:
        self._need(1, what)
        v = self.mem[self.pos]
        self.pos += 1
        return v

    def string(self, what: str) -> str:
        n = self.uint32(f'the length of {what}')
        if n == 0:  # some writers send an empty string as length 0
            return ''
        self._need(n, what)
        raw = bytes(self.mem[self.pos : self.pos + n])
        self.pos += n
        if raw[-1] != 0:
            raise CdrError(f'{what} of {n} bytes is not NUL-terminated')
        try:
            return raw[:-1].decode('utf-8')
        except UnicodeDecodeError as exc:
            raise CdrError(f'{what} is not UTF-8: {exc}') from None


def _header(r: _Reader) -> Header:
    sec = r.int32('header.stamp.sec')
    nanosec = r.uint32('header.stamp.nanosec')
    return Header(Stamp(sec, nanosec), r.string('header.frame_id'))


def read_cloud_header(buf: Any) -> Header:
    """Stamp and frame_id of a serialized PointCloud2 (the first bytes only)."""
    return _header(_Reader(buf))


def read_cloud(buf: Any) -> CdrCloud:
    """Every field of a serialized PointCloud2; ``data`` a read-only view (no copy).

    ``buf``: bytes (what rclpy's raw subscription gives) or any buffer.  Refuses a
    truncated buffer, a point-data length beyond the buffer, a field count that cannot
    fit, or an encapsulation other than plain CDR with :class:`CdrError`.
    """
    r = _Reader(buf)
    header = _header(r)
    height = r.uint32('height')
    width = r.uint32('width')
    n_fields = r.uint32('the field count')
    if n_fields * 13 > r.n - r.pos:  # each PointField takes >= 13 bytes
        raise CdrError(
            f'PointCloud2 declares {n_fields} fields; the {r.n - r.pos} bytes left cannot '
            'hold them'
        )
    fields = []
    for i in range(n_fields):
        name = r.string(f'fields[{i}].name')
        offset = r.uint32(f'fields[{i}].offset')
        datatype = r.uint8(f'fields[{i}].datatype')
        count = r.uint32(f'fields[{i}].count')
        fields.append(Field(name, offset, datatype, count))
    is_bigendian = bool(r.uint8('is_bigendian'))
    point_step = r.uint32('point_step')
    row_step = r.uint32('row_step')
    size = r.uint32('the length of data')
    r._need(size, 'data')
    data = np.frombuffer(r.mem, np.uint8, count=size, offset=r.pos)
    r.pos += size
    is_dense = bool(r.uint8('is_dense'))
    return CdrCloud(
        header, height, width, tuple(fields), is_bigendian, point_step, row_step, data, is_dense
    )


def stamp_seconds(header: Header) -> float:
    """Return the header's stamp [s]."""
    return header.stamp.sec + header.stamp.nanosec * 1e-9
