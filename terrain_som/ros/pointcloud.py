"""sensor_msgs/PointCloud2 <-> numpy: layouts of any driver, zero-copy views, numba gathers.

A cloud's fields are read by name at their offsets (any point_step, padding, byte order,
organised or not): :func:`pointcloud2_to_array` is a structured view on the bytes;
:func:`cloud_xyz_rgb` gathers x, y, z [m] and the colour with numba for the common layout
(float32 x y z consecutive, little endian) and with numpy for any other.  Every malformed
cloud raises :class:`~terrain_som.ros.conversions.ConversionError`.
docs/design/messages.md.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import numpy as np
from numba import njit
from sensor_msgs.msg import PointCloud2, PointField

from terrain_som.core.features.colour import RGB_BYTES, as_uint8_colours, pack_rgb
from terrain_som.ros.cdr_pointcloud import (
    CdrCloud,
    CdrError,
    Header,
    read_cloud,
    read_cloud_header,
)
from terrain_som.ros.conversions import (
    ConversionError,
    as_stamp,
    byte_buffer,
    byte_order,
    to_byte_array,
)

# --------------------------------------------------------------------------- PointCloud2

#: PointField datatype constant -> numpy type code (byte order added separately).
POINTFIELD_TO_NUMPY: dict[int, str] = {
    PointField.INT8: 'i1',
    PointField.UINT8: 'u1',
    PointField.INT16: 'i2',
    PointField.UINT16: 'u2',
    PointField.INT32: 'i4',
    PointField.UINT32: 'u4',
    PointField.FLOAT32: 'f4',
    PointField.FLOAT64: 'f8',
}
_NUMPY_TO_POINTFIELD: dict[str, int] = {v: k for k, v in POINTFIELD_TO_NUMPY.items()}
_POINTFIELD_NAMES = {
    PointField.INT8: 'INT8',
    PointField.UINT8: 'UINT8',
    PointField.INT16: 'INT16',
    PointField.UINT16: 'UINT16',
    PointField.INT32: 'INT32',
    PointField.UINT32: 'UINT32',
    PointField.FLOAT32: 'FLOAT32',
    PointField.FLOAT64: 'FLOAT64',
}


def pointfield_dtype(fields: Sequence[Any], point_step: int, is_bigendian: bool) -> np.dtype:
    """Structured dtype of one point: field offsets as given, itemsize = point_step [bytes].

    ``count > 1`` gives a sub-array field of that length.  Refuses unknown datatypes,
    count 0, empty or repeated names, overlapping fields and fields reaching beyond
    ``point_step`` with a :class:`ConversionError`.
    """
    point_step = int(point_step)
    order = '>' if is_bigendian else '<'
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    spans: list[tuple[int, int, str]] = []
    for f in fields:
        name, offset, datatype, count = str(f.name), int(f.offset), int(f.datatype), int(f.count)
        if not name:
            raise ConversionError(f'PointField at offset {offset} has an empty name')
        if name in names:
            raise ConversionError(
                f"PointField name '{name}' appears more than once "
                f'(offsets {offsets[names.index(name)]} and {offset})'
            )
        if datatype not in POINTFIELD_TO_NUMPY:
            raise ConversionError(
                f"PointField '{name}' has datatype {datatype}; PointField "
                'defines 1 (INT8) .. 8 (FLOAT64)'
            )
        if count < 1:
            raise ConversionError(f"PointField '{name}' has count {count}; must be >= 1")
        if offset < 0:
            raise ConversionError(f"PointField '{name}' has negative offset {offset}")
        base = np.dtype(order + POINTFIELD_TO_NUMPY[datatype])
        size = base.itemsize * count
        if offset + size > point_step:
            raise ConversionError(
                f"PointField '{name}' ({_POINTFIELD_NAMES[datatype]} x {count} = {size} bytes "
                f'at offset {offset}) ends at byte {offset + size}, beyond point_step '
                f'{point_step}: point_step is too small for the fields'
            )
        names.append(name)
        formats.append(base if count == 1 else (base, (count,)))
        offsets.append(offset)
        spans.append((offset, offset + size, name))
    spans.sort()
    for (a0, a1, an), (b0, b1, bn) in zip(spans[:-1], spans[1:]):
        if b0 < a1:
            raise ConversionError(
                f"PointFields '{an}' (bytes {a0}..{a1 - 1}) and '{bn}' (bytes {b0}..{b1 - 1}) "
                'overlap'
            )
    return np.dtype(
        {'names': names, 'formats': formats, 'offsets': offsets, 'itemsize': point_step}
    )


def _check_cloud_geometry(msg: Any) -> tuple[int, int, int, int, np.ndarray]:
    """Validate height/width/point_step/row_step against len(data); return them + bytes."""
    height, width = int(msg.height), int(msg.width)
    point_step, row_step = int(msg.point_step), int(msg.row_step)
    buf = byte_buffer(msg.data)
    if width > 0 and height > 0 and point_step <= 0:
        raise ConversionError(
            f'PointCloud2 has point_step {point_step} for '
            f'{width}x{height} points; point_step must be > 0'
        )
    if row_step < width * point_step:
        raise ConversionError(
            f'PointCloud2 row_step {row_step} < width {width} * point_step '
            f'{point_step} = {width * point_step}'
        )
    if buf.size != row_step * height:
        raise ConversionError(
            f'PointCloud2 data has {buf.size} bytes but row_step {row_step} '
            f'* height {height} = {row_step * height}'
        )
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
    return np.ndarray(
        (height, width), dtype=dtype, buffer=buf, offset=0, strides=(row_step, point_step)
    )


def dtype_to_pointfields(dtype: np.dtype) -> tuple[list[PointField], bool]:
    """PointFields (sorted by offset) and is_bigendian of a structured point dtype.

    Sub-array fields give ``count`` > 1.  Refuses non-PointField types (float16, int64,
    nested records...) and a mix of byte orders.
    """
    dtype = np.dtype(dtype)
    if dtype.names is None:
        raise ConversionError(f'need a structured dtype with named fields, got {dtype}')
    fields: list[PointField] = []
    orders: dict[str, str] = {}
    for name in dtype.names:
        fdt, offset = dtype.fields[name][:2]
        base, shape = (fdt.base, fdt.shape) if fdt.subdtype is not None else (fdt, ())
        code = f'{base.kind}{base.itemsize}'
        if base.names is not None or code not in _NUMPY_TO_POINTFIELD:
            raise ConversionError(
                f"field '{name}' has type {base}; PointCloud2 fields must be "
                'int8/uint8/int16/uint16/int32/uint32/float32/float64'
            )
        order = byte_order(base)
        if order != '|':
            orders[name] = order
        count = int(np.prod(shape)) if shape else 1
        fields.append(
            PointField(
                name=name, offset=int(offset), datatype=_NUMPY_TO_POINTFIELD[code], count=count
            )
        )
    if len(set(orders.values())) > 1:
        raise ConversionError(
            f'fields mix byte orders {orders}; convert the array to one '
            "byte order first (e.g. arr.astype(arr.dtype.newbyteorder('<')))"
        )
    fields.sort(key=lambda f: f.offset)
    big = next(iter(orders.values()), '<') == '>'
    return fields, big


def _invalid_xyz(arr: np.ndarray) -> bool:
    """Tell whether any of the present x, y, z fields holds a NaN or inf."""
    names = arr.dtype.names or ()
    for n in ('x', 'y', 'z'):
        if n in names and arr.dtype[n].kind == 'f' and arr.size:
            if not np.isfinite(arr[n]).all():
                return True
    return False


def array_to_pointcloud2(
    arr: np.ndarray, frame_id: str = '', stamp: Any = None, is_dense: bool | None = None
) -> PointCloud2:
    """PointCloud2 of a structured array (N,) (unorganized) or (H, W) (organized).

    Fields, point_step (= dtype itemsize, padding kept) and is_bigendian come from the
    dtype.  ``stamp``: builtin_interfaces Time, float seconds or None (zero).  When
    ``is_dense`` is None it is True iff every x, y, z present is finite.
    """
    arr = np.asarray(arr)
    if arr.dtype.names is None:
        raise ConversionError(f'need a structured array, got dtype {arr.dtype}')
    if arr.ndim == 1:
        height, width = 1, arr.shape[0]
    elif arr.ndim == 2:
        height, width = arr.shape
    else:
        raise ConversionError(
            f'need a structured array of shape (N,) or (H, W), got shape {arr.shape}'
        )
    fields, big = dtype_to_pointfields(arr.dtype)
    msg = PointCloud2(check_fields=True)  # data setter keeps our array (no copy)
    msg.header.frame_id = frame_id
    msg.header.stamp = as_stamp(stamp)
    msg.height, msg.width = int(height), int(width)
    msg.fields = fields
    msg.is_bigendian = big
    msg.point_step = int(arr.dtype.itemsize)
    msg.row_step = int(arr.dtype.itemsize * width)
    msg.data = to_byte_array(arr)
    msg.is_dense = (not _invalid_xyz(arr)) if is_dense is None else bool(is_dense)
    return msg


# --------------------------------------------------------------------------- colour


@njit(cache=True, nogil=True)
def _gather3(view, out):  # pragma: no cover - numba
    """Copy a strided (H, W, 3) view (xyz float32 or R, G, B bytes) into (H*W, 3) ``out``."""
    k = 0
    for i in range(view.shape[0]):
        for j in range(view.shape[1]):
            out[k, 0] = view[i, j, 0]
            out[k, 1] = view[i, j, 1]
            out[k, 2] = view[i, j, 2]
            k += 1


def _scalar_field(dtype: np.dtype, name: str) -> tuple[np.dtype, int]:
    """(dtype, offset) of a scalar field, or ConversionError naming the fields present."""
    if name not in (dtype.names or ()):
        raise ConversionError(
            f"PointCloud2 has no '{name}' field (fields: {', '.join(dtype.names or ()) or 'none'})"
        )
    fdt, off = dtype.fields[name][:2]
    if fdt.subdtype is not None:
        raise ConversionError(
            f"PointCloud2 field '{name}' has count {int(np.prod(fdt.shape))}; expected 1"
        )
    return fdt, int(off)


def _colour_view(
    arr: np.ndarray, buf: np.ndarray, row_step: int, point_step: int
) -> np.ndarray | None:
    """(H, W, 3) uint8 R, G, B view on the cloud bytes, or None without a colour field."""
    names = arr.dtype.names or ()
    h, w = arr.shape
    for name in ('rgb', 'rgba'):
        if name in names:
            fdt, off = _scalar_field(arr.dtype, name)
            if fdt.itemsize != 4 or fdt.kind not in 'fiu':
                raise ConversionError(
                    f"colour field '{name}' has type {fdt}; expected packed "
                    'FLOAT32 or UINT32 (0x00RRGGBB)'
                )
            if h == 0 or w == 0:
                return np.zeros((h, w, 3), np.uint8)
            first, step = RGB_BYTES['>' if byte_order(fdt) == '>' else '<']
            return np.ndarray(
                (h, w, 3),
                np.uint8,
                buffer=buf,
                offset=off + first,
                strides=(row_step, point_step, step),
            )
    if all(c in names for c in 'rgb'):
        out = np.empty((h, w, 3), np.uint8)
        for i, c in enumerate('rgb'):
            fdt, _ = _scalar_field(arr.dtype, c)
            if fdt != np.uint8:
                raise ConversionError(f"colour field '{c}' has type {fdt}; expected UINT8")
            out[..., i] = arr[c]
        return out
    return None


#: Point layouts of real RGB-D drivers (the fixtures README's table): point_step [bytes],
#: offsets of x, y, z and of the packed colour word (bytes B, G, R, A), invalid points.
DRIVER_LAYOUTS: dict[str, tuple[int, int, str]] = {
    'depth_image_proc / Azure Kinect': (32, 16, 'NaN, organised'),
    'RealSense': (20, 16, 'dropped: height 1, dense'),
    'RealSense ordered_pc': (20, 16, '(0, 0, 0), organised'),
    'ZED': (16, 12, 'NaN, organised; alpha 255: the packed float is NaN or below -1.7e38'),
}


def serialized_cloud_header(data: Any) -> Header:
    """Stamp and frame_id of a serialized (CDR) PointCloud2 without reading the rest."""
    try:
        return read_cloud_header(data)
    except CdrError as exc:
        raise ConversionError(f'serialized PointCloud2 unreadable: {exc}') from None


def serialized_cloud(data: Any) -> CdrCloud:
    """Read a serialized (CDR) PointCloud2 as a message-like object; points a view (no copy).

    What rclpy's raw subscription gives (``bytes``) is read by
    :func:`terrain_som.ros.cdr_pointcloud.read_cloud`: microseconds where
    ``deserialize_message`` copies the points (about 10 ms for 640 x 480).  Every reader
    of this module takes the result.
    """
    try:
        return read_cloud(data)
    except CdrError as exc:
        raise ConversionError(f'serialized PointCloud2 unreadable: {exc}') from None


def _refuse_big_endian(msg: Any, allow: bool) -> None:
    if bool(msg.is_bigendian) and not allow:
        raise ConversionError(
            'PointCloud2 is big-endian (is_bigendian true): no RGB-D driver publishes that '
            'and its packed colour is undefined; refused (publish little-endian clouds)'
        )


def check_cloud(msg: Any, allow_big_endian: bool = False) -> bool:
    """Refuse what :func:`cloud_xyz_rgb` would refuse, without reading the points.

    Returns whether the cloud has colour.  Microseconds (views only), so a node can
    refuse a bad cloud before handing the gather to another thread.
    """
    height, width, point_step, row_step, buf = _check_cloud_geometry(msg)
    _refuse_big_endian(msg, allow_big_endian)
    arr = pointcloud2_to_array(msg)
    for n in ('x', 'y', 'z'):
        _scalar_field(arr.dtype, n)
    names = arr.dtype.names or ()
    if 'rgb' in names or 'rgba' in names:
        _colour_view(arr[:0], buf, row_step, point_step)  # checks the colour field's type
        return True
    if all(c in names for c in 'rgb'):
        for c in 'rgb':
            fdt, _ = _scalar_field(arr.dtype, c)
            if fdt != np.uint8:
                raise ConversionError(f"colour field '{c}' has type {fdt}; expected UINT8")
        return True
    return False


def cloud_xyz_rgb(
    msg: Any, allow_big_endian: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 3) float32 x, y, z [m] and (N, 3) uint8 R, G, B (or None) of a PointCloud2.

    N = height * width in row-major order; invalid points (NaN, or (0, 0, 0) in ordered
    RealSense clouds) are kept (the feature grid filters them).  Colour comes from a
    packed float32 ``rgb`` or uint32 ``rgba`` field (0xAARRGGBB, alpha ignored, the bits
    read as they are: with alpha 255 the float is NaN or below -1.7e38), else from uint8
    ``r``, ``g``, ``b`` fields, else is None.  Every driver layout of
    :data:`DRIVER_LAYOUTS` is read, organised or not (any point_step, offsets by field
    name).  Both outputs are fresh C-contiguous arrays.  x, y, z of another type are
    cast to float32 (float64 beyond the float32 range gives +-inf).  The common layout
    (float32 x y z consecutive, little-endian, aligned) is gathered by numba; anything
    else numpy.  Raises ConversionError without x, y or z, with a colour field that is
    not 4 bytes, or for a big-endian cloud unless ``allow_big_endian`` (no RGB-D driver
    publishes one, and what its packed colour word holds is not defined anywhere).
    """
    height, width, point_step, row_step, buf = _check_cloud_geometry(msg)
    _refuse_big_endian(msg, allow_big_endian)
    arr = pointcloud2_to_array(msg)
    dts = [_scalar_field(arr.dtype, n) for n in ('x', 'y', 'z')]
    n = height * width
    rgbv = _colour_view(arr, buf, row_step, point_step)
    xyz = np.empty((n, 3), np.float32)
    rgb = None if rgbv is None else np.empty((n, 3), np.uint8)
    if n == 0:
        return xyz, rgb
    (dx, ox), (dy, oy), (dz, oz) = dts
    fast = dx == dy == dz == np.dtype(np.float32) and oy == ox + 4 and oz == ox + 8
    if fast:
        xyzv = np.ndarray(
            (height, width, 3),
            np.float32,
            buffer=buf,
            offset=ox,
            strides=(row_step, point_step, 4),
        )
        fast = bool(xyzv.flags.aligned)
    if fast:
        _gather3(xyzv, xyz)
    else:  # any type, order or alignment
        with np.errstate(over='ignore', invalid='ignore'):  # float64 beyond f4 -> +-inf
            for i, name in enumerate(('x', 'y', 'z')):
                xyz[:, i].reshape(height, width)[...] = arr[name]
    if rgbv is not None and fast:
        _gather3(rgbv, rgb)
    elif rgbv is not None:
        rgb.reshape(height, width, 3)[...] = rgbv
    return xyz, rgb


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
def _fill_xyz_rgb(xyz, rgb, out_xyz, out_rgb):  # pragma: no cover - numba
    """Copy xyz and R, G, B bytes into strided views of the cloud; return all-finite."""
    finite = _fill_xyz(xyz, out_xyz)
    for k in range(xyz.shape[0]):
        for c in range(3):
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
        raise ConversionError(
            f'point_step {point_step} is too small for x, y, z and a colour (need >= 16 bytes)'
        )
    colour_offset = 12 if point_step < 20 else 16
    name, fmt = ('rgba', '<u4') if rgba else ('rgb', '<f4')
    return np.dtype(
        {
            'names': ['x', 'y', 'z', name],
            'formats': ['<f4', '<f4', '<f4', fmt],
            'offsets': [0, 4, 8, colour_offset],
            'itemsize': point_step,
        }
    )


def xyz_rgb_to_pointcloud2(
    xyz: np.ndarray,
    rgb: np.ndarray | None,
    frame_id: str = '',
    stamp: Any = None,
    point_step: int = 16,
    rgba: bool = False,
    is_dense: bool | None = None,
) -> PointCloud2:
    """PointCloud2 of x, y, z [m] (N, 3) or organized (H, W, 3) and uint8 colours.

    ``rgb`` has the same leading shape as ``xyz`` (or None: no colour field) and is
    packed 0x00RRGGBB into float32 ``rgb`` (uint32 ``rgba`` when ``rgba``); layout from
    :func:`make_xyz_rgb_dtype`.  NaN coordinates mark invalid points.
    """
    xyz = np.asarray(xyz)
    if xyz.ndim not in (2, 3) or xyz.shape[-1] != 3:
        raise ConversionError(f'xyz must have shape (N, 3) or (H, W, 3), got {xyz.shape}')
    lead = xyz.shape[:-1]
    dtype = make_xyz_rgb_dtype(point_step, rgba)
    if rgb is None:
        dtype = np.dtype(
            {
                'names': ['x', 'y', 'z'],
                'formats': ['<f4'] * 3,
                'offsets': [0, 4, 8],
                'itemsize': dtype.itemsize,
            }
        )
    else:
        rgb = np.asarray(rgb)
        if rgb.shape != lead + (3,):
            raise ConversionError(f'rgb shape {rgb.shape} does not match xyz shape {xyz.shape}')
    xyz32 = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    arr = np.zeros(lead, dtype)
    if rgb is not None:
        try:
            rgb = as_uint8_colours(rgb)
        except ValueError as exc:
            raise ConversionError(str(exc)) from None
    if arr.size == 0 or sys.byteorder == 'big':  # plain numpy (byte-order safe)
        for i, c in enumerate('xyz'):
            arr[c] = xyz32[:, i].reshape(lead)
        if rgb is not None:
            packed = pack_rgb(rgb)
            arr['rgba' if rgba else 'rgb'] = packed if rgba else packed.view(np.float32)
        return array_to_pointcloud2(arr, frame_id, stamp, is_dense)
    flat = arr.reshape(-1)
    u8 = flat.view(np.uint8)
    n, step = flat.shape[0], dtype.itemsize
    out_xyz = np.ndarray((n, 3), np.float32, buffer=u8, offset=0, strides=(step, 4))
    if rgb is None:
        finite = _fill_xyz(xyz32, out_xyz)
    else:
        off = dtype.fields['rgba' if rgba else 'rgb'][1]
        first, byte_step = RGB_BYTES['<']
        out_rgb = np.ndarray(
            (n, 3), np.uint8, buffer=u8, offset=off + first, strides=(step, byte_step)
        )
        finite = _fill_xyz_rgb(xyz32, rgb.reshape(-1, 3), out_xyz, out_rgb)
    if is_dense is None:
        is_dense = bool(finite)
    return array_to_pointcloud2(arr, frame_id, stamp, is_dense)
