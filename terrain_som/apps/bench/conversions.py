"""Benchmark of terrain_som.ros.conversions on camera-sized messages (target: well under 5 ms).

Times (median of ``--runs`` repetitions, ms) the conversions the nodes run per message:
a 640x480 point_step-32 cloud (depth_image_proc layout, x y z pad rgb pad) that went
through ``serialize_message``/``deserialize_message`` like every received message, the
writer side, a 1000x1000 OccupancyGrid both ways and a 20x20x5 SOM Float32MultiArray.
The rclpy (de)serialization itself is listed for comparison: it is not ours to speed up.
"""

from __future__ import annotations

import argparse

import numpy as np

from terrain_som.apps.bench import median_ms

TARGET_MS = 5.0


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print a Markdown table; return 0."""
    parser = argparse.ArgumentParser(
        prog='terrain_som bench conversions', description=__doc__.splitlines()[0]
    )
    parser.add_argument('--runs', type=int, default=21, help='repetitions per case')
    parser.add_argument('--width', type=int, default=640)
    parser.add_argument('--height', type=int, default=480)
    args = parser.parse_args(argv)

    from nav_msgs.msg import OccupancyGrid
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import PointCloud2

    from terrain_som.ros import conversions as cv
    from terrain_som.ros import pointcloud as pc

    h, w, runs = args.height, args.width, args.runs
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-2.0, 2.0, (h, w, 3)).astype(np.float32)
    xyz[rng.random((h, w)) < 0.1] = np.nan
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    cloud = pc.xyz_rgb_to_pointcloud2(xyz, rgb, 'camera', 1.0, point_step=32)
    raw = serialize_message(cloud)
    received = deserialize_message(raw, PointCloud2)
    structured = pc.pointcloud2_to_array(received).copy()

    grid = rng.integers(-1, 101, (1000, 1000)).astype(np.int8)
    grid_msg = deserialize_message(
        serialize_message(cv.array_to_occupancy_grid(grid, 0.05, (0.0, 0.0))), OccupancyGrid
    )
    model = rng.random((20, 20, 5)).astype(np.float32)
    model_msg = cv.array_to_multiarray(model, ('rows', 'cols', 'dim'))

    mb = len(raw) / 1e6
    rows: list[tuple[str, float, bool]] = [
        (
            f'pointcloud2_to_array {w}x{h} ps32 (view)',
            median_ms(lambda: pc.pointcloud2_to_array(received), runs),
            True,
        ),
        (
            f'cloud_xyz_rgb {w}x{h} ps32 -> (N,3) f4 + (N,3) u8',
            median_ms(lambda: pc.cloud_xyz_rgb(received), runs),
            True,
        ),
        (
            f'array_to_pointcloud2 {w}x{h} ps32',
            median_ms(lambda: pc.array_to_pointcloud2(structured, 'camera', 1.0), runs),
            True,
        ),
        (
            f'xyz_rgb_to_pointcloud2 {w}x{h} ps32',
            median_ms(
                lambda: pc.xyz_rgb_to_pointcloud2(xyz, rgb, 'camera', 1.0, point_step=32), runs
            ),
            True,
        ),
        (
            'occupancy_grid_to_array 1000x1000 (view)',
            median_ms(lambda: cv.occupancy_grid_to_array(grid_msg), runs),
            True,
        ),
        (
            'array_to_occupancy_grid 1000x1000',
            median_ms(lambda: cv.array_to_occupancy_grid(grid, 0.05, (0.0, 0.0)), runs),
            True,
        ),
        (
            'multiarray_to_array 20x20x5 (view)',
            median_ms(lambda: cv.multiarray_to_array(model_msg), runs),
            True,
        ),
        (
            'array_to_multiarray 20x20x5',
            median_ms(lambda: cv.array_to_multiarray(model, ('rows', 'cols', 'dim')), runs),
            True,
        ),
        (
            f'(rclpy) deserialize_message cloud {mb:.1f} MB',
            median_ms(lambda: deserialize_message(raw, PointCloud2), runs),
            False,
        ),
        (
            f'(rclpy) serialize_message cloud {mb:.1f} MB',
            median_ms(lambda: serialize_message(cloud), max(3, runs // 4)),
            False,
        ),
    ]
    print(f'conversions benchmark: median of {runs} runs, target < {TARGET_MS:.0f} ms\n')
    print('| case | median ms | vs 5 ms target |')
    print('|---|---:|---|')
    for name, ms, ours in rows:
        verdict = ('ok' if ms < TARGET_MS else 'SLOW') if ours else '(not ours)'
        print(f'| {name} | {ms:.3f} | {verdict} |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
