"""A small tf2-like transform tree: static and timed transforms between named frames.

ROS-free (what a bag's /tf and /tf_static hold, as plain records): every frame has at
most one parent; a *static* edge holds at every time, a *timed* edge is interpolated
between its samples (linear translation, normalised-lerp rotation) and holds up to
``tolerance`` seconds past its first or last sample.  :meth:`TransformTree.lookup`
composes the chain target <- ... <- source through the nearest common ancestor, as
tf2's ``lookupTransform(target, source, time)`` does.

Transforms are ``parent_T_child`` (4x4): a point in the child frame, premultiplied,
lands in the parent frame.  Quaternions are (x, y, z, w).
"""

from __future__ import annotations

import math
from bisect import bisect_left
from dataclasses import dataclass, field

import numpy as np

from terrain_som.core.poses import nlerp, pose_matrix

#: Timed transforms older than this [s] behind the newest sample of their edge are dropped.
DEFAULT_CACHE_S = 10.0


@dataclass
class _Edge:
    parent: str
    static: bool
    stamps: list[float] = field(default_factory=list)
    translations: list[np.ndarray] = field(default_factory=list)
    rotations: list[np.ndarray] = field(default_factory=list)


class TransformTree:
    """Frames and the transforms between them; see the module docstring.

    ``cache_s`` [s] of timed samples are kept per edge; ``tolerance`` [s] is how far past
    its samples a timed edge is extrapolated (held constant).
    """

    def __init__(self, cache_s: float = DEFAULT_CACHE_S, tolerance: float = 0.1) -> None:
        self.cache_s = float(cache_s)
        self.tolerance = float(tolerance)
        self._edges: dict[str, _Edge] = {}  # child -> edge to its parent

    def __len__(self) -> int:
        return len(self._edges)

    def frames(self) -> set[str]:
        """Every frame named so far (parents and children)."""
        return set(self._edges) | {e.parent for e in self._edges.values()}

    def set(
        self, parent: str, child: str, stamp: float, translation, rotation, static: bool = False
    ) -> None:
        """Add ``parent_T_child`` at ``stamp`` [s] (translation [m], rotation (x, y, z, w)).

        A static transform replaces the edge; a timed one is added to its samples (one older
        than ``cache_s`` behind the newest is a jump back in time, a bag played again: the
        edge starts over from it, as :class:`terrain_som.core.poses.PoseBuffer` does).  A
        child given a new parent is re-parented (its old samples are dropped).  ValueError for
        non-finite values, a zero quaternion or a frame that would be its own ancestor.
        """
        t = np.asarray(translation, dtype=np.float64).reshape(3)
        q = np.asarray(rotation, dtype=np.float64).reshape(4)
        n = math.hypot(*q) if np.all(np.isfinite(q)) else 0.0
        if not (parent and child) or parent == child:
            raise ValueError(
                f'a transform needs two different frames, got {parent!r} -> {child!r}'
            )
        if not (math.isfinite(stamp) and np.all(np.isfinite(t)) and n > 1e-9):
            raise ValueError(f'transform {parent} -> {child} is not finite (or zero rotation)')
        if self._is_ancestor(child, parent):
            raise ValueError(f'transform {parent} -> {child} would make a loop')
        edge = self._edges.get(child)
        if (
            edge is None
            or edge.parent != parent
            or edge.static != static
            or static
            or stamp < edge.stamps[-1] - self.cache_s  # time jumped back (bag restarted)
        ):
            edge = self._edges[child] = _Edge(parent, static)
        q = q / n
        i = bisect_left(edge.stamps, stamp)
        if i < len(edge.stamps) and edge.stamps[i] == stamp:
            edge.translations[i], edge.rotations[i] = t, q
        else:
            edge.stamps.insert(i, stamp)
            edge.translations.insert(i, t)
            edge.rotations.insert(i, q)
        if not static:
            cutoff = edge.stamps[-1] - self.cache_s
            k = bisect_left(edge.stamps, cutoff)
            if k > 0:
                del edge.stamps[:k], edge.translations[:k], edge.rotations[:k]

    def _is_ancestor(self, frame: str, of: str) -> bool:
        while of in self._edges:
            of = self._edges[of].parent
            if of == frame:
                return True
        return False

    def _edge_at(self, child: str, stamp: float) -> tuple[np.ndarray | None, str]:
        edge = self._edges[child]
        if edge.static:
            return pose_matrix(edge.translations[-1], edge.rotations[-1]), ''
        s = edge.stamps
        if stamp <= s[0]:
            if s[0] - stamp > self.tolerance:
                return (
                    None,
                    f'{edge.parent} -> {child} starts at {s[0]:.3f} s, after {stamp:.3f} s',
                )
            return pose_matrix(edge.translations[0], edge.rotations[0]), ''
        if stamp >= s[-1]:
            if stamp - s[-1] > self.tolerance:
                return None, (
                    f'{edge.parent} -> {child} is known until {s[-1]:.3f} s, not at {stamp:.3f} s'
                )
            return pose_matrix(edge.translations[-1], edge.rotations[-1]), ''
        i = bisect_left(s, stamp)
        a = (stamp - s[i - 1]) / (s[i] - s[i - 1])
        t = (1 - a) * edge.translations[i - 1] + a * edge.translations[i]
        return pose_matrix(t, nlerp(edge.rotations[i - 1], edge.rotations[i], a)), ''

    def _chain(self, frame: str) -> list[str]:
        out = [frame]
        while frame in self._edges:
            frame = self._edges[frame].parent
            out.append(frame)
        return out

    def lookup(self, target: str, source: str, stamp: float) -> tuple[np.ndarray | None, str]:
        """(``target_T_source`` 4x4 at ``stamp`` [s], '') or (None, why not)."""
        if target == source:
            return np.eye(4), ''
        up_s, up_t = self._chain(source), self._chain(target)
        common = next((f for f in up_s if f in up_t), None)
        if common is None:
            known = sorted(self.frames())
            missing = source if source not in known else target
            return None, (
                f'no transform between {target!r} and {source!r} '
                f'({missing!r} is not connected; frames: {", ".join(known) or "none"})'
            )
        root_T_source, why = self._up_to(up_s[: up_s.index(common)], stamp)
        if root_T_source is None:
            return None, why
        root_T_target, why = self._up_to(up_t[: up_t.index(common)], stamp)
        if root_T_target is None:
            return None, why
        return np.linalg.inv(root_T_target) @ root_T_source, ''

    def _up_to(self, children: list[str], stamp: float) -> tuple[np.ndarray | None, str]:
        """Transform from the first of ``children`` up through the last one's parent."""
        root_T_frame = np.eye(4)
        for child in children:
            T, why = self._edge_at(child, stamp)
            if T is None:
                return None, why
            root_T_frame = T @ root_T_frame
        return root_T_frame, ''
