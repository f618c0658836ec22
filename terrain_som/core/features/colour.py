"""Colour: packed PCL/ROS colours and sRGB -> CIELAB a*, b* (features a1, a2) and L* (l1).

Packed colours (0xAARRGGBB in a float32 ``rgb`` or uint32 ``rgba`` field) are bits,
reinterpreted, never converted or tested with isfinite.  CIELAB is true CIELAB (D65,
sRGB companding; a*, b* roughly in [-128, 127]); the numba kernel :func:`lab_ab` and
:func:`rgb_to_ab` agree to about 1e-13.  Details: docs/design/features.md.
"""

from __future__ import annotations

import sys

import numpy as np
from numba import njit

#: Linear sRGB -> CIE XYZ (D65) matrix (IEC 61966-2-1, Lindbloom's digits).
SRGB_TO_XYZ = np.array(
    [
        [0.4124564, 0.3575761, 0.1804375],
        [0.2126729, 0.7151522, 0.0721750],
        [0.0193339, 0.1191920, 0.9503041],
    ]
)
#: D65 reference white (X, Y, Z) ~ (0.95047, 1.0, 1.08883): the matrix row sums, so that
#: sRGB white maps to a* = b* = 0 exactly.
D65_WHITE = SRGB_TO_XYZ.sum(axis=1)
#: XYZ / white, folded into one matrix.
M_LAB = SRGB_TO_XYZ / D65_WHITE[:, None]
#: Byte layout of a packed colour word, by byte order: (offset of R, step to G and to B).
#: Little-endian words are the bytes B, G, R, A; big-endian ones A, R, G, B.
RGB_BYTES = {'<': (2, -1), '>': (1, 1)}
_NATIVE_BIG = sys.byteorder == 'big'


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """Inverse sRGB companding of values in [0, 1]."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


#: uint8 sRGB value -> linear intensity in [0, 1].
LINEAR_LUT = srgb_to_linear(np.arange(256) / 255.0)
#: cbrt(k / 1024), k = 0..1024: initial guess of the fast cube root (XYZ/white is in [0, 1]).
CBRT_LUT = np.cbrt(np.arange(1025) / 1024.0)


# ------------------------------------------------------------------------------ packing


def _byte_order(dt: np.dtype) -> str:
    if dt.byteorder == '=':
        return '>' if _NATIVE_BIG else '<'
    return '<' if dt.byteorder == '|' else dt.byteorder


def unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 R, G, B of packed 0x??RRGGBB words (float32 ``rgb`` or (u)int32 ``rgba``).

    The bits are reinterpreted, never converted: a float32 ``rgb`` and a uint32 ``rgba``
    of the same bits give the same colour; the top byte (alpha) is ignored.  Either byte
    order.  Raises ValueError for any other dtype.
    """
    v = np.asarray(packed)
    if v.dtype.kind not in 'fiu' or v.dtype.itemsize != 4:
        raise ValueError(
            f'packed colours must be float32, uint32 or int32, got {v.dtype} '
            '(do not cast packed floats: the bits are the colour)'
        )
    u = v.view(np.dtype(_byte_order(v.dtype) + 'u4'))
    out = np.empty(v.shape + (3,), np.uint8)
    out[..., 0] = (u >> 16) & 0xFF
    out[..., 1] = (u >> 8) & 0xFF
    out[..., 2] = u & 0xFF
    return out


def as_uint8_colours(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 of colours given as uint8 or integers in 0..255 (ValueError otherwise)."""
    c = np.asarray(rgb)
    if c.ndim == 0 or c.shape[-1] != 3:
        raise ValueError(f'colours must have shape (..., 3), got {c.shape}')
    if c.dtype == np.uint8:
        return c
    if c.dtype.kind not in 'iu':
        raise ValueError(f'colours must be integers 0..255 (uint8), got {c.dtype}')
    if c.size and (c.min() < 0 or c.max() > 255):
        raise ValueError(f'colours must be in 0..255, got {c.min()}..{c.max()}')
    return c.astype(np.uint8)


def pack_rgb(rgb: np.ndarray, alpha: int = 0) -> np.ndarray:
    """uint32 0xAARRGGBB (alpha 0 by default) of (..., 3) R, G, B in 0..255.

    ``pack_rgb(rgb).view(np.float32)`` is the packed float32 ``rgb`` of PCL/ROS.
    """
    c = as_uint8_colours(rgb)
    if not 0 <= int(alpha) <= 255:
        raise ValueError(f'alpha must be in 0..255, got {alpha}')
    c = c.astype(np.uint32)
    return (
        (np.uint32(alpha) << np.uint32(24))
        | (c[..., 0] << np.uint32(16))
        | (c[..., 1] << np.uint32(8))
        | c[..., 2]
    ).astype(np.uint32)


@njit(cache=True, inline='always')
def unpack_word(u):
    """(R, G, B) of one packed colour word (uint32 0x??RRGGBB)."""
    return (u >> 16) & 0xFF, (u >> 8) & 0xFF, u & 0xFF


# ------------------------------------------------------------------------------ CIELAB


def _linear_rgb(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.ndim != 2 or rgb.shape[1] != 3:
        raise ValueError(f'rgb must have shape (N, 3), got {rgb.shape}')
    if rgb.dtype == np.uint8:
        return LINEAR_LUT[rgb]
    if np.issubdtype(rgb.dtype, np.floating):
        return srgb_to_linear(np.clip(rgb, 0.0, 1.0))
    raise ValueError(f'rgb must be uint8 or float in [0, 1], got {rgb.dtype}')


def _lab_f(t: np.ndarray) -> np.ndarray:
    eps = (6.0 / 29.0) ** 3
    return np.where(t > eps, np.cbrt(t), t / (3.0 * (6.0 / 29.0) ** 2) + 4.0 / 29.0)


def rgb_to_ab(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) sRGB (uint8, or float in [0, 1]) -> (N, 2) float32 CIELAB (a*, b*), D65.

    True CIELAB units (a*, b* roughly in [-128, 127]); NaN colour gives NaN.
    """
    rgb = np.asarray(rgb)
    if rgb.dtype == np.uint8 and rgb.ndim == 2 and rgb.shape[1] == 3:
        out = np.empty((rgb.shape[0], 2), dtype=np.float32)
        rgb8_to_ab(rgb, LINEAR_LUT, CBRT_LUT, M_LAB, out)
        return out
    lin = _linear_rgb(rgb)
    f = _lab_f(lin @ M_LAB.T)
    out = np.empty((lin.shape[0], 2), dtype=np.float32)
    out[:, 0] = 500.0 * (f[:, 0] - f[:, 1])
    out[:, 1] = 200.0 * (f[:, 1] - f[:, 2])
    return out


@njit(cache=True, inline='always')
def fast_cbrt(t, table):
    """Cube root of t > 0.008: table guess + two Halley steps (~1e-15 rel.; libm is slower)."""
    k = int(t * 1024.0 + 0.5)
    if k > 1024:
        k = 1024
    y = table[k]
    for _ in range(2):
        y3 = y * y * y
        y = y * (y3 + 2.0 * t) / (2.0 * y3 + t)
    return y


@njit(cache=True, inline='always')
def lab_lab(lr, lg, lb, cbrt_lut, m_lab):
    """Linear RGB -> (L*, a*, b*) (the one CIELAB conversion of the kernels)."""
    eps = (6.0 / 29.0) ** 3
    k = 1.0 / (3.0 * (6.0 / 29.0) ** 2)
    c0 = 4.0 / 29.0
    fx = m_lab[0, 0] * lr + m_lab[0, 1] * lg + m_lab[0, 2] * lb
    fy = m_lab[1, 0] * lr + m_lab[1, 1] * lg + m_lab[1, 2] * lb
    fz = m_lab[2, 0] * lr + m_lab[2, 1] * lg + m_lab[2, 2] * lb
    fx = fast_cbrt(fx, cbrt_lut) if fx > eps else fx * k + c0
    fy = fast_cbrt(fy, cbrt_lut) if fy > eps else fy * k + c0
    fz = fast_cbrt(fz, cbrt_lut) if fz > eps else fz * k + c0
    return 116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)


@njit(cache=True, inline='always')
def lab_ab(lr, lg, lb, cbrt_lut, m_lab):
    """Linear RGB -> (a*, b*): :func:`lab_lab` without L*."""
    _, a, b = lab_lab(lr, lg, lb, cbrt_lut, m_lab)
    return a, b


def rgb_to_lightness(rgb: np.ndarray) -> np.ndarray:
    """(N, 3) sRGB (uint8, or float in [0, 1]) -> (N,) float32 CIELAB L* (0..100), D65."""
    lin = _linear_rgb(np.asarray(rgb))
    y = lin @ M_LAB[1]
    return (116.0 * _lab_f(y) - 16.0).astype(np.float32)


@njit(cache=True)
def rgb8_to_ab(rgb, lut, cbrt_lut, m_lab, out):
    for i in range(rgb.shape[0]):
        a, b = lab_ab(lut[rgb[i, 0]], lut[rgb[i, 1]], lut[rgb[i, 2]], cbrt_lut, m_lab)
        out[i, 0] = a
        out[i, 1] = b


def colour_layout(rgb: np.ndarray | None, n: int) -> tuple[int, np.ndarray, np.ndarray]:
    """(mode, packed (n,) uint32, rgb8 (n, 3) uint8) of a cloud's colour for n points.

    mode 0: no colour (``rgb`` None), 1: packed float32 ``rgb`` / uint32 ``rgba``
    (0x??RRGGBB), 2: (..., 3) uint8 R, G, B; the unused array is a 1-row placeholder.
    ValueError on another dtype or a count other than ``n``.
    """
    u = np.zeros(1, dtype=np.uint32)
    rgb8 = np.zeros((1, 3), dtype=np.uint8)
    if rgb is None:
        return 0, u, rgb8
    c = np.asarray(rgb)
    if c.dtype == np.uint8 and c.shape[-1:] == (3,):
        rgb8, mode = c.reshape(-1, 3), 2
        n_col = rgb8.shape[0]
    elif c.dtype in (np.float32, np.uint32, np.int32):
        u, mode = c.view(np.uint32).reshape(-1), 1
        n_col = u.shape[0]
    else:
        raise ValueError(
            f'colour must be packed float32 rgb / uint32 rgba or (N, 3) uint8, '
            f'got {c.dtype} {c.shape}'
        )
    if n_col != n:
        raise ValueError(f'colour has {n_col} values for {n} points')
    return mode, u, rgb8
