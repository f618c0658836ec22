"""TypeKeeper: the terrain types of the learner's current model, numbered across refits.

Clustered on the prototypes in descriptor units, saved beside the model
(``terrain_types.json``) with the refit point they belong to.  docs/design/learner.md.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from terrain_som.core.atomic import write_atomic
from terrain_som.core.terrain_clustering import TerrainTypes, clustering_space, identify_types

logger = logging.getLogger(__name__)

#: File of the terrain types of the saved model, in the state directory.
TYPES_FILE = 'terrain_types.json'


class TypeKeeper:
    """The types of the current lattice and the prototypes they were found on.

    Not locked: the learner calls it under its lock, except :meth:`identify`.
    """

    def __init__(self, state_dir: Path, seed: int, n_nodes: int) -> None:
        self.path = Path(state_dir) / TYPES_FILE
        self.seed, self.n_nodes = int(seed), int(n_nodes)
        self.types: TerrainTypes | None = None
        #: The prototypes (descriptor units) the types were found on (None: not known).
        self.lattice: np.ndarray | None = None
        #: Clusterings that failed (one refit thread at a time calls :meth:`identify`).
        self.failures = 0

    def identify(
        self,
        prototypes: np.ndarray,
        previous: TerrainTypes | None,
        prev_protos: np.ndarray | None,
    ) -> TerrainTypes | None:
        """Cluster prototypes into types numbered as ``previous``; None if it fails (counted)."""
        try:
            return identify_types(prototypes, previous, prev_protos, seed=self.seed)
        except Exception:  # noqa: BLE001 - types are optional, learning goes on
            logger.exception('terrain-type clustering failed; keeping the previous types')
            self.failures += 1
            return None

    def reference(self, model: Any) -> tuple[TerrainTypes | None, np.ndarray | None]:
        """Return the types to number new ones after and their lattice (else ``model``'s)."""
        previous, protos = self.types, self.lattice
        if previous is not None and protos is None:
            protos = clustering_space(model)
        return previous, protos

    def adopt(self, types: TerrainTypes | None, lattice: np.ndarray | None, version: int) -> None:
        """Make ``types`` (found on ``lattice``) the current ones, stamped with ``version``."""
        self.types = None if types is None else dataclasses.replace(types, version=version)
        self.lattice = lattice

    def clear(self) -> None:
        """Forget the types (a reset)."""
        self.types = self.lattice = None

    def save(self, refit_point: int) -> None:
        """Write the types with the refit point they belong to (nothing without types)."""
        if self.types is None:
            return
        doc = {'refit_point': refit_point, 'terrain_types': self.types.to_dict()}
        write_atomic(self.path, json.dumps(doc).encode())

    def load(self, refit_point: int, version: int) -> None:
        """Reload the saved types if they belong to ``refit_point`` (> 0)."""
        try:
            doc = json.loads(self.path.read_text())
            if int(doc['refit_point']) != refit_point or refit_point <= 0:
                return
            types = TerrainTypes.from_dict(doc['terrain_types'], self.n_nodes)
        except (OSError, ValueError, KeyError, TypeError):
            return  # missing or damaged: cluster again
        self.types = dataclasses.replace(types, version=version)
