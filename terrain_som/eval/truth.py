"""The simulator's ground truth on a costmap grid: true terrain and true c1 per cell.

Read from a simulated bag's ``ground_truth.json`` sidecar (its ``layout``: labels on
the simulator's grid) and resampled to the grid a costmap node predicts on (odom frame,
m), so that a prediction can be scored cell by cell against Table 1.
"""

from __future__ import annotations

import numpy as np

from terrain_som.core.grid import GridGeometry
from terrain_som.core.table1 import TABLE1, TERRAINS


class TruthGrid:
    """The yard's true terrain per cell and true c1 [W], resampled to the costmap grid."""

    def __init__(self, truth: dict, geometry: GridGeometry) -> None:
        lay = truth['layout']
        labels = np.asarray(lay['labels'], dtype=np.int16)
        layout = GridGeometry(lay['resolution'], lay['origin'], labels.shape)
        ny, nx = geometry.shape
        xs, ys = geometry.axis_centres()
        r, _, rin = layout.cell_of(np.full(ny, layout.origin[0]), ys)
        _, c, cin = layout.cell_of(xs, np.full(nx, layout.origin[1]))
        self.labels = np.full((ny, nx), -1, dtype=np.int16)
        self.labels[np.ix_(rin, cin)] = labels[np.ix_(r[rin], c[cin])]
        c1 = np.array([TABLE1[t].c1 for t in TERRAINS])
        self.c1 = np.where(self.labels >= 0, c1[np.clip(self.labels, 0, None)], np.nan)
        self.rows = np.flatnonzero(rin)
        self.cols = np.flatnonzero(cin)

    def interior(self, i: int) -> np.ndarray:
        """(ny, nx) bool: cells of terrain ``i`` with no other terrain in their 3 x 3 cells.

        Cells outside the yard (label -1) do not count as another terrain.
        """
        lab = np.pad(self.labels, 1, constant_values=-1)
        ny, nx = self.labels.shape
        out = self.labels == i
        for dy in (0, 1, 2):
            for dx in (0, 1, 2):
                n = lab[dy : dy + ny, dx : dx + nx]
                out &= (n == i) | (n < 0)
        return out

    def crop(self, a: np.ndarray) -> np.ndarray:
        """Cut a full-grid array down to the cells that cover the yard."""
        return a[self.rows[0] : self.rows[-1] + 1, self.cols[0] : self.cols[-1] + 1]
