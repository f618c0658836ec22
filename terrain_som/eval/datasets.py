"""Data sets of the evaluation: labelled trails T_all, test sets G, zig-zag grids.

The simulator's data sets (cached) by default, or any data set in the documented layout
(``trails.npz`` or ``T_all.csv`` + ``G.csv``, :data:`terrain_som.sim.scenarios.DATASET_COLUMNS`).
See docs/design/evaluation.md.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terrain_som.core.descriptor import DIM, get_profile
from terrain_som.core.planner import PAPER_GRID_SHAPE
from terrain_som.core.table1 import TERRAINS


@dataclass
class Dataset:
    """Trail T (n, 8) + labels, test set G (m, 8) + labels (-1 = unlabelled) + true labels."""

    T: np.ndarray
    T_labels: np.ndarray
    G: np.ndarray
    G_labels: np.ndarray
    G_true: np.ndarray
    source: str


def validate_dataset(
    T, T_labels, G, G_labels, G_true, source: str, profile: str | None = None
) -> Dataset:
    """Check shapes, finiteness and label ranges of a trails data set; return a Dataset.

    ``profile`` (default ``paper``) gives the descriptor layout of T and G.
    """
    prof = get_profile(profile)
    T = np.asarray(T, dtype=np.float64)
    G = np.asarray(G, dtype=np.float64)
    n_lab = len(TERRAINS)
    arrays = {}
    for name, d in (('T', T), ('G', G)):
        if d.ndim != 2 or d.shape[1] != prof.dim or d.shape[0] == 0:
            raise ValueError(
                f'{source}: {name} must be a non-empty (n, {prof.dim}) array of '
                f'{",".join(prof.fields)}, got shape {d.shape}'
            )
        if name == 'T' and not np.all(np.isfinite(d)):
            raise ValueError(f'{source}: the trail contains NaN or inf descriptors')
        if name == 'G' and not np.all(np.isfinite(d[:, prof.feature_slice])):
            raise ValueError(f'{source}: the test set contains NaN or inf features')
    for name, lab, n in (
        ('T_labels', T_labels, T.shape[0]),
        ('G_labels', G_labels, G.shape[0]),
        ('G_true', G_true, G.shape[0]),
    ):
        a = np.asarray(lab)
        if a.shape != (n,) or not np.all(np.equal(np.mod(a, 1), 0)):
            raise ValueError(f'{source}: {name} must be {n} integer labels, got {a.shape}')
        a = a.astype(np.int64)
        if a.min() < -1 or a.max() >= n_lab:
            raise ValueError(
                f'{source}: {name} must be -1 or 0..{n_lab - 1} '
                f'(indices into {", ".join(TERRAINS)})'
            )
        arrays[name] = a
    if not np.any(arrays['T_labels'] >= 0):
        raise ValueError(
            f'{source}: the trail has no labelled descriptor; M_ref and '
            'M_GP^tt need a labelled trail'
        )
    if not np.any(arrays['G_labels'] >= 0):
        raise ValueError(f'{source}: the test set has no labelled descriptor (R needs some)')
    return Dataset(T, arrays['T_labels'], G, arrays['G_labels'], arrays['G_true'], source)


def load_dataset(path: str | Path) -> Dataset:
    """Read ``trails.npz`` or a directory with it or with ``T_all.csv`` and ``G.csv``."""
    from terrain_som.sim.scenarios import load_trails

    p = Path(path)
    if not p.exists():
        raise ValueError(f'{p}: no such file or directory')
    if p.is_dir() and not (p / 'trails.npz').exists():
        missing = [f for f in ('T_all.csv', 'G.csv') if not (p / f).exists()]
        if missing:
            raise ValueError(f'{p}: needs trails.npz or {" and ".join(missing)}')
    try:
        ds = load_trails(p)
    except (KeyError, OSError) as exc:
        raise ValueError(f'{p}: not a trails data set: {exc}') from exc
    return validate_dataset(ds.T, ds.T_labels, ds.G, ds.G_labels, ds.G_true, str(p))


def simulated_dataset(
    seed: int, n_trail: int, n_test: int, n_test_labelled: int, cache_dir: Path | None
) -> Dataset:
    """Generate (or reload) the simulator trails, cached as ``cache_dir/trails.npz``."""
    from terrain_som.sim.scenarios import generate_trails, save_trails

    key = {'seed': seed, 'n_trail': n_trail, 'n_test': n_test, 'n_test_labelled': n_test_labelled}
    if cache_dir is not None:
        key_file = cache_dir / 'cache_key.json'
        if (cache_dir / 'trails.npz').exists() and key_file.exists():
            if json.loads(key_file.read_text()) == key:
                ds = load_dataset(cache_dir / 'trails.npz')
                ds.source = f'simulator (cached {cache_dir / "trails.npz"})'
                return ds
    ds = generate_trails(seed, n_trail, n_test, n_test_labelled)
    if cache_dir is not None:
        save_trails(cache_dir, ds)
        (cache_dir / 'cache_key.json').write_text(json.dumps(key))
    return validate_dataset(
        ds.T, ds.T_labels, ds.G, ds.G_labels, ds.G_true, f'simulator (seed {seed})'
    )


def zigzag_grids(ds: Dataset, n_grids: int, seed: int, path: str | Path | None = None) -> dict:
    """Zig-zag descriptor grids (n, 30, 380, 8) and true terrain (30, 380), from file or drawn."""
    from terrain_som.sim.scenarios import TrailsDataset, generate_zigzag

    if path is not None:
        with np.load(path) as z:
            zz = {k: z[k] for k in ('descriptors', 'terrain')}
        d = zz['descriptors']
        if d.ndim != 4 or d.shape[1:] != PAPER_GRID_SHAPE + (DIM,):
            raise ValueError(f'{path}: descriptors must be (n, 30, 380, {DIM}), got {d.shape}')
        zz['descriptors'] = d[:n_grids]
        return zz
    trails = TrailsDataset(ds.T, ds.T_labels, ds.G, ds.G_labels, ds.G_true, seed, math.nan)
    return generate_zigzag(seed, trails, n_grids)
