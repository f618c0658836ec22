"""Test helper: one real RGB-D frame re-packed as each RGB-D driver lays out PointCloud2.

The layouts are those of the fixtures README's table (``DRIVER_LAYOUTS`` in
``terrain_som.ros.pointcloud``), plus PCL's PointXYZRGBA (uint32 ``rgba``):

- ``depth_image_proc``: point_step 32, float32 ``rgb`` at 16, alpha 0, organised, NaN;
- ``realsense``: point_step 20, ``rgb`` at 16, alpha 0, only the valid points (height 1,
  dense);
- ``realsense_ordered``: point_step 20, ``rgb`` at 16, organised, invalid points (0, 0, 0);
- ``zed``: point_step 16, ``rgb`` at 12, alpha 255 (the float is a NaN bit pattern),
  organised, NaN;
- ``pcl_rgba``: point_step 32, uint32 ``rgba`` at 16, alpha 255, organised, NaN.
"""

from __future__ import annotations

import numpy as np
from fixtures import fixture

#: layout -> (point_step, colour offset, colour field, alpha, invalid points)
LAYOUTS: dict[str, tuple[int, int, str, int, str]] = {
    'depth_image_proc': (32, 16, 'rgb', 0, 'nan'),
    'realsense': (20, 16, 'rgb', 0, 'dropped'),
    'realsense_ordered': (20, 16, 'rgb', 0, 'zero'),
    'zed': (16, 12, 'rgb', 255, 'nan'),
    'pcl_rgba': (32, 16, 'rgba', 255, 'nan'),
}


def load_frame(name: str = 'kinect_frame_0') -> tuple[np.ndarray, np.ndarray] | None:
    """(xyz (480, 640, 3) float32 [m], rgba words (480, 640) uint32) of a fixture frame."""
    path = fixture('pointclouds', f'{name}.npz')
    if path is None:
        return None
    with np.load(path) as z:
        return z['xyz'].astype(np.float32), z['rgba'].astype(np.uint32)


def pack(xyz: np.ndarray, words: np.ndarray, layout: str) -> np.ndarray:
    """Structured array (H, W) or (N,) of the frame in ``layout`` (the bytes a driver sends)."""
    step, off, field, alpha, invalid = LAYOUTS[layout]
    xyz = np.asarray(xyz, np.float32)
    words = (np.asarray(words, np.uint32) & np.uint32(0x00FFFFFF)) | np.uint32(alpha << 24)
    bad = ~np.isfinite(xyz).all(axis=-1)
    if invalid == 'dropped':
        xyz, words = xyz[~bad], words[~bad]
    elif invalid == 'zero':
        xyz = np.where(bad[..., None], np.float32(0.0), xyz)
    raw = np.zeros(xyz.shape[:-1] + (step,), np.uint8)
    raw[..., 0:12] = xyz.view(np.uint8).reshape(xyz.shape[:-1] + (12,))
    raw[..., off : off + 4] = words[..., None].view(np.uint8)
    dtype = np.dtype(
        {
            'names': ['x', 'y', 'z', field],
            'formats': ['<f4', '<f4', '<f4', '<f4' if field == 'rgb' else '<u4'],
            'offsets': [0, 4, 8, off],
            'itemsize': step,
        }
    )
    return raw.view(dtype).reshape(raw.shape[:-1])


def driver_cloud(xyz: np.ndarray, words: np.ndarray, layout: str, frame_id: str, stamp):
    """PointCloud2 of the frame as ``layout`` lays it out (is_dense as the driver sets it)."""
    from terrain_som.ros.pointcloud import array_to_pointcloud2

    arr = pack(xyz, words, layout)
    return array_to_pointcloud2(arr, frame_id, stamp, is_dense=LAYOUTS[layout][4] != 'nan')
