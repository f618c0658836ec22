"""The learner's state directory: the trail, the model and what ties them together.

``trail.bin`` (the trail, :class:`terrain_som.core.learning.trail.TrailStore`),
``model.npz`` (the SOM engine's atomic save) and ``learner.json`` (how many trail
records the model holds, which refit point it is based on, the SHA-256 of the model file
and the hyper-parameters; written atomically after the model).  A saved model is used
only when learner.json describes exactly that file and the same hyper-parameters, and it
does not claim more records than the trail holds; otherwise the learner rebuilds it from
the trail.  A model file that does not load is moved aside, never deleted.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from terrain_som.core.atomic import fsync_dir, set_aside, timestamped_path, write_atomic

logger = logging.getLogger(__name__)


def log_owner(state_dir: str | os.PathLike) -> str:
    """Return the ``owner`` of a learner's log records: its state directory, absolute."""
    return str(Path(os.path.expanduser(state_dir)).resolve())


TRAIL_FILE = 'trail.bin'
MODEL_FILE = 'model.npz'
META_FILE = 'learner.json'
META_VERSION = 1


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


class StateDirectory:
    """Paths of a learner's state and the rules for trusting a saved model.

    ``hyper`` are the learning hyper-parameters a saved model must have been made with;
    ``som_class`` loads the model file.
    """

    def __init__(self, path: str | os.PathLike, som_class: Any, hyper: dict[str, Any]) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.trail_path = self.path / TRAIL_FILE
        self.model_path = self.path / MODEL_FILE
        self.meta_path = self.path / META_FILE
        self.som_class = som_class
        self.hyper = dict(hyper)

    def load(self, n_trail: int, emit: Callable[[str, dict], None]) -> tuple[Any, int, int] | None:
        """Return the saved (model, n_applied, base) if it can be trusted, else None.

        ``n_trail`` is the number of records in the trail; ``emit(event, info)`` reports
        'model_corrupt' when the model file was set aside.
        """
        if not self.model_path.exists():
            if n_trail:
                logger.warning(
                    'no model file in %s but the trail has %d descriptors: '
                    'rebuilding the model from the trail',
                    self.path,
                    n_trail,
                )
            return None
        try:
            som = self.som_class.load(self.model_path)
        except Exception as exc:  # noqa: BLE001 - any failure to load means "corrupted"
            aside = set_aside(self.model_path)
            logger.error(
                'model file %s does not load (%s); moved it to %s and rebuilding '
                'the model from the trail (%d descriptors)',
                self.model_path,
                exc,
                aside,
                n_trail,
            )
            emit('model_corrupt', {'error': str(exc), 'moved_to': str(aside)})
            return None
        try:
            meta = json.loads(self.meta_path.read_text())
            ok = meta.get('version') == META_VERSION and meta.get('model_sha256') == sha256(
                self.model_path
            )
        except (OSError, ValueError, AttributeError):
            meta, ok = {}, False
        if not ok:
            logger.warning(
                '%s does not describe %s (crash between the two saves?): '
                'rebuilding the model from the trail',
                self.meta_path,
                self.model_path,
            )
            return None
        if meta.get('hyper') != self.hyper:
            logger.warning(
                'learning hyper-parameters changed (%s -> %s): rebuilding the '
                'model from the trail',
                meta.get('hyper'),
                self.hyper,
            )
            return None
        n_applied, base = int(meta['n_applied']), int(meta['base'])
        if n_applied > n_trail:
            logger.error(
                'the model holds %d descriptors but the trail only %d (trail damaged?):'
                ' rebuilding the model from the trail',
                n_applied,
                n_trail,
            )
            return None
        return som, n_applied, base

    def move_aside(self, *extra: Path) -> Path:
        """Move the trail, model, learner.json and ``extra`` files to a new reset-<time>/."""
        aside = timestamped_path(self.path, 'reset')
        aside.mkdir(parents=True)
        for path in (self.trail_path, self.model_path, self.meta_path, *extra):
            if path.exists():
                os.replace(path, aside / path.name)
        fsync_dir(aside)
        fsync_dir(self.path)
        return aside

    def save(self, som: Any, n_applied: int, base: int) -> float:
        """Save the model (engine's atomic save), then learner.json (atomic); return the time."""
        som.save(self.model_path)
        now = time.time()
        meta = {
            'version': META_VERSION,
            'n_applied': int(n_applied),
            'base': int(base),
            'model_sha256': sha256(self.model_path),
            'model_n_samples_seen': int(getattr(som, 'n_samples_seen_', 0) or 0),
            'hyper': self.hyper,
            'saved_at': now,
        }
        write_atomic(self.meta_path, json.dumps(meta, indent=1).encode())
        return now
