"""The fleet's trail: every sample any robot stored, each once, durable (issue 24).

A sample's identity is (robot, seq): ``seq`` is its index in that robot's own trail
(:class:`~terrain_som.core.learning.trail.TrailStore`).  The fleet keeps one trail file
per robot in its directory, so each robot's samples stay a gap-free sequence with the
trail's crash guarantees, and the fleet's trail is their union, ordered by stamp [s]
(then robot, then seq) so that a refit does not depend on arrival order.
Design and tests: docs/design/fleet.md.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terrain_som.core.learning.trail import TrailStore


@dataclass(frozen=True)
class Offer:
    """What :meth:`FleetTrail.offer` did with a batch of one robot's samples."""

    accepted: int  #: samples appended (new, in sequence)
    duplicates: int  #: samples the fleet already held
    missing_from: int | None  #: the first seq the fleet lacks when the batch left a gap


def trail_file_name(robot: str) -> str:
    """Return the trail file of a robot's namespace: '/site/hexapod1' -> 'site__hexapod1.trail'."""
    name = robot.strip('/').replace('/', '__')
    if not name or not re.fullmatch(r'[A-Za-z0-9_]+', name):
        raise ValueError(f'robot {robot!r} is not a ROS namespace (letters, digits, _ and /)')
    return f'{name}.trail'


class FleetTrail:
    """One durable trail per robot of ``robots``; samples offered in any order, kept once."""

    def __init__(self, directory: str | Path, robots: Sequence[str], dim: int) -> None:
        if len(set(robots)) != len(robots) or not robots:
            raise ValueError(f'robots must be distinct and not empty, got {list(robots)}')
        self.directory = Path(directory)
        self.robots = tuple(robots)
        self.dim = int(dim)
        self._stores = {
            r: TrailStore(self.directory / trail_file_name(r), self.dim) for r in robots
        }

    def knows(self, robot: str) -> bool:
        """Tell whether ``robot`` was named at construction."""
        return robot in self._stores

    def next_seq(self, robot: str) -> int:
        """Return the seq of the next sample expected from ``robot`` (= samples held)."""
        return len(self._stores[robot])

    def counts(self) -> dict[str, int]:
        """Return the samples held per robot."""
        return {r: len(s) for r, s in self._stores.items()}

    def __len__(self) -> int:
        return sum(len(s) for s in self._stores.values())

    def offer(self, robot: str, first_seq: int, stamps: np.ndarray, X: np.ndarray) -> Offer:
        """Append the samples of ``robot`` numbered first_seq, first_seq + 1, ... not yet held.

        Samples the fleet holds are counted as duplicates; a batch that starts after the
        next expected seq is not taken (``missing_from`` says where to ask again from), so
        a robot's trail never has a hole.  Returns only once the new samples are on disk.
        """
        store = self._stores[robot]
        stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
        X = np.asarray(X, dtype=np.float64)
        X = X.reshape(len(stamps), X.size // len(stamps) if len(stamps) else self.dim)
        if X.shape[1] != self.dim:
            raise ValueError(
                f'{robot}: samples of {X.shape[1]} dimensions, the fleet learns {self.dim}'
            )
        have = len(store)
        if first_seq < 0:
            raise ValueError(f'{robot}: seq must be >= 0, got {first_seq}')
        if first_seq > have:
            return Offer(0, 0, have)
        skip = min(have - first_seq, len(stamps))
        if skip < len(stamps):
            store.append(stamps[skip:], X[skip:])
        return Offer(len(stamps) - skip, skip, None)

    def load(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All samples: stamps (n,) [s], descriptors (n, dim), robot index (n,) into ``robots``.

        Ordered by stamp, then robot, then seq: the same trail whatever the arrival order.
        """
        parts = [self._stores[r].load() for r in self.robots]
        stamps = np.concatenate([p[0] for p in parts]) if parts else np.empty(0)
        X = np.concatenate([p[1] for p in parts]).reshape(-1, self.dim)
        who = np.concatenate([np.full(len(p[0]), i, dtype=np.int64) for i, p in enumerate(parts)])
        seq = np.concatenate([np.arange(len(p[0]), dtype=np.int64) for p in parts])
        order = np.lexsort((seq, who, stamps))
        return stamps[order], X[order], who[order]

    def close(self) -> None:
        """Close every robot's trail (idempotent)."""
        for s in self._stores.values():
            s.close()

    def __enter__(self) -> FleetTrail:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
