"""The ``zigzag`` scenario: the 30 x 380 cell grid of the paper's Fig. 3, descriptors from T_all.

Flat floor with two 200 x 20 hard areas (black-fabric floor and wooden slope, overlapping
into a zig-zag) and patches of wooden blocks and black-fabric blocks; start (10, 0) and
goal (15, 379) as (row, col).  Each grid is filled with descriptors drawn at random from
T_all of the cell's true terrain.  See docs/design/sim.md.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from terrain_som.core.table1 import TERRAINS, terrain_index
from terrain_som.sim import SIM_VERSION
from terrain_som.sim.robot import CostModel
from terrain_som.sim.scenarios.trails import TrailsDataset, generate_trails
from terrain_som.sim.scenarios.walk import write_ground_truth

ZIGZAG_SHAPE = (30, 380)  # (rows, cols)
ZIGZAG_START = (10, 0)  # (row, col)
ZIGZAG_GOAL = (15, 379)
#: (terrain, row0, row1, col0, col1) rectangles painted in order on flat floor.
ZIGZAG_AREAS: tuple[tuple[str, int, int, int, int], ...] = (
    ('black_fabric_floor', 0, 20, 20, 220),
    ('wooden_slope', 10, 30, 160, 360),
    ('wooden_blocks', 22, 30, 40, 120),
    ('black_fabric_blocks', 0, 8, 250, 330),
)


def zigzag_terrain() -> np.ndarray:
    """(30, 380) int8 true terrain index of the Fig. 3-like grid."""
    grid = np.full(ZIGZAG_SHAPE, terrain_index('flat_floor'), dtype=np.int8)
    for t, r0, r1, c0, c1 in ZIGZAG_AREAS:
        grid[r0:r1, c0:c1] = terrain_index(t)
    return grid


def generate_zigzag(
    seed: int = 0, trails: TrailsDataset | None = None, n_grids: int = 20
) -> dict[str, np.ndarray]:
    """``n_grids`` descriptor grids (n, 30, 380, dim) float32 sampled from T_all per terrain.

    ``dim`` is the trail's (8 for the paper's descriptors); the cells drawn do not depend
    on it, so trails of two profiles of the same cells give the same grids.
    """
    if n_grids < 1:
        raise ValueError(f'n_grids must be >= 1, got {n_grids}')
    trails = trails if trails is not None else generate_trails(seed)
    terrain = zigzag_terrain()
    rng = np.random.default_rng([seed, 20])
    out = np.empty((n_grids,) + ZIGZAG_SHAPE + (trails.T.shape[1],), dtype=np.float32)
    for k in range(len(TERRAINS)):
        pool = trails.T[trails.T_labels == k]
        mask = terrain == k
        if not mask.any():
            continue
        if len(pool) == 0:
            raise ValueError(f'no T_all descriptors of terrain {TERRAINS[k]!r}')
        for g in range(n_grids):
            out[g][mask] = pool[rng.integers(0, len(pool), int(mask.sum()))]
    return {
        'descriptors': out,
        'terrain': terrain,
        'start': np.array(ZIGZAG_START),
        'goal': np.array(ZIGZAG_GOAL),
        'terrains': np.array(TERRAINS),
    }


def save_zigzag(out_dir: str | Path, zz: dict[str, np.ndarray], seed: int) -> list[Path]:
    """Write ``zigzag.npz`` and ``ground_truth.json`` (true terrain, costs) to ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / 'zigzag.npz', **zz)
    truth = {
        'format': 'terrain_som ground truth v1',
        'scenario': 'zigzag',
        'sim_version': SIM_VERSION,
        'seed': seed,
        'terrains': list(TERRAINS),
        'shape': list(ZIGZAG_SHAPE),
        'start_row_col': list(ZIGZAG_START),
        'goal_row_col': list(ZIGZAG_GOAL),
        'areas': [list(a) for a in ZIGZAG_AREAS],
        'terrain': zz['terrain'].tolist(),
        'cost_model': CostModel().describe(),
    }
    return [out / 'zigzag.npz', write_ground_truth(out / 'ground_truth.json', truth)]
