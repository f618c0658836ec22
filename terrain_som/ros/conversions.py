"""ROS message <-> numpy conversions: stamps, OccupancyGrid, Float32MultiArray, Image, the rules.

The message layer of terrain_som (with :mod:`terrain_som.ros.pointcloud`): ROS message
types only, no rclpy node machinery.  Readers return zero-copy views on ``msg.data``;
writers copy once and build messages with ``check_fields=True``.  Every malformed message
raises :class:`ConversionError` (a ``ValueError``) naming what is wrong, with the numbers.
The zero-copy rules and measured speeds: docs/design/messages.md.
"""

from __future__ import annotations

import array
import math
import sys
import zlib
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Quaternion
from nav_msgs.msg import OccupancyGrid
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray, MultiArrayDimension

from terrain_som.core.poses import quaternion_from_yaw, yaw_from_quaternion

_NATIVE_BIG = sys.byteorder == 'big'


class ConversionError(ValueError):
    """A message (or array) cannot be converted; the text says what and gives numbers."""


# --------------------------------------------------------------------------- buffers


def byte_buffer(data: Any) -> np.ndarray:
    """uint8 view (no copy) of a message's ``data`` (array.array, bytes, ...)."""
    try:
        return np.frombuffer(data, np.uint8)
    except (TypeError, ValueError):  # e.g. a plain list: one copy
        return np.asarray(data, dtype=np.uint8).reshape(-1)


def byte_order(dt: np.dtype) -> str:
    """'<', '>' or '|' (single byte / no order) of a non-structured dtype."""
    if dt.itemsize == 1 or dt.byteorder == '|':
        return '|'
    if dt.byteorder == '=':
        return '>' if _NATIVE_BIG else '<'
    return dt.byteorder


def to_byte_array(arr: np.ndarray, typecode: str = 'B') -> array.array:
    """array.array of the raw bytes of ``arr`` (one copy; C-order)."""
    out = array.array(typecode)
    if arr.size:
        out.frombytes(np.ascontiguousarray(arr).reshape(-1).view(np.uint8))
    return out


# --------------------------------------------------------------------------- stamps

_NS = 1_000_000_000
_INT32_MAX = 2**31 - 1


def stamp_to_ns(stamp: Any) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time (exact, no float rounding)."""
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def stamp_to_seconds(stamp: Any) -> float:
    """Seconds [s] of a builtin_interfaces/Time as a float."""
    return int(stamp.sec) + int(stamp.nanosec) * 1e-9


def ns_to_stamp(ns: int) -> Time:
    """builtin_interfaces/Time of integer nanoseconds (exact)."""
    sec, nanosec = divmod(int(ns), _NS)
    if not -_INT32_MAX - 1 <= sec <= _INT32_MAX:
        raise ConversionError(f'time {ns} ns does not fit the int32 seconds of a ROS Time')
    return Time(sec=sec, nanosec=nanosec)


def seconds_to_stamp(t: float) -> Time:
    """builtin_interfaces/Time of float seconds [s], rounded to the nearest nanosecond.

    The fraction is taken as ``t - floor(t)`` (exact in float64), so the stamp is as
    precise as the float itself; ``nanosec`` is always in [0, 1e9).
    """
    t = float(t)
    if not math.isfinite(t):
        raise ConversionError(f'cannot convert non-finite time {t} s to a ROS Time')
    sec = math.floor(t)
    nanosec = round((t - sec) * 1e9)
    if nanosec >= _NS:
        sec, nanosec = sec + 1, nanosec - _NS
    if not -_INT32_MAX - 1 <= sec <= _INT32_MAX:
        raise ConversionError(f'time {t} s does not fit the int32 seconds of a ROS Time')
    return Time(sec=int(sec), nanosec=int(nanosec))


def as_stamp(stamp: Any) -> Time:
    """Time message of None (zero), float seconds, a Time message or an rclpy Time."""
    if stamp is None:
        return Time()
    if isinstance(stamp, Time):
        return Time(sec=stamp.sec, nanosec=stamp.nanosec)
    if isinstance(stamp, (int, float, np.integer, np.floating)):
        return seconds_to_stamp(float(stamp))
    if hasattr(stamp, 'to_msg'):  # rclpy.time.Time, without importing rclpy
        return as_stamp(stamp.to_msg())
    if hasattr(stamp, 'sec') and hasattr(stamp, 'nanosec'):
        return Time(sec=int(stamp.sec), nanosec=int(stamp.nanosec))
    raise ConversionError(
        f'cannot use {type(stamp).__name__} as a stamp: '
        'give a builtin_interfaces Time, float seconds or None'
    )


# --------------------------------------------------------------------------- yaw


def yaw_to_quaternion(yaw: float) -> Quaternion:
    """geometry_msgs Quaternion of a rotation by ``yaw`` [rad] about +z."""
    x, y, z, w = quaternion_from_yaw(yaw)
    return Quaternion(x=x, y=y, z=z, w=w)


def quaternion_to_yaw(q: Any) -> float:
    """Yaw [rad] in [-pi, pi] of a geometry_msgs Quaternion (need not be normalised)."""
    return yaw_from_quaternion(q.x, q.y, q.z, q.w)


# --------------------------------------------------------------------------- OccupancyGrid


class GridInfo(NamedTuple):
    """Geometry of an OccupancyGrid: cell (0, 0)'s corner is at origin, axes rotated by yaw.

    Read fields as attributes (``info.resolution``) or as keys (``info['resolution']``).
    """

    resolution: float  # m per cell
    width: int  # cells along the grid x axis
    height: int  # cells along the grid y axis
    origin_x: float  # m, in the message frame
    origin_y: float  # m
    origin_z: float  # m
    origin_yaw: float  # rad; 0 for axis-aligned grids (all our grids)

    def __getitem__(self, key):
        """Field by name (``info['origin_x']``, as a dict) or by position (as a tuple)."""
        if isinstance(key, str):
            if key not in self._fields:
                raise KeyError(f"GridInfo has no field '{key}' (fields: {self._fields})")
            return getattr(self, key)
        return tuple.__getitem__(self, key)


def grid_info(msg: OccupancyGrid) -> GridInfo:
    """Resolution [m/cell], size [cells] and origin pose (x, y, z [m], yaw [rad]).

    A non-zero yaw is accepted and returned (REP 103 allows rotated maps); code that
    assumes axis-aligned cells must check ``origin_yaw == 0``.  Roll and pitch of the
    origin are ignored.  Refuses a non-positive or non-finite resolution.
    """
    info = msg.info
    res = float(info.resolution)
    if not (math.isfinite(res) and res > 0.0):
        raise ConversionError(f'OccupancyGrid resolution {res} m/cell must be finite and > 0')
    p, q = info.origin.position, info.origin.orientation
    return GridInfo(
        res,
        int(info.width),
        int(info.height),
        float(p.x),
        float(p.y),
        float(p.z),
        quaternion_to_yaw(q),
    )


def occupancy_grid_to_array(msg: OccupancyGrid) -> np.ndarray:
    """int8 (height, width) view on an OccupancyGrid's data: ``a[y, x] = data[x + y * width]``.

    Values: -1 unknown, 0..100 occupancy probability [%].  Refuses len(data) != width *
    height.
    """
    w, h = int(msg.info.width), int(msg.info.height)
    try:
        buf = np.frombuffer(msg.data, np.int8)
    except (TypeError, ValueError):
        buf = np.asarray(msg.data, dtype=np.int8).reshape(-1)
    if buf.size != w * h:
        raise ConversionError(
            f'OccupancyGrid data has {buf.size} cells but width {w} * height {h} = {w * h}'
        )
    return buf.reshape(h, w)


def array_to_occupancy_grid(
    data: np.ndarray,
    resolution: float,
    origin_xy: tuple[float, float],
    frame_id: str = 'map',
    stamp: Any = None,
    origin_z: float = 0.0,
    origin_yaw: float = 0.0,
) -> OccupancyGrid:
    """OccupancyGrid of a (height, width) integer array, row y, column x (row-major).

    ``origin_xy`` [m] is the corner of cell (0, 0) in ``frame_id``; values must be -1
    (unknown) or 0..100.  ``stamp`` sets header.stamp and info.map_load_time.
    """
    a = np.asarray(data)
    if a.ndim != 2:
        raise ConversionError(f'occupancy data must be 2-D (height, width), got shape {a.shape}')
    if a.dtype.kind not in 'iu':
        raise ConversionError(f'occupancy data must be integers (int8-like), got {a.dtype}')
    if a.size:
        lo, hi = int(a.min()), int(a.max())
        if lo < -1 or hi > 100:
            raise ConversionError(f'occupancy values must be -1 or 0..100, got {lo}..{hi}')
    res = float(resolution)
    if not (math.isfinite(res) and res > 0.0):
        raise ConversionError(f'resolution {res} m/cell must be finite and > 0')
    msg = OccupancyGrid(check_fields=True)
    t = as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.header.stamp = t
    msg.info.map_load_time = Time(sec=t.sec, nanosec=t.nanosec)
    msg.info.resolution = res
    msg.info.height, msg.info.width = int(a.shape[0]), int(a.shape[1])
    msg.info.origin.position.x = float(origin_xy[0])
    msg.info.origin.position.y = float(origin_xy[1])
    msg.info.origin.position.z = float(origin_z)
    msg.info.origin.orientation = yaw_to_quaternion(origin_yaw)
    msg.data = to_byte_array(a.astype(np.int8, copy=False), 'b')
    return msg


# --------------------------------------------------------------------------- MultiArray


def multiarray_to_array(msg: Float32MultiArray) -> np.ndarray:
    """n-D float32 view on a Float32MultiArray honouring layout sizes, strides, data_offset.

    ROS convention: ``dim[i].stride`` is the number of elements spanned by one index of
    dim i-1, i.e. element (i, j, k) is ``data[data_offset + dim[1].stride*i +
    dim[2].stride*j + k]``; strides larger than the sizes mean padding.  An empty layout
    gives the 1-D ``data[data_offset:]``; a layout whose strides are all 0 is read as
    dense C order.  Refuses strides smaller than the sizes and data too short.
    """
    try:
        buf = np.frombuffer(msg.data, np.float32)
    except (TypeError, ValueError):
        buf = np.asarray(msg.data, dtype=np.float32).reshape(-1)
    dims = list(msg.layout.dim)
    off = int(msg.layout.data_offset)
    if off > buf.size:
        raise ConversionError(f'data_offset {off} is beyond the {buf.size} data elements')
    if not dims:
        return buf[off:]
    sizes = [int(d.size) for d in dims]
    strides = [int(d.stride) for d in dims]
    if all(s == 0 for s in strides):
        strides = [int(np.prod(sizes[i:])) for i in range(len(sizes))]
    inner = 1
    for i in range(len(dims) - 1, -1, -1):
        if strides[i] < sizes[i] * inner:
            raise ConversionError(
                f"layout dim {i} ('{dims[i].label}') has stride {strides[i]} < size "
                f'{sizes[i]} * inner stride {inner} = {sizes[i] * inner}'
            )
        inner = strides[i]
    steps = strides[1:] + [1]
    shape = tuple(sizes)
    if 0 in sizes:
        return np.zeros(shape, np.float32)
    need = off + sum((n - 1) * s for n, s in zip(sizes, steps)) + 1
    if need > buf.size:
        raise ConversionError(
            f'layout needs {need} data elements (data_offset {off}, sizes '
            f'{sizes}, strides {strides}) but data has {buf.size}'
        )
    item = buf.itemsize
    return np.ndarray(
        shape, np.float32, buffer=buf, offset=off * item, strides=tuple(s * item for s in steps)
    )


def array_to_multiarray(arr: np.ndarray, labels: Sequence[str] | None = None) -> Float32MultiArray:
    """Float32MultiArray of an n-D array: dense C order, dim[i].stride = prod(shape[i:]).

    ``labels`` name the dimensions (default 'dim0', 'dim1', ...).  A 0-d array gives an
    empty layout and one element (read back as shape (1,)).
    """
    a = np.asarray(arr)
    if a.dtype.kind not in 'fiub':
        raise ConversionError(f'cannot convert dtype {a.dtype} to float32')
    a = np.asarray(a, dtype=np.float32, order='C')  # keeps 0-d (ascontiguousarray won't)
    if labels is None:
        labels = [f'dim{i}' for i in range(a.ndim)]
    labels = list(labels)
    if len(labels) != a.ndim:
        raise ConversionError(
            f'{len(labels)} labels for an array of {a.ndim} dimensions (shape {a.shape})'
        )
    msg = Float32MultiArray(check_fields=True)
    msg.layout.dim = [
        MultiArrayDimension(label=str(lab), size=int(n), stride=int(np.prod(a.shape[i:])))
        for i, (lab, n) in enumerate(zip(labels, a.shape))
    ]
    msg.layout.data_offset = 0
    msg.data = to_byte_array(a, 'f')
    return msg


def data_checksum(msg: Any) -> int:
    """CRC-32 of a message's ``data`` bytes (the model's check in /terrain_som/model_info)."""
    return zlib.crc32(byte_buffer(msg.data).tobytes()) & 0xFFFFFFFF


# --------------------------------------------------------------------------- Image

#: Image encodings written and read here: numpy dtype of one channel.
IMAGE_ENCODINGS: dict[str, np.dtype] = {
    '32FC1': np.dtype('<f4'),
    '8UC1': np.dtype('u1'),
    'mono8': np.dtype('u1'),
}


def array_to_image(a: np.ndarray, encoding: str, frame_id: str = '', stamp: Any = None) -> Image:
    """sensor_msgs/Image of a 2-D array (rows = height), little-endian, dense rows."""
    if encoding not in IMAGE_ENCODINGS:
        raise ConversionError(f'unsupported encoding {encoding!r}: {sorted(IMAGE_ENCODINGS)}')
    arr = np.asarray(a)
    if arr.ndim != 2:
        raise ConversionError(f'image data must be 2-D (rows, cols), got shape {arr.shape}')
    dt = IMAGE_ENCODINGS[encoding]
    msg = Image(check_fields=True)
    msg.header.frame_id = frame_id
    msg.header.stamp = as_stamp(stamp)
    msg.height, msg.width = int(arr.shape[0]), int(arr.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(arr.shape[1] * dt.itemsize)
    msg.data = to_byte_array(np.ascontiguousarray(arr, dtype=dt))
    return msg


def image_to_array(msg: Image) -> np.ndarray:
    """(height, width) view on a one-channel Image of :data:`IMAGE_ENCODINGS` (any step)."""
    if msg.encoding not in IMAGE_ENCODINGS:
        raise ConversionError(f'unsupported encoding {msg.encoding!r}')
    dt = IMAGE_ENCODINGS[msg.encoding]
    if msg.is_bigendian and dt.itemsize > 1:
        dt = dt.newbyteorder('>')
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    buf = byte_buffer(msg.data)
    if step < w * dt.itemsize or buf.size < h * step:
        raise ConversionError(
            f'image {w}x{h} {msg.encoding} needs step >= {w * dt.itemsize} and '
            f'{h * step} bytes, got step {step} and {buf.size} bytes'
        )
    rows = buf[: h * step].reshape(h, step)[:, : w * dt.itemsize]
    return np.ascontiguousarray(rows).view(dt).reshape(h, w)
