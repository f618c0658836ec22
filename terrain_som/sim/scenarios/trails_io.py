"""Files of the ``trails`` scenario: ``trails.npz``, ``T_all.csv``, ``G.csv``, ground truth.

CSV columns :data:`DATASET_COLUMNS`: the eight descriptor values, ``label`` (terrain
index in ``core.table1.TERRAINS`` or -1 when unlabelled) and ``true_label`` (-1 if
unknown for external data).  :func:`load_trails` reads any dataset in this layout.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from terrain_som.core.table1 import TERRAINS
from terrain_som.sim import SIM_VERSION
from terrain_som.sim.robot import CostModel
from terrain_som.sim.scenarios.trails import TrailsDataset
from terrain_som.sim.scenarios.walk import write_ground_truth

DATASET_COLUMNS: tuple[str, ...] = (
    's1',
    's2',
    's3',
    'a1',
    'a2',
    'c1',
    'c2',
    'c3',
    'label',
    'true_label',
)


def _write_csv(path: Path, d: np.ndarray, label: np.ndarray, true: np.ndarray) -> None:
    with path.open('w', newline='') as f:
        w = csv.writer(f)
        w.writerow(DATASET_COLUMNS)
        for row, lab, tr in zip(d, label, true):
            w.writerow([repr(float(v)) for v in row] + [int(lab), int(tr)])


def save_trails(out_dir: str | Path, ds: TrailsDataset) -> list[Path]:
    """Write ``trails.npz``, ``T_all.csv``, ``G.csv`` and ``ground_truth.json`` to ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        out / 'trails.npz',
        T=ds.T,
        T_labels=ds.T_labels,
        G=ds.G,
        G_labels=ds.G_labels,
        G_true=ds.G_true,
        terrains=np.array(TERRAINS),
        columns=np.array(DATASET_COLUMNS[:8]),
    )
    _write_csv(out / 'T_all.csv', ds.T, ds.T_labels, ds.T_labels)
    _write_csv(out / 'G.csv', ds.G, ds.G_labels, ds.G_true)
    truth = {
        'format': 'terrain_som ground truth v1',
        'scenario': 'trails',
        'sim_version': SIM_VERSION,
        'seed': ds.seed,
        'patch_size': ds.patch_size,
        'terrains': list(TERRAINS),
        'columns': list(DATASET_COLUMNS),
        'cost_model': CostModel().describe(),
        'counts': {
            'T_all': int(len(ds.T)),
            'G': int(len(ds.G)),
            'G_labelled': int((ds.G_labels >= 0).sum()),
        },
    }
    return [
        out / 'trails.npz',
        out / 'T_all.csv',
        out / 'G.csv',
        write_ground_truth(out / 'ground_truth.json', truth),
    ]


def load_trails(path: str | Path) -> TrailsDataset:
    """Read a trails dataset: a ``trails.npz`` file, or a directory with it or the CSVs."""
    path = Path(path)
    if path.is_dir() and (path / 'trails.npz').exists():
        path = path / 'trails.npz'
    if path.suffix == '.npz':
        z = np.load(path)
        return TrailsDataset(
            z['T'], z['T_labels'], z['G'], z['G_labels'], z['G_true'], -1, float('nan')
        )

    def read(p: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with p.open() as f:
            rows = list(csv.reader(f))
        if not rows or tuple(rows[0]) != DATASET_COLUMNS:
            raise ValueError(f'{p}: header must be {",".join(DATASET_COLUMNS)}')
        a = np.array(rows[1:], dtype=np.float64).reshape(-1, len(DATASET_COLUMNS))
        return a[:, :8], a[:, 8].astype(int), a[:, 9].astype(int)

    T, tl, _ = read(path / 'T_all.csv')
    G, gl, gt = read(path / 'G.csv')
    return TrailsDataset(T, tl, G, gl, gt, -1, float('nan'))
