"""Benchmark of the rolling grid on a long walk: memory and time per cloud after L metres.

Drives the feature grid, the learner's pairing and the costmap core along the simulator's
``long_walk`` in one process; time per cloud (first and last 100), grid memory, resident
size [MB], and what a sparse map of every seen tile would take.
Specification: docs/design/benchmarks.md.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from terrain_som.apps.bench import report

#: Side of a tile of the sparse-map alternative [cells] (6.4 m at 0.1 m).
TILE_CELLS = 64
#: Bytes per cell of the feature statistics (16 float64).
STAT_BYTES = 128


def rss_mb() -> float:
    """Resident set size of this process [MB] (Linux /proc; NaN elsewhere)."""
    try:
        for line in Path('/proc/self/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


@dataclass
class WalkResult:
    """Figures of one walk (times in ms, memory in MB, distances in m)."""

    length_m: float = 0.0
    clouds: int = 0
    final_xy: tuple[float, float] = (0.0, 0.0)
    grid_origin: tuple[float, float] = (0.0, 0.0)
    grid_moves: int = 0
    cloud_ms_first: float = math.nan  # median over the first 100 clouds
    cloud_ms_last: float = math.nan  # median over the last 100 clouds
    cloud_ms_p95_last: float = math.nan
    cloud_ms_max: float = math.nan
    move_ms_median: float = math.nan  # a re-centring of the feature grid alone
    features_ms: float = math.nan  # descriptors of the whole grid (a features publication)
    costmap_ms: float = math.nan  # last TerrainMap.update
    plan_ms: float = math.nan
    grid_mb: float = 0.0  # feature statistics
    pairing_mb: float = 0.0
    rss_mb_start: float = math.nan
    rss_mb_end: float = math.nan
    cells_with_features_end: int = 0
    costmap_cells_end: int = 0
    descriptors_last_cycle: int = 0
    cycles_with_descriptors: int = 0
    cycles: int = 0
    path_cells: int = 0
    path_ok: bool = False
    seen_cells_total: int = 0  # distinct cells that got points over the walk
    seen_tiles_total: int = 0
    tile_map_mb: float = 0.0  # what a sparse map keeping every seen tile would hold
    rss_samples: list = field(default_factory=list)  # (m walked, MB)


def _trained_prototypes(seed: int) -> np.ndarray:
    from terrain_som.core.som import SelfOrganizingMap
    from terrain_som.sim.scenarios import generate_trails

    ds = generate_trails(seed, n_trail=700, n_test=0, n_test_labelled=0)
    return SelfOrganizingMap(10, 10, 8, seed=seed).fit(ds.T, epochs=100).prototype_grid


def run_walk(
    length: float = 500.0,
    step: float = 0.25,
    costmap_every: int = 20,
    seed: int = 0,
    progress: bool = True,
    points: int = 19200,
    pose_step: float = 0.05,
) -> WalkResult:
    """Walk ``length`` [m] with a cloud of ``points`` every ``step`` [m]; return the figures.

    Poses every ``pose_step`` [m]; the costmap is updated every ``costmap_every`` clouds.
    """
    from tqdm import tqdm

    from terrain_som.core.costmap_window import TerrainMap
    from terrain_som.core.features import FeatureGrid
    from terrain_som.core.features.cloud import from_array, to_array
    from terrain_som.core.grid import GridGeometry, RollingWindow
    from terrain_som.core.learning.pairing import Pairing
    from terrain_som.core.planner import plan
    from terrain_som.sim.long_walk import LongWalk

    res = WalkResult(length_m=float(length))
    geo = GridGeometry.from_extent(0.1, (40.0, 40.0), (-20.0, -20.0))
    grid = FeatureGrid.from_geometry(geo, min_points=8)
    window = RollingWindow(geo, 10.0)
    pairing = Pairing(geo, footprint_radius=0.15, max_cells_per_cycle=20, seed=seed)
    pair_window = RollingWindow(geo, 10.0)
    tmap = TerrainMap(geo, recentre_margin=10.0)
    tmap.observe_model(_trained_prototypes(seed), checksum=0)
    walk = LongWalk(length, seed=seed)
    rng = np.random.default_rng([seed, 17])
    speed = 0.2  # m/s, so a 10 s gait cycle covers 2 m
    times, moves = [], []
    # the alternative's bookkeeping: a bitmap of the cells seen over the walk's extent
    lo = walk.corners.min(axis=0) - 25.0
    span = walk.corners.max(axis=0) + 25.0 - lo
    seen = np.zeros((int(span[1] / 0.1) + 1, int(span[0] / 0.1) + 1), dtype=bool)
    next_cycle = 10.0
    poses = list(walk.poses(pose_step))
    xyz, rgb, T = walk.cloud(poses[0], rng, points)
    grid.integrate_cloud(xyz, rgb, transform=T, max_range=3.0)  # warm-up (numba)
    grid.reset()
    res.rss_mb_start = rss_mb()
    every = max(1, int(round(step / pose_step)))
    bar = tqdm(total=len(poses), unit='pose', desc='walk', disable=not progress, mininterval=1.0)
    for i, p in enumerate(poses):
        t = p.s / speed
        if pair_window.update(p.x, p.y) is not None:
            pairing.move_to(pair_window.geometry)
        pairing.observe_pose(t, p.x, p.y)
        tmap.observe_pose(p.x, p.y)
        if t >= next_cycle:
            X = pairing.form_descriptors(
                next_cycle - 10.0, next_cycle, *walk.costs_at(p.x, p.y, rng)
            )
            res.cycles += 1
            res.cycles_with_descriptors += int(len(X) > 0)
            res.descriptors_last_cycle = len(X)
            next_cycle += 10.0
        if i % every:
            bar.update(1)
            continue
        xyz, rgb, T = walk.cloud(p, rng, points)
        t0 = time.perf_counter()
        if window.update(p.x, p.y) is not None:
            tm = time.perf_counter()
            grid.move_to(window.geometry)
            moves.append(time.perf_counter() - tm)
        grid.integrate_cloud(xyz, rgb, transform=T, max_range=3.0)
        times.append(time.perf_counter() - t0)
        res.clouds += 1
        # the alternative's bookkeeping (not timed): global cells and tiles seen
        world = xyz.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        cells = np.floor((world[:, :2] - lo) / 0.1).astype(np.int64)
        seen[cells[:, 1], cells[:, 0]] = True
        if res.clouds % 4 == 0:  # a features publication every metre
            tf = time.perf_counter()
            arr = to_array(grid.descriptors())
            res.features_ms = 1e3 * (time.perf_counter() - tf)
            # as the learner node does: cells by map coordinates on its own window
            pairing.observe_features(from_array(arr, pairing.geometry))
            tmap.observe_features(arr)
        if res.clouds % costmap_every == 0:
            tc = time.perf_counter()
            products = tmap.update()
            res.costmap_ms = 1e3 * (time.perf_counter() - tc)
            res.costmap_cells_end = int((products.occupancy >= 0).sum())
        if res.clouds % 200 == 0:
            res.rss_samples.append((round(p.s, 1), round(rss_mb(), 1)))
        bar.update(1)
    bar.close()
    last = poses[-1]
    res.final_xy = (last.x, last.y)
    res.grid_origin = grid.geometry.origin
    res.grid_moves = window.moves
    ms = 1e3 * np.asarray(times)
    res.cloud_ms_first = float(np.median(ms[:100]))
    res.cloud_ms_last = float(np.median(ms[-100:]))
    res.cloud_ms_p95_last = float(np.percentile(ms[-100:], 95))
    res.cloud_ms_max = float(ms.max())
    res.move_ms_median = float(1e3 * np.median(moves)) if moves else math.nan
    fs = grid.descriptors()
    res.cells_with_features_end = len(fs)
    tmap.observe_features(to_array(fs))
    tc = time.perf_counter()
    products = tmap.update()
    res.costmap_ms = 1e3 * (time.perf_counter() - tc)
    res.costmap_cells_end = int((products.occupancy >= 0).sum())
    # a path from the robot to a seen cell 2 m ahead, on the published values
    cost = tmap.scale.from_occupancy(products.occupancy)
    g = products.geometry
    start = g.cell(last.x, last.y)
    goal = g.cell(last.x + 2.0 * math.cos(last.yaw), last.y + 2.0 * math.sin(last.yaw))
    tp = time.perf_counter()
    result = plan(cost, start, goal, resolution=g.resolution)
    res.plan_ms = 1e3 * (time.perf_counter() - tp)
    res.path_ok, res.path_cells = result.ok, len(result.cells)
    res.grid_mb = grid.nbytes / 1e6
    res.pairing_mb = pairing.nbytes / 1e6
    res.rss_mb_end = rss_mb()
    rows, cols = np.nonzero(seen)
    res.seen_cells_total = int(rows.size)
    tiles = np.unique((rows // TILE_CELLS) * 1_000_000 + cols // TILE_CELLS)
    res.seen_tiles_total = int(tiles.size)
    res.tile_map_mb = tiles.size * TILE_CELLS * TILE_CELLS * STAT_BYTES / 1e6
    return res


def markdown(r: WalkResult) -> str:
    """Markdown table of a walk's figures."""
    rows = [
        (
            'walk',
            f'{r.length_m:.0f} m, {r.clouds} clouds, ends at '
            f'({r.final_xy[0]:.0f}, {r.final_xy[1]:.0f}) m',
        ),
        (
            'grid re-centrings',
            f'{r.grid_moves} (origin now ({r.grid_origin[0]:.1f}, {r.grid_origin[1]:.1f}) m)',
        ),
        (
            'time per cloud, first / last 100 (median)',
            f'{r.cloud_ms_first:.2f} / '
            f'{r.cloud_ms_last:.2f} ms (p95 last {r.cloud_ms_p95_last:.2f} ms)',
        ),
        (
            'largest cloud',
            f'{r.cloud_ms_max:.1f} ms; a re-centring of the feature grid '
            f'{r.move_ms_median:.1f} ms',
        ),
        (
            'features of the whole grid / costmap update / plan',
            f'{r.features_ms:.0f} / {r.costmap_ms:.0f} / {r.plan_ms:.0f} ms',
        ),
        (
            'memory: feature grid + pairing grid',
            f'{r.grid_mb:.1f} + {r.pairing_mb:.1f} MB (fixed by the window)',
        ),
        (
            'resident size after the first cloud / at the end',
            f'{r.rss_mb_start:.0f} / {r.rss_mb_end:.0f} MB (every 200 clouds: '
            + ', '.join(f'{mb:.0f}' for _, mb in r.rss_samples)
            + ')',
        ),
        (
            'at the end',
            f'{r.cells_with_features_end} cells with features, '
            f'{r.costmap_cells_end} costmap cells, {r.descriptors_last_cycle} descriptors in the '
            f'last gait cycle ({r.cycles_with_descriptors} of {r.cycles} cycles paired), path '
            f'{"of " + str(r.path_cells) + " cells" if r.path_ok else "not found"}',
        ),
        (
            'sparse-tile alternative',
            f'{r.seen_cells_total} cells seen in {r.seen_tiles_total} '
            f'tiles of 6.4 m: {r.tile_map_mb:.0f} MB to keep them all',
        ),
    ]
    out = ['| figure | value |', '|---|---|']
    out += [f'| {a} | {b} |' for a, b in rows]
    return '\n'.join(out)


def main(argv: list[str] | None = None) -> int:
    """Command line of ``terrain_som bench walk``; prints the table (and JSON with --json)."""
    parser = argparse.ArgumentParser(prog='terrain_som bench walk')
    parser.add_argument('--length', type=float, default=500.0, help='walk length [m]')
    parser.add_argument('--step', type=float, default=0.25, help='metres between clouds')
    parser.add_argument('--points', type=int, default=19200, help='points per cloud')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--json', help='also write the figures to this JSON file')
    args = parser.parse_args(argv)
    r = run_walk(args.length, args.step, seed=args.seed, points=args.points)
    return report(markdown(r), asdict(r), args.json)


if __name__ == '__main__':  # pragma: no cover
    raise SystemExit(main())
