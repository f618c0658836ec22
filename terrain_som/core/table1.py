"""The seven terrain types of the paper and their reference traversal costs (Table 1).

The single place that holds Table 1 of Faigl and Prágr, in SI units (the paper prints
c2 and c3 times 100): c1 [W] mean power, c2 [m/s] mean forward velocity, c3 [rad^2]
roll variance, over one 10 s gait cycle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TerrainCost:
    """Reference cost of one terrain: means and standard deviations in SI units."""

    name: str
    c1: float  # mean power [W]
    c2: float  # mean forward velocity [m/s]
    c3: float  # roll variance [rad^2]
    sd_c1: float
    sd_c2: float
    sd_c3: float

    @property
    def mean(self) -> np.ndarray:
        """(c1, c2, c3) means [W, m/s, rad^2]."""
        return np.array([self.c1, self.c2, self.c3])

    @property
    def std(self) -> np.ndarray:
        """(c1, c2, c3) standard deviations [W, m/s, rad^2]."""
        return np.array([self.sd_c1, self.sd_c2, self.sd_c3])


def _row(
    name: str, c1: float, c2x100: float, c3x100: float, s1: float, s2x100: float, s3x100: float
) -> TerrainCost:
    return TerrainCost(
        name, c1, c2x100 / 100.0, c3x100 / 100.0, s1, s2x100 / 100.0, s3x100 / 100.0
    )


#: Table 1, in the paper's row order.  Keys are short identifiers.
TABLE1: dict[str, TerrainCost] = {
    # key: (name, c1, c2*100, c3*100, sd c1, sd c2*100, sd c3*100) as printed in the paper
    'black_fabric_floor': _row(
        'flat floor covered by black fabric', 13.2, 1.6, 2.2, 0.75, 0.57, 0.99
    ),
    'black_fabric_blocks': _row(
        'wooden blocks covered by black fabric', 11.0, 1.5, 2.2, 0.68, 0.62, 0.74
    ),
    'wooden_blocks': _row('wooden blocks', 11.1, 1.7, 2.2, 0.64, 0.68, 0.76),
    'turf_blocks': _row(
        'wooden blocks covered by artificial turf', 10.7, 1.6, 1.9, 0.54, 0.47, 0.68
    ),
    'flat_floor': _row('flat floor', 10.6, 2.3, 0.9, 0.85, 0.53, 0.22),
    'wooden_slope': _row('wooden sloped surface', 13.3, 1.9, 2.4, 0.77, 0.92, 1.12),
    'turf_floor': _row('flat floor covered by artificial turf', 10.6, 1.8, 1.0, 0.37, 0.65, 0.23),
}

#: Terrain identifiers in Table 1 order; a terrain's label index is its position here.
TERRAINS: tuple[str, ...] = tuple(TABLE1)

#: Terrains the paper calls hard to traverse (highest c1): black fabric floor, slope.
HARD_TERRAINS: tuple[str, ...] = ('black_fabric_floor', 'wooden_slope')


def terrain_index(name: str) -> int:
    """Label index of a terrain identifier (its row in Table 1)."""
    return TERRAINS.index(name)


def reference_means() -> np.ndarray:
    """(7, 3) array of Table 1 mean costs in SI units, rows in TERRAINS order."""
    return np.stack([TABLE1[t].mean for t in TERRAINS])


def reference_stds() -> np.ndarray:
    """(7, 3) array of Table 1 cost standard deviations in SI units."""
    return np.stack([TABLE1[t].std for t in TERRAINS])
