"""The costmap node's core: the predicted cost grid and the terrain-type grid of the window.

:class:`TerrainMap` keeps the latest cell features, SOM prototypes (descriptor units),
their terrain types and scaler (both matched to the prototypes by checksum), on a grid
that follows the robot (map frame, metres); :meth:`TerrainMap.update` gives
:class:`MapProducts`.  ROS-free; the node converts messages (docs/design/costmap.md).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from terrain_som.core.costmap import (
    CostGrid,
    CostGridPredictor,
    CostScale,
    PredictionSettings,
    smooth_cost_grid,
)
from terrain_som.core.descriptor import DescriptorProfile, get_profile
from terrain_som.core.features.cloud import feature_image, from_array
from terrain_som.core.grid import GridGeometry, RollingWindow
from terrain_som.core.terrain_clustering import TerrainTypes, cell_types


class ModelOutcome(enum.Enum):
    """What :meth:`TerrainMap.observe_model` / :meth:`TerrainMap.observe_model_info` did."""

    ACCEPTED = 'accepted'
    MALFORMED = 'malformed'  # wrong shape, not finite, or an unreadable description
    OTHER_MODEL = 'other_model'  # description of prototypes other than those in use


@dataclass(frozen=True)
class LegendEntry:
    """One terrain type: its number, mean c1 [W] of its prototypes, cells of it in the grid."""

    number: int
    mean_c1: float
    cells: int


@dataclass(frozen=True)
class MapProducts:
    """What one update gives, all on ``geometry`` (rows = y, cols = x, map frame).

    ``occupancy`` (ny, nx) int8 costmap values; ``types`` (ny, nx) int16 type number, -1
    unseen (None while the model has no types); ``legend`` one entry per type number in
    use, increasing.
    """

    geometry: GridGeometry
    grid: CostGrid
    occupancy: np.ndarray
    types: np.ndarray | None
    legend: tuple[LegendEntry, ...]


class TerrainMap:
    """Features + model -> cost grid and terrain-type grid on a grid that follows the robot.

    ``geometry`` is the initial grid; ``recentre_margin`` [m] (None: fixed grid) is the
    distance to an edge at which it re-centres on the robot; ``settings`` the
    :class:`~terrain_som.core.costmap.PredictionSettings` (default: their defaults).
    """

    def __init__(
        self,
        geometry: GridGeometry,
        recentre_margin: float | None = None,
        settings: PredictionSettings | None = None,
        profile: str | DescriptorProfile | None = None,
    ) -> None:
        #: The descriptor profile of the features and the model (default ``paper``).
        self.profile = get_profile(profile)
        margin = 0.0 if recentre_margin is None else recentre_margin
        self.window = RollingWindow(geometry, margin, recentre_margin is not None)
        self.settings: PredictionSettings | None = None
        self.configure(settings or PredictionSettings())
        self._features: np.ndarray | None = None  # latest features cloud (structured)
        self._prototypes: np.ndarray | None = None  # (M, profile.dim), descriptor units
        self._checksum: int | None = None
        self._scaler: tuple[np.ndarray, np.ndarray] | None = None  # of the model in use
        self._info_scaler: tuple[int, tuple[np.ndarray, np.ndarray]] | None = None
        self._types: TerrainTypes | None = None
        self._info_types: tuple[int, TerrainTypes] | None = None  # (checksum, types)
        self.dirty = False

    def configure(self, settings: PredictionSettings) -> bool:
        """Take the prediction settings (run-time changes); True if they changed."""
        if settings == self.settings:
            return False
        self.settings = settings
        self._predictor = CostGridPredictor(settings)
        self.dirty = True
        return True

    @property
    def scale(self) -> CostScale:
        """The OccupancyGrid scale in use."""
        return self.settings.scale

    @property
    def geometry(self) -> GridGeometry:
        """The grid now."""
        return self.window.geometry

    @property
    def ready(self) -> bool:
        """True once features and a model (with its scaler, if scaled) arrived."""
        return (
            self._features is not None
            and self._prototypes is not None
            and (self._scaler is not None or not self.profile.scaled)
        )

    @property
    def prototypes(self) -> np.ndarray | None:
        """(M, profile.dim) prototypes in use (descriptor units), or None."""
        return self._prototypes

    @property
    def terrain_types(self) -> TerrainTypes | None:
        """Types of the prototypes in use (None until a matching description arrived)."""
        return self._types

    def observe_pose(self, x: float, y: float) -> bool:
        """Follow the robot at (x, y) [m]; True when the grid moved (re-publish)."""
        moved = self.window.update(x, y) is not None
        self.dirty |= moved
        return moved

    def observe_features(self, points: np.ndarray) -> None:
        """Take the latest features cloud (FEATURE_CLOUD_DTYPE-like structured array).

        ValueError if it lacks fields; cells are placed on the grid at each update.
        """
        arr = np.asarray(points).reshape(-1)
        from_array(arr[:0], self.geometry)  # checks the fields
        missing = [f for f in self.profile.feature_fields if f not in (arr.dtype.names or ())]
        if missing:
            raise ValueError(
                f'features cloud lacks the fields {", ".join(missing)} of the descriptor '
                f'profile {self.profile.name!r} (is the feature node on another profile?)'
            )
        self._features = arr.copy()
        self.dirty = True

    def observe_model(self, prototypes: np.ndarray, checksum: int) -> ModelOutcome:
        """Take prototypes (rows, cols, profile.dim) and the checksum of their message."""
        p = np.asarray(prototypes)
        dim = self.profile.dim
        if p.ndim != 3 or p.shape[2] != dim or p.size == 0 or not np.isfinite(p).all():
            return ModelOutcome.MALFORMED
        self._prototypes = p.reshape(-1, dim).astype(np.float64)
        self._checksum = int(checksum)
        self._types = None
        self._scaler = None
        self._match_types()
        self._match_scaler()
        self.dirty = True
        return ModelOutcome.ACCEPTED

    def observe_model_info(self, info: dict[str, Any]) -> ModelOutcome:
        """Take a model description (``checksum``, ``terrain_types`` and ``scaler`` are used)."""
        try:
            checksum = int(info['checksum'])
            entry = info.get('terrain_types')
            types = None if entry is None else TerrainTypes.from_dict(entry)
            scaler = self._read_scaler(info.get('scaler'))
        except (KeyError, TypeError, ValueError):
            return ModelOutcome.MALFORMED
        self._info_types = None if types is None else (checksum, types)
        if scaler is not None:
            self._info_scaler = (checksum, scaler)
        matched = self._match_types()
        self._match_scaler()
        self.dirty = True
        if self._checksum is None or (types is None and scaler is None) or matched:
            return ModelOutcome.ACCEPTED  # (a description ahead of its model is kept)
        if checksum != self._checksum:
            return ModelOutcome.OTHER_MODEL  # kept: the model it describes may come next
        if types is None:
            return ModelOutcome.ACCEPTED  # this model's scaler
        return ModelOutcome.MALFORMED  # describes this model, but not its prototypes

    def _read_scaler(self, entry: Any) -> tuple[np.ndarray, np.ndarray] | None:
        """(centre, scale) (dim,) of a description's ``scaler``; None for an unscaled profile."""
        if not self.profile.scaled:
            return None
        if entry is None:
            raise ValueError('a scaled profile needs the scaler in the description')
        centre = np.asarray(entry['centre'], dtype=np.float64)
        scale = np.asarray(entry['scale'], dtype=np.float64)
        dim = self.profile.dim
        if centre.shape != (dim,) or scale.shape != (dim,):
            raise ValueError(f'scaler must have {dim} centres and scales')
        if not (np.isfinite(centre).all() and np.isfinite(scale).all() and (scale > 0).all()):
            raise ValueError('scaler must be finite with positive scales')
        return centre, scale

    def _match_scaler(self) -> None:
        if self._info_scaler is not None and self._info_scaler[0] == self._checksum:
            self._scaler = self._info_scaler[1]

    def _match_types(self) -> bool:
        if self._info_types is None or self._prototypes is None:
            return False
        checksum, types = self._info_types
        if checksum != self._checksum or types.labels.size != len(self._prototypes):
            return False
        self._types = types
        return True

    def feature_image(self) -> np.ndarray | None:
        """(ny, nx, n) features of the profile on the grid now (NaN unseen), or None."""
        if self._features is None:
            return None
        geometry = self.geometry
        return feature_image(from_array(self._features, geometry), geometry, self.profile)

    def update(self) -> MapProducts | None:
        """Predict the grid now (None until features and a model arrived); clears ``dirty``."""
        if not self.ready:
            return None
        self.dirty = False
        geometry = self.geometry
        image = self.feature_image()
        table = self._prototypes
        if self._scaler is not None:  # features scaled, costs in their units
            centre, scale = self._scaler
            nf = self.profile.n_features
            image = (image.astype(np.float64) - centre[:nf]) / scale[:nf]
            table = table.copy()
            table[:, :nf] = (table[:, :nf] - centre[:nf]) / scale[:nf]
        k = min(self.settings.k, len(table))
        if k != self._predictor.settings.k:  # fewer prototypes than k (or back to k)
            self._predictor = CostGridPredictor(replace(self.settings, k=k))
        grid = smooth_cost_grid(self._predictor.predict(image, table), self.settings)
        types, legend = None, ()
        if self._types is not None:
            types = cell_types(image, table, self._types.labels)
            counts = np.bincount(types[types >= 0].ravel(), minlength=1)
            legend = tuple(
                LegendEntry(n, self._types.mean_c1[n], int(counts[n]) if n < len(counts) else 0)
                for n in self._types.numbers
            )
        return MapProducts(geometry, grid, grid.occupancy(self.scale), types, legend)
