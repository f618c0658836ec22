"""Benchmark of integrating camera clouds into the feature grid (core.features.cells).

Target: a 640 x 480 cloud (point_step 32, from the message bytes) in <= 16 ms on one
core; also 320 x 240, unorganized and generic-path rows and the grid's feature
extraction. Specification: docs/design/benchmarks.md.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np
from numpy.lib.recfunctions import structured_to_unstructured

from terrain_som.apps.bench import median_ms
from terrain_som.core import features as ft
from terrain_som.core import poses

TARGET_MS = 16.0

#: PointCloud2 layout of the benchmark (point_step 32).
CLOUD_DTYPE = np.dtype(
    {
        'names': ['x', 'y', 'z', 'rgb'],
        'formats': ['<f4'] * 4,
        'offsets': [0, 4, 8, 16],
        'itemsize': 32,
    }
)


def synthetic_cloud(width: int, height: int, organized: bool = True, seed: int = 0) -> bytes:
    """Bytes of a camera cloud (optical frame: z forward) of textured ground."""
    rng = np.random.default_rng(seed)
    f = 0.8 * width  # ~64 deg horizontal field of view
    u, v = np.meshgrid(np.arange(width) - width / 2 + 0.5, np.arange(height) - height / 2 + 0.5)
    rays = np.stack([u / f, v / f, np.ones_like(u)], axis=-1)
    pitch = 0.6  # camera looks down; camera height 0.3 m above ground
    # ground plane in the optical frame: n . p = h with n = (0, cos, -sin) rotated by pitch
    n = np.array([0.0, np.cos(pitch), np.sin(pitch)])
    denom = rays @ n
    with np.errstate(divide='ignore', invalid='ignore'):
        depth = np.where(denom > 1e-3, 0.3 / denom, np.nan)
    depth[(depth > 4.0) | (rng.random(depth.shape) < 0.03)] = np.nan
    depth = depth + rng.normal(0, 0.002, depth.shape)
    xyz = rays * depth[..., None]
    arr = np.zeros((height, width), dtype=CLOUD_DTYPE)
    arr['x'], arr['y'], arr['z'] = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    col = rng.integers(0, 256, (height, width, 3), dtype=np.uint32)
    arr['rgb'] = ((col[..., 0] << 16) | (col[..., 1] << 8) | col[..., 2]).view(np.float32)
    arr = arr.reshape(-1)
    if not organized:
        arr = arr[np.isfinite(arr['z'])]
        arr = arr[rng.permutation(arr.shape[0])]
    return arr.tobytes()


def camera_pose() -> np.ndarray:
    """map_T_camera_optical: robot at (3, -2) yaw 0.4, camera 0.3 m up, optical axes."""
    map_t_base = poses.pose_matrix_xyz_rpy([3.0, -2.0, 0.0], [0.0, 0.0, 0.4])
    base_t_cam = poses.pose_matrix_xyz_rpy([0.1, 0.0, 0.3], [0.0, 0.6, 0.0])
    cam_t_optical = poses.pose_matrix_xyz_rpy([0, 0, 0], [-np.pi / 2, 0.0, -np.pi / 2])
    return poses.compose(map_t_base, base_t_cam, cam_t_optical)


def main(argv: list[str] | None = None) -> int:
    """Print the benchmark table; return 0."""
    ap = argparse.ArgumentParser(prog='terrain_som bench features', description=__doc__)
    ap.add_argument('--runs', type=int, default=15, help='timed runs per row (median)')
    args = ap.parse_args(argv)
    runs = max(5, args.runs)
    T = camera_pose()
    grid = ft.FeatureGrid()

    def fused(data: bytes) -> Callable[[], int]:
        def run() -> int:
            arr = np.frombuffer(data, dtype=CLOUD_DTYPE)
            xyz = structured_to_unstructured(arr[['x', 'y', 'z']], copy=False)
            return grid.integrate_cloud(xyz, arr['rgb'], transform=T)

        return run

    def generic(data: bytes) -> Callable[[], int]:
        t, q = poses.matrix_to_translation_quaternion(T)

        def run() -> int:
            arr = np.frombuffer(data, dtype=CLOUD_DTYPE)
            xyz = structured_to_unstructured(arr[['x', 'y', 'z']], copy=False)
            ab = ft.rgb_to_ab(ft.unpack_rgb(arr['rgb']))
            return grid.integrate(poses.transform_points(xyz, t, q), ab)

        return run

    clouds = [
        ('640x480 organized', synthetic_cloud(640, 480), fused),
        ('320x240 organized', synthetic_cloud(320, 240), fused),
        ('307200 unorganized', synthetic_cloud(640, 480, organized=False), fused),
        ('640x480 organized, generic path', synthetic_cloud(640, 480), generic),
    ]
    print(
        f'median of {runs} runs after warm-up; grid {grid.shape[1]} x {grid.shape[0]} cells '
        f'at {grid.resolution} m\n'
    )
    print('| cloud | points | ms/frame | frames/s |')
    print('|---|---:|---:|---:|')
    main_ms = None
    for name, data, path in clouds:
        n = len(data) // CLOUD_DTYPE.itemsize
        ms = median_ms(path(data), runs)
        if main_ms is None:
            main_ms = ms
        print(f'| {name} | {n} | {ms:.2f} | {1e3 / ms:.0f} |')
    ms_desc = median_ms(grid.descriptors, runs)
    ms_img = median_ms(grid.feature_image, runs)
    n_valid = len(grid.descriptors())
    print(f'| descriptors() of {n_valid} valid cells | - | {ms_desc:.2f} | - |')
    print(f'| feature_image() | - | {ms_img:.2f} | - |')
    verdict = 'meets' if main_ms <= TARGET_MS else 'MISSES'
    print(
        f'\n640x480 organized: {main_ms:.2f} ms/frame ({1e3 / main_ms:.0f} frames/s) '
        f'{verdict} the target of <= {TARGET_MS:.0f} ms/frame (>= 60 frames/s).'
    )
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
