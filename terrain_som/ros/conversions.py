"""ROS message <-> numpy conversions: PointCloud2, OccupancyGrid, Float32MultiArray, stamps.

This is the message layer of terrain_som: it imports ROS message *types* (sensor_msgs,
nav_msgs, std_msgs, geometry_msgs, builtin_interfaces) but none of rclpy's node
machinery, so the core modules stay ROS-free and the nodes stay thin.

Zero-copy and speed
-------------------
rclpy's generated messages store ``uint8[]``/``int8[]``/``float32[]`` sequences as
``array.array`` ('B', 'b', 'f'), both after construction and after
``deserialize_message``.  Readers therefore wrap ``msg.data`` with ``np.frombuffer``
and return *views* (no copy, and writable: writing into the view writes into the
message; copy the result if you keep it beyond the message or must not alias it).
Writers copy the bytes once into an ``array.array`` of the right type code and build
the message with ``check_fields=True``: the generated ``data`` setter then stores that
array as is, whereas with the default (``ROS_PYTHON_CHECK_FIELDS`` unset) it always runs
``array.array(code, value)``, a second full copy (0.9 ms for a 9.8 MB cloud).  Assigning
``bytes`` costs that copy too, and a ``memoryview`` or a list goes element by element
(0.6 s for 9.8 MB), so never do that.  Our messages therefore check field types on
later assignments, which is cheap for everything except assigning lists to ``data``.

Measured (``terrain_som bench conversions``, 640x480 point_step-32 cloud after
deserialize_message, shared 2-core box): pointcloud2_to_array 0.015 ms (view),
cloud_xyz_rgb 0.9 ms (one numba pass), array_to_pointcloud2 1.2 ms,
xyz_rgb_to_pointcloud2 2.5 ms, OccupancyGrid 1000x1000 read 0.002 ms / write 0.1 ms;
rclpy's own deserialize_message of that 9.8 MB cloud takes about 10 ms.

Every malformed message raises :class:`ConversionError` (a ``ValueError``) whose text
says what is wrong, with the numbers.
"""

from __future__ import annotations

import array
import math
import sys
from collections.abc import Sequence
from typing import Any, NamedTuple

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Quaternion
from nav_msgs.msg import OccupancyGrid
from numba import njit
import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Float32MultiArray, MultiArrayDimension

from terrain_som.core.features.colour import RGB_BYTES, as_uint8_colours, pack_rgb
from terrain_som.core.geometry import quaternion_from_yaw, yaw_from_quaternion


class ConversionError(ValueError):
    """A message (or array) cannot be converted; the text says what and gives numbers."""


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
        raise ConversionError(f"time {ns} ns does not fit the int32 seconds of a ROS Time")
    return Time(sec=sec, nanosec=nanosec)


def seconds_to_stamp(t: float) -> Time:
    """builtin_interfaces/Time of float seconds [s], rounded to the nearest nanosecond.

    The fraction is taken as ``t - floor(t)`` (exact in float64), so the stamp is as
    precise as the float itself; ``nanosec`` is always in [0, 1e9).
    """
    t = float(t)
    if not math.isfinite(t):
        raise ConversionError(f"cannot convert non-finite time {t} s to a ROS Time")
    sec = math.floor(t)
    nanosec = round((t - sec) * 1e9)
    if nanosec >= _NS:
        sec, nanosec = sec + 1, nanosec - _NS
    if not -_INT32_MAX - 1 <= sec <= _INT32_MAX:
        raise ConversionError(f"time {t} s does not fit the int32 seconds of a ROS Time")
    return Time(sec=int(sec), nanosec=int(nanosec))


def _as_stamp(stamp: Any) -> Time:
    """Time message of None (zero), float seconds, a Time message or an rclpy Time."""
    if stamp is None:
        return Time()
    if isinstance(stamp, Time):
        return Time(sec=stamp.sec, nanosec=stamp.nanosec)
    if isinstance(stamp, (int, float, np.integer, np.floating)):
        return seconds_to_stamp(float(stamp))
    if hasattr(stamp, "to_msg"):              # rclpy.time.Time, without importing rclpy
        return _as_stamp(stamp.to_msg())
    if hasattr(stamp, "sec") and hasattr(stamp, "nanosec"):
        return Time(sec=int(stamp.sec), nanosec=int(stamp.nanosec))
    raise ConversionError(f"cannot use {type(stamp).__name__} as a stamp: "
                          "give a builtin_interfaces Time, float seconds or None")


# --------------------------------------------------------------------------- yaw

def yaw_to_quaternion(yaw: float) -> Quaternion:
    """geometry_msgs Quaternion of a rotation by ``yaw`` [rad] about +z."""
    x, y, z, w = quaternion_from_yaw(yaw)
    return Quaternion(x=x, y=y, z=z, w=w)


def quaternion_to_yaw(q: Any) -> float:
    """Yaw [rad] in [-pi, pi] of a geometry_msgs Quaternion (need not be normalised)."""
    return yaw_from_quaternion(q.x, q.y, q.z, q.w)


# --------------------------------------------------------------------------- PointCloud2

#: PointField datatype constant -> numpy type code (byte order added separately).
POINTFIELD_TO_NUMPY: dict[int, str] = {
    PointField.INT8: "i1", PointField.UINT8: "u1",
    PointField.INT16: "i2", PointField.UINT16: "u2",
    PointField.INT32: "i4", PointField.UINT32: "u4",
    PointField.FLOAT32: "f4", PointField.FLOAT64: "f8",
}
_NUMPY_TO_POINTFIELD: dict[str, int] = {v: k for k, v in POINTFIELD_TO_NUMPY.items()}
_POINTFIELD_NAMES = {PointField.INT8: "INT8", PointField.UINT8: "UINT8",
                     PointField.INT16: "INT16", PointField.UINT16: "UINT16",
                     PointField.INT32: "INT32", PointField.UINT32: "UINT32",
                     PointField.FLOAT32: "FLOAT32", PointField.FLOAT64: "FLOAT64"}
_NATIVE_BIG = sys.byteorder == "big"


def pointfield_dtype(fields: Sequence[Any], point_step: int, is_bigendian: bool) -> np.dtype:
    """Structured dtype of one point: field offsets as given, itemsize = point_step [bytes].

    ``count > 1`` gives a sub-array field of that length.  Refuses unknown datatypes,
    count 0, empty or repeated names, overlapping fields and fields reaching beyond
    ``point_step`` with a :class:`ConversionError`.
    """
    point_step = int(point_step)
    order = ">" if is_bigendian else "<"
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    spans: list[tuple[int, int, str]] = []
    for f in fields:
        name, offset, datatype, count = str(f.name), int(f.offset), int(f.datatype), int(f.count)
        if not name:
            raise ConversionError(f"PointField at offset {offset} has an empty name")
        if name in names:
            raise ConversionError(f"PointField name '{name}' appears more than once "
                                  f"(offsets {offsets[names.index(name)]} and {offset})")
        if datatype not in POINTFIELD_TO_NUMPY:
            raise ConversionError(f"PointField '{name}' has datatype {datatype}; PointField "
                                  "defines 1 (INT8) .. 8 (FLOAT64)")
        if count < 1:
            raise ConversionError(f"PointField '{name}' has count {count}; must be >= 1")
        if offset < 0:
            raise ConversionError(f"PointField '{name}' has negative offset {offset}")
        base = np.dtype(order + POINTFIELD_TO_NUMPY[datatype])
        size = base.itemsize * count
        if offset + size > point_step:
            raise ConversionError(
                f"PointField '{name}' ({_POINTFIELD_NAMES[datatype]} x {count} = {size} bytes "
                f"at offset {offset}) ends at byte {offset + size}, beyond point_step "
                f"{point_step}: point_step is too small for the fields")
        names.append(name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(offset)
        spans.append((offset, offset + size, name))
    spans.sort()
    for (a0, a1, an), (b0, b1, bn) in zip(spans[:-1], spans[1:]):
        if b0 < a1:
            raise ConversionError(
                f"PointFields '{an}' (bytes {a0}..{a1 - 1}) and '{bn}' (bytes {b0}..{b1 - 1}) "
                "overlap")
    return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                     "itemsize": point_step})


def _byte_buffer(data: Any) -> np.ndarray:
    """uint8 view (no copy) of a message's ``data`` (array.array, bytes, ...)."""
    try:
        return np.frombuffer(data, np.uint8)
    except (TypeError, ValueError):                # e.g. a plain list: one copy
        return np.asarray(data, dtype=np.uint8).reshape(-1)


def _check_cloud_geometry(msg: Any) -> tuple[int, int, int, int, np.ndarray]:
    """Validate height/width/point_step/row_step against len(data); return them + bytes."""
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    buf = _byte_buffer(msg.data)
    if width > 0 and height > 0 and point_step <= 0:
        raise ConversionError(f"PointCloud2 has point_step {point_step} for "
                              f"{width}x{height} points; point_step must be > 0")
    if row_step < width * point_step:
        raise ConversionError(f"PointCloud2 row_step {row_step} < width {width} * point_step "
                              f"{point_step} = {width * point_step}")
    if buf.size != row_step * height:
        raise ConversionError(f"PointCloud2 data has {buf.size} bytes but row_step {row_step} "
                              f"* height {height} = {row_step * height}")
    return height, width, point_step, row_step, buf


def pointcloud2_to_array(msg: Any) -> np.ndarray:
    """Structured array (height, width) of a PointCloud2, a view on ``msg.data``.

    The dtype comes from :func:`pointfield_dtype` (field names, offsets, byte order,
    itemsize = point_step).  Row padding (row_step > width * point_step) is handled by a
    strided view, so this never copies.  Raises :class:`ConversionError` when len(data)
    != row_step * height, row_step < width * point_step, or the fields do not fit.
    """
    height, width, point_step, row_step, buf = _check_cloud_geometry(msg)
    dtype = pointfield_dtype(msg.fields, point_step, bool(msg.is_bigendian))
    if height == 0 or width == 0:
        return np.zeros((height, width), dtype=dtype)
    return np.ndarray((height, width), dtype=dtype, buffer=buf, offset=0,
                      strides=(row_step, point_step))


def _dtype_byte_order(dt: np.dtype) -> str:
    """'<', '>' or '|' (single byte / no order) of a non-structured dtype."""
    if dt.itemsize == 1 or dt.byteorder == "|":
        return "|"
    if dt.byteorder == "=":
        return ">" if _NATIVE_BIG else "<"
    return dt.byteorder


def dtype_to_pointfields(dtype: np.dtype) -> tuple[list[PointField], bool]:
    """PointFields (sorted by offset) and is_bigendian of a structured point dtype.

    Sub-array fields give ``count`` > 1.  Refuses non-PointField types (float16, int64,
    nested records...) and a mix of byte orders.
    """
    dtype = np.dtype(dtype)
    if dtype.names is None:
        raise ConversionError(f"need a structured dtype with named fields, got {dtype}")
    fields: list[PointField] = []
    orders: dict[str, str] = {}
    for name in dtype.names:
        fdt, offset = dtype.fields[name][:2]
        base, shape = (fdt.base, fdt.shape) if fdt.subdtype is not None else (fdt, ())
        code = f"{base.kind}{base.itemsize}"
        if base.names is not None or code not in _NUMPY_TO_POINTFIELD:
            raise ConversionError(f"field '{name}' has type {base}; PointCloud2 fields must be "
                                  "int8/uint8/int16/uint16/int32/uint32/float32/float64")
        order = _dtype_byte_order(base)
        if order != "|":
            orders[name] = order
        count = int(np.prod(shape)) if shape else 1
        fields.append(PointField(name=name, offset=int(offset),
                                 datatype=_NUMPY_TO_POINTFIELD[code], count=count))
    if len(set(orders.values())) > 1:
        raise ConversionError(f"fields mix byte orders {orders}; convert the array to one "
                              "byte order first (e.g. arr.astype(arr.dtype.newbyteorder('<')))")
    fields.sort(key=lambda f: f.offset)
    big = next(iter(orders.values()), "<") == ">"
    return fields, big


def _invalid_xyz(arr: np.ndarray) -> bool:
    """Tell whether any of the present x, y, z fields holds a NaN or inf."""
    names = arr.dtype.names or ()
    for n in ("x", "y", "z"):
        if n in names and arr.dtype[n].kind == "f" and arr.size:
            if not np.isfinite(arr[n]).all():
                return True
    return False


def _to_byte_array(arr: np.ndarray, typecode: str = "B") -> array.array:
    """array.array of the raw bytes of ``arr`` (one copy; C-order)."""
    out = array.array(typecode)
    if arr.size:
        out.frombytes(np.ascontiguousarray(arr).reshape(-1).view(np.uint8))
    return out


def array_to_pointcloud2(arr: np.ndarray, frame_id: str = "", stamp: Any = None,
                         is_dense: bool | None = None) -> PointCloud2:
    """PointCloud2 of a structured array (N,) (unorganized) or (H, W) (organized).

    Fields, point_step (= dtype itemsize, padding kept) and is_bigendian come from the
    dtype.  ``stamp``: builtin_interfaces Time, float seconds or None (zero).  When
    ``is_dense`` is None it is True iff every x, y, z present is finite.
    """
    arr = np.asarray(arr)
    if arr.dtype.names is None:
        raise ConversionError(f"need a structured array, got dtype {arr.dtype}")
    if arr.ndim == 1:
        height, width = 1, arr.shape[0]
    elif arr.ndim == 2:
        height, width = arr.shape
    else:
        raise ConversionError(f"need a structured array of shape (N,) or (H, W), "
                              f"got shape {arr.shape}")
    fields, big = dtype_to_pointfields(arr.dtype)
    msg = PointCloud2(check_fields=True)     # data setter keeps our array (no copy)
    msg.header.frame_id = frame_id
    msg.header.stamp = _as_stamp(stamp)
    msg.height, msg.width = int(height), int(width)
    msg.fields = fields
    msg.is_bigendian = big
    msg.point_step = int(arr.dtype.itemsize)
    msg.row_step = int(arr.dtype.itemsize * width)
    msg.data = _to_byte_array(arr)
    msg.is_dense = (not _invalid_xyz(arr)) if is_dense is None else bool(is_dense)
    return msg


# --------------------------------------------------------------------------- colour

@njit(cache=True)
def _gather_xyz(xyzv, xyz):  # pragma: no cover - numba
    """Copy a strided (H, W, 3) float32 view into a C-contiguous (H*W, 3) array."""
    k = 0
    for i in range(xyzv.shape[0]):
        for j in range(xyzv.shape[1]):
            xyz[k, 0] = xyzv[i, j, 0]
            xyz[k, 1] = xyzv[i, j, 1]
            xyz[k, 2] = xyzv[i, j, 2]
            k += 1


@njit(cache=True)
def _gather_xyz_rgb(xyzv, rgbv, xyz, rgb):  # pragma: no cover - numba
    """One pass over the cloud: strided xyz and R, G, B byte views -> contiguous copies."""
    k = 0
    for i in range(xyzv.shape[0]):
        for j in range(xyzv.shape[1]):
            xyz[k, 0] = xyzv[i, j, 0]
            xyz[k, 1] = xyzv[i, j, 1]
            xyz[k, 2] = xyzv[i, j, 2]
            rgb[k, 0] = rgbv[i, j, 0]
            rgb[k, 1] = rgbv[i, j, 1]
            rgb[k, 2] = rgbv[i, j, 2]
            k += 1


def _scalar_field(dtype: np.dtype, name: str) -> tuple[np.dtype, int]:
    """(dtype, offset) of a scalar field, or ConversionError naming the fields present."""
    if name not in (dtype.names or ()):
        raise ConversionError(f"PointCloud2 has no '{name}' field "
                              f"(fields: {', '.join(dtype.names or ()) or 'none'})")
    fdt, off = dtype.fields[name][:2]
    if fdt.subdtype is not None:
        raise ConversionError(f"PointCloud2 field '{name}' has count {int(np.prod(fdt.shape))};"
                              " expected 1")
    return fdt, int(off)


def _colour_view(arr: np.ndarray, buf: np.ndarray, row_step: int,
                 point_step: int) -> np.ndarray | None:
    """(H, W, 3) uint8 R, G, B view on the cloud bytes, or None without a colour field."""
    names = arr.dtype.names or ()
    h, w = arr.shape
    for name in ("rgb", "rgba"):
        if name in names:
            fdt, off = _scalar_field(arr.dtype, name)
            if fdt.itemsize != 4 or fdt.kind not in "fiu":
                raise ConversionError(f"colour field '{name}' has type {fdt}; expected packed "
                                      "FLOAT32 or UINT32 (0x00RRGGBB)")
            if h == 0 or w == 0:
                return np.zeros((h, w, 3), np.uint8)
            first, step = RGB_BYTES['>' if _dtype_byte_order(fdt) == '>' else '<']
            return np.ndarray((h, w, 3), np.uint8, buffer=buf, offset=off + first,
                              strides=(row_step, point_step, step))
    if all(c in names for c in "rgb"):
        out = np.empty((h, w, 3), np.uint8)
        for i, c in enumerate("rgb"):
            fdt, _ = _scalar_field(arr.dtype, c)
            if fdt != np.uint8:
                raise ConversionError(f"colour field '{c}' has type {fdt}; expected UINT8")
            out[..., i] = arr[c]
        return out
    return None


def cloud_xyz_rgb(msg: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) float32 x, y, z [m] and (N, 3) uint8 R, G, B (or None) of a PointCloud2.

    N = height * width in row-major order; NaN points are kept (the caller filters).
    Colour comes from a packed float32 ``rgb`` or uint32 ``rgba`` field (0x00RRGGBB,
    alpha ignored), else from uint8 ``r``, ``g``, ``b`` fields, else is None.  Both
    outputs are fresh C-contiguous arrays.  x, y, z of another type are cast to float32
    (float64 beyond the float32 range gives +-inf).  The common layout (float32 x y z
    consecutive, little-endian, aligned) takes one numba pass; anything else numpy.
    Raises ConversionError without x, y or z, or with a colour field that is not 4 bytes.
    """
    height, width, point_step, row_step, buf = _check_cloud_geometry(msg)
    arr = pointcloud2_to_array(msg)
    dts = [_scalar_field(arr.dtype, n) for n in ("x", "y", "z")]
    n = height * width
    rgbv = _colour_view(arr, buf, row_step, point_step)
    xyz = np.empty((n, 3), np.float32)
    rgb = None if rgbv is None else np.empty((n, 3), np.uint8)
    if n == 0:
        return xyz, rgb
    (dx, ox), (dy, oy), (dz, oz) = dts
    fast = (dx == dy == dz == np.dtype(np.float32) and oy == ox + 4 and oz == ox + 8)
    if fast:
        xyzv = np.ndarray((height, width, 3), np.float32, buffer=buf, offset=ox,
                          strides=(row_step, point_step, 4))
        fast = bool(xyzv.flags.aligned)
    if fast and rgbv is not None:
        _gather_xyz_rgb(xyzv, rgbv, xyz, rgb)
        return xyz, rgb
    if fast:
        _gather_xyz(xyzv, xyz)
    else:                                        # any type, order or alignment
        with np.errstate(over="ignore", invalid="ignore"):   # float64 beyond f4 -> +-inf
            for i, name in enumerate(("x", "y", "z")):
                xyz[:, i].reshape(height, width)[...] = arr[name]
    if rgbv is not None:
        rgb.reshape(height, width, 3)[...] = rgbv
    return xyz, rgb


@njit(cache=True)
def _fill_xyz(xyz, out_xyz):  # pragma: no cover - numba
    """Copy (N, 3) xyz into the strided x y z view; return whether all are finite."""
    finite = True
    for k in range(xyz.shape[0]):
        for c in range(3):
            v = xyz[k, c]
            out_xyz[k, c] = v
            if not np.isfinite(v):
                finite = False
    return finite


@njit(cache=True)
def _fill_xyz_rgb(xyz, rgb, out_xyz, out_rgb):  # pragma: no cover - numba
    """Copy xyz and R, G, B bytes into strided views of the cloud; return all-finite."""
    finite = True
    for k in range(xyz.shape[0]):
        for c in range(3):
            v = xyz[k, c]
            out_xyz[k, c] = v
            if not np.isfinite(v):
                finite = False
            out_rgb[k, c] = rgb[k, c]
    return finite


def make_xyz_rgb_dtype(point_step: int = 16, rgba: bool = False) -> np.dtype:
    """Little-endian x, y, z float32 [m] at 0, 4, 8 plus packed colour, itemsize point_step.

    Colour is float32 ``rgb`` (or uint32 ``rgba`` when ``rgba``) at offset 12 for
    point_step 16..19 and at offset 16 for point_step >= 20 (32 is depth_image_proc's
    layout: x y z pad rgb pad).
    """
    point_step = int(point_step)
    if point_step < 16:
        raise ConversionError(f"point_step {point_step} is too small for x, y, z and a "
                              "colour (need >= 16 bytes)")
    colour_offset = 12 if point_step < 20 else 16
    name, fmt = ("rgba", "<u4") if rgba else ("rgb", "<f4")
    return np.dtype({"names": ["x", "y", "z", name], "formats": ["<f4", "<f4", "<f4", fmt],
                     "offsets": [0, 4, 8, colour_offset], "itemsize": point_step})


def xyz_rgb_to_pointcloud2(xyz: np.ndarray, rgb: np.ndarray | None, frame_id: str = "",
                           stamp: Any = None, point_step: int = 16, rgba: bool = False,
                           is_dense: bool | None = None) -> PointCloud2:
    """PointCloud2 of x, y, z [m] (N, 3) or organized (H, W, 3) and uint8 colours.

    ``rgb`` has the same leading shape as ``xyz`` (or None: no colour field) and is
    packed 0x00RRGGBB into float32 ``rgb`` (uint32 ``rgba`` when ``rgba``); layout from
    :func:`make_xyz_rgb_dtype`.  NaN coordinates mark invalid points.
    """
    xyz = np.asarray(xyz)
    if xyz.ndim not in (2, 3) or xyz.shape[-1] != 3:
        raise ConversionError(f"xyz must have shape (N, 3) or (H, W, 3), got {xyz.shape}")
    lead = xyz.shape[:-1]
    dtype = make_xyz_rgb_dtype(point_step, rgba)
    if rgb is None:
        dtype = np.dtype({"names": ["x", "y", "z"], "formats": ["<f4"] * 3,
                          "offsets": [0, 4, 8], "itemsize": dtype.itemsize})
    else:
        rgb = np.asarray(rgb)
        if rgb.shape != lead + (3,):
            raise ConversionError(f"rgb shape {rgb.shape} does not match xyz shape {xyz.shape}")
    xyz32 = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    arr = np.zeros(lead, dtype)
    if rgb is not None:
        try:
            rgb = as_uint8_colours(rgb)
        except ValueError as exc:
            raise ConversionError(str(exc)) from None
    if arr.size == 0 or _NATIVE_BIG:                  # plain numpy (byte-order safe)
        for i, c in enumerate("xyz"):
            arr[c] = xyz32[:, i].reshape(lead)
        if rgb is not None:
            packed = pack_rgb(rgb)
            arr["rgba" if rgba else "rgb"] = packed if rgba else packed.view(np.float32)
        return array_to_pointcloud2(arr, frame_id, stamp, is_dense)
    flat = arr.reshape(-1)
    u8 = flat.view(np.uint8)
    n, step = flat.shape[0], dtype.itemsize
    out_xyz = np.ndarray((n, 3), np.float32, buffer=u8, offset=0, strides=(step, 4))
    if rgb is None:
        finite = _fill_xyz(xyz32, out_xyz)
    else:
        off = dtype.fields["rgba" if rgba else "rgb"][1]
        first, byte_step = RGB_BYTES['<']
        out_rgb = np.ndarray((n, 3), np.uint8, buffer=u8, offset=off + first,
                             strides=(step, byte_step))
        finite = _fill_xyz_rgb(xyz32, rgb.reshape(-1, 3), out_xyz, out_rgb)
    if is_dense is None:
        is_dense = bool(finite)
    return array_to_pointcloud2(arr, frame_id, stamp, is_dense)


# --------------------------------------------------------------------------- OccupancyGrid

class GridInfo(NamedTuple):
    """Geometry of an OccupancyGrid: cell (0, 0)'s corner is at origin, axes rotated by yaw.

    Read fields as attributes (``info.resolution``) or as keys (``info['resolution']``).
    """

    resolution: float   # m per cell
    width: int          # cells along the grid x axis
    height: int         # cells along the grid y axis
    origin_x: float     # m, in the message frame
    origin_y: float     # m
    origin_z: float     # m
    origin_yaw: float   # rad; 0 for axis-aligned grids (all our grids)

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
        raise ConversionError(f"OccupancyGrid resolution {res} m/cell must be finite and > 0")
    p, q = info.origin.position, info.origin.orientation
    return GridInfo(res, int(info.width), int(info.height), float(p.x), float(p.y),
                    float(p.z), quaternion_to_yaw(q))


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
        raise ConversionError(f"OccupancyGrid data has {buf.size} cells but width {w} * "
                              f"height {h} = {w * h}")
    return buf.reshape(h, w)


def array_to_occupancy_grid(data: np.ndarray, resolution: float,
                            origin_xy: tuple[float, float], frame_id: str = "map",
                            stamp: Any = None, origin_z: float = 0.0,
                            origin_yaw: float = 0.0) -> OccupancyGrid:
    """OccupancyGrid of a (height, width) integer array, row y, column x (row-major).

    ``origin_xy`` [m] is the corner of cell (0, 0) in ``frame_id``; values must be -1
    (unknown) or 0..100.  ``stamp`` sets header.stamp and info.map_load_time.
    """
    a = np.asarray(data)
    if a.ndim != 2:
        raise ConversionError(f"occupancy data must be 2-D (height, width), got shape {a.shape}")
    if a.dtype.kind not in "iu":
        raise ConversionError(f"occupancy data must be integers (int8-like), got {a.dtype}")
    if a.size:
        lo, hi = int(a.min()), int(a.max())
        if lo < -1 or hi > 100:
            raise ConversionError(f"occupancy values must be -1 or 0..100, got {lo}..{hi}")
    res = float(resolution)
    if not (math.isfinite(res) and res > 0.0):
        raise ConversionError(f"resolution {res} m/cell must be finite and > 0")
    msg = OccupancyGrid(check_fields=True)
    t = _as_stamp(stamp)
    msg.header.frame_id = frame_id
    msg.header.stamp = t
    msg.info.map_load_time = Time(sec=t.sec, nanosec=t.nanosec)
    msg.info.resolution = res
    msg.info.height, msg.info.width = int(a.shape[0]), int(a.shape[1])
    msg.info.origin.position.x = float(origin_xy[0])
    msg.info.origin.position.y = float(origin_xy[1])
    msg.info.origin.position.z = float(origin_z)
    msg.info.origin.orientation = yaw_to_quaternion(origin_yaw)
    msg.data = _to_byte_array(a.astype(np.int8, copy=False), "b")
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
        raise ConversionError(f"data_offset {off} is beyond the {buf.size} data elements")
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
                f"{sizes[i]} * inner stride {inner} = {sizes[i] * inner}")
        inner = strides[i]
    steps = strides[1:] + [1]
    shape = tuple(sizes)
    if 0 in sizes:
        return np.zeros(shape, np.float32)
    need = off + sum((n - 1) * s for n, s in zip(sizes, steps)) + 1
    if need > buf.size:
        raise ConversionError(f"layout needs {need} data elements (data_offset {off}, sizes "
                              f"{sizes}, strides {strides}) but data has {buf.size}")
    item = buf.itemsize
    return np.ndarray(shape, np.float32, buffer=buf, offset=off * item,
                      strides=tuple(s * item for s in steps))


def array_to_multiarray(arr: np.ndarray,
                        labels: Sequence[str] | None = None) -> Float32MultiArray:
    """Float32MultiArray of an n-D array: dense C order, dim[i].stride = prod(shape[i:]).

    ``labels`` name the dimensions (default 'dim0', 'dim1', ...).  A 0-d array gives an
    empty layout and one element (read back as shape (1,)).
    """
    a = np.asarray(arr)
    if a.dtype.kind not in "fiub":
        raise ConversionError(f"cannot convert dtype {a.dtype} to float32")
    a = np.asarray(a, dtype=np.float32, order="C")    # keeps 0-d (ascontiguousarray won't)
    if labels is None:
        labels = [f"dim{i}" for i in range(a.ndim)]
    labels = list(labels)
    if len(labels) != a.ndim:
        raise ConversionError(f"{len(labels)} labels for an array of {a.ndim} dimensions "
                              f"(shape {a.shape})")
    msg = Float32MultiArray(check_fields=True)
    msg.layout.dim = [MultiArrayDimension(label=str(lab), size=int(n),
                                          stride=int(np.prod(a.shape[i:])))
                      for i, (lab, n) in enumerate(zip(labels, a.shape))]
    msg.layout.data_offset = 0
    msg.data = _to_byte_array(a, "f")
    return msg
