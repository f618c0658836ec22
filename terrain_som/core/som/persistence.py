"""Persistence of a :class:`~terrain_som.core.som.estimator.SelfOrganizingMap`: one .npz file.

The file holds the prototypes, the hyper-parameters, the schedule state (current gain,
epoch counters) and the generator state, so that a loaded model continues
``partial_fit`` exactly where the saved one stopped; a SHA-256 over every array detects
corruption.  Writes are atomic (:func:`terrain_som.core.atomic.write_atomic`).
"""

from __future__ import annotations

import hashlib
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from terrain_som.core.atomic import write_atomic

#: Version of the .npz model format.
FORMAT_VERSION = 1
#: Float hyper-parameters stored beside the prototypes.
HYPER_FLOAT = ('gain', 'learning_rate', 'gain_decay', 'gain_floor', 'converged_learning_rate')
_REQUIRED = (
    'format_version',
    'prototypes',
    'lattice',
    'seed',
    'gain_state',
    'counters',
    'rng_state',
    'checksum',
) + HYPER_FLOAT


class ModelFileError(ValueError):
    """A saved SOM file is missing, truncated, corrupted, of another version or shape."""


def state_arrays(som: Any) -> dict[str, np.ndarray]:
    """Every array that describes ``som`` (a fitted model), keyed as in the file."""
    som._require_fitted('save')
    st = som._rng.bit_generator.state
    if st['bit_generator'] != 'PCG64':
        raise ValueError('only the default PCG64 generator can be saved')
    mask = (1 << 64) - 1
    s, inc = st['state']['state'], st['state']['inc']
    rng_words = np.array(
        [s >> 64, s & mask, inc >> 64, inc & mask, st['has_uint32'], st['uinteger']],
        dtype=np.uint64,
    )
    arrays = {
        'format_version': np.array(FORMAT_VERSION, dtype=np.int64),
        'prototypes': som.prototype_grid,
        'lattice': np.array([som.rows, som.cols, som.dim], dtype=np.int64),
        'seed': np.array(-1 if som.seed is None else som.seed, dtype=np.int64),
        'gain_state': np.array(som.gain_, dtype=np.float64),
        'counters': np.array(
            [som.n_epochs_, som.n_samples_seen_, som.epoch_size_, som.epoch_pos_], dtype=np.int64
        ),
        'rng_state': rng_words,
    }
    for name in HYPER_FLOAT:
        arrays[name] = np.array(getattr(som, name), dtype=np.float64)
    return arrays


def checksum(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """SHA-256 (32 uint8) over the name, dtype, shape and bytes of every array but 'checksum'."""
    h = hashlib.sha256()
    for key in sorted(arrays):
        if key == 'checksum':
            continue
        a = np.ascontiguousarray(arrays[key])
        h.update(key.encode())
        h.update(str(a.dtype.str).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return np.frombuffer(h.digest(), dtype=np.uint8).copy()


def save_model(som: Any, path: str | os.PathLike) -> Path:
    """Write ``som`` to the .npz ``path`` atomically; return the path."""
    arrays = state_arrays(som)
    extra = getattr(som, 'extra_state_arrays', None)
    if extra is not None:  # e.g. the scaler of a ScaledSelfOrganizingMap
        arrays.update({key: np.asarray(v) for key, v in extra().items()})
    arrays['checksum'] = checksum(arrays)
    return write_atomic(path, lambda fh: np.savez(fh, **arrays))


def load_model(cls: type, path: str | os.PathLike) -> Any:
    """Read a model written by :func:`save_model` as an instance of ``cls``.

    Raises :class:`ModelFileError` naming the file when it is missing, unreadable, of
    another format version, corrupted (checksum) or inconsistent.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except FileNotFoundError:
        raise ModelFileError(f'{path}: SOM model file not found') from None
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise ModelFileError(
            f'{path}: not a readable SOM model file (truncated or corrupted?): {exc}'
        ) from exc
    missing = [key for key in _REQUIRED if key not in arrays]
    if missing:
        raise ModelFileError(f'{path}: not a SOM model file (missing {", ".join(missing)})')
    version = int(arrays['format_version'])
    if version != FORMAT_VERSION:
        raise ModelFileError(
            f'{path}: model format version {version}, this code reads version {FORMAT_VERSION}'
        )
    if not np.array_equal(arrays['checksum'], checksum(arrays)):
        raise ModelFileError(f'{path}: checksum mismatch, the file is corrupted')
    lattice = arrays['lattice']
    protos = arrays['prototypes']
    if lattice.shape != (3,) or protos.ndim != 3 or tuple(protos.shape) != tuple(lattice):
        raise ModelFileError(
            f'{path}: prototypes shape {protos.shape} does not match lattice {tuple(lattice)}'
        )
    if arrays['counters'].shape != (4,) or arrays['rng_state'].shape != (6,):
        raise ModelFileError(f'{path}: schedule state has the wrong shape')
    seed = int(arrays['seed'])
    hyper = {name: float(arrays[name]) for name in HYPER_FLOAT}
    try:
        som = cls.from_prototypes(
            protos,
            current_gain=float(arrays['gain_state']),
            seed=None if seed < 0 else seed,
            **hyper,
        )
        restore = getattr(som, 'restore_extra_state', None)
        if restore is not None:
            restore(arrays)
    except ValueError as exc:
        raise ModelFileError(f'{path}: invalid model contents: {exc}') from exc
    som.n_epochs_, som.n_samples_seen_, som.epoch_size_, som.epoch_pos_ = (
        int(v) for v in arrays['counters']
    )
    w = [int(v) for v in arrays['rng_state']]
    som._rng.bit_generator.state = {
        'bit_generator': 'PCG64',
        'state': {'state': (w[0] << 64) | w[1], 'inc': (w[2] << 64) | w[3]},
        'has_uint32': w[4],
        'uinteger': w[5],
    }
    return som
