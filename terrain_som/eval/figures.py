"""Evaluation figures of ``terrain_som evaluate`` in the style of the paper's Figs. 2, 4 and 5.

All functions take the :class:`terrain_som.eval.protocol.FigureData` of a run,
write one PNG with matplotlib's non-interactive Agg backend and return its path.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from terrain_som.core.table1 import TABLE1, TERRAINS
from terrain_som.eval.paper import TABLE4_PATHS

#: Columns of the per-terrain blocks of Fig. 2 (labelled test descriptors per row).
FIG2_WIDTH = 40
#: Models drawn in Fig. 2, in panel order (keys of the evaluation's predictions).
FIG2_MODELS = ('M_ref', 'GP_tt', 'GP', 'SOM_10', 'SOM3_10')
#: Models whose grid-1 path is drawn in Fig. 4: M_ref and the models of Table 4.
FIG4_MODELS = ('M_ref', *TABLE4_PATHS)


def _pyplot():
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def terrain_blocks(
    values: np.ndarray, labels: np.ndarray, width: int = FIG2_WIDTH
) -> tuple[np.ndarray, list[int]]:
    """Stack the values of each terrain's labelled descriptors into width-wide blocks.

    Returns the (rows, width) image (NaN padding; terrains in TERRAINS order, top to
    bottom, as in Fig. 2) and the first row of each terrain block.
    """
    rows, starts = [], []
    r = 0
    for k in range(len(TERRAINS)):
        v = np.asarray(values)[labels == k]
        if v.size == 0:
            starts.append(r)
            continue
        n_rows = -(-v.size // width)
        block = np.full(n_rows * width, np.nan)
        block[: v.size] = v
        rows.append(block.reshape(n_rows, width))
        starts.append(r)
        r += n_rows
    return (np.vstack(rows) if rows else np.full((1, width), np.nan)), starts


def fig2_predicted_c2(art: dict, path: Path) -> Path:
    """Predicted c2 [m/s] of the labelled test descriptors, one block per terrain (Fig. 2)."""
    plt = _pyplot()
    labels = art.G_labels
    sel = labels >= 0
    panels = []
    for key in FIG2_MODELS:
        if key == 'M_ref':
            vals = art.ref_mu[labels[sel], 1]
        elif key in art.preds:
            vals = art.preds[key][sel, 1]
        else:
            continue
        panels.append((key, terrain_blocks(vals, labels[sel])))
    allv = np.concatenate([p[1][0][np.isfinite(p[1][0])] for p in panels])
    vmin, vmax = np.percentile(allv, [1, 99])
    fig, axes = plt.subplots(
        1, len(panels), figsize=(3.0 * len(panels) + 1.5, 6.5), sharey=True, squeeze=False
    )
    im = None
    for ax, (key, (img, starts)) in zip(axes[0], panels):
        im = ax.imshow(
            img, cmap='jet', vmin=vmin, vmax=vmax, aspect='auto', interpolation='nearest'
        )
        ax.set_title(key + (' (trial 1)' if key.startswith('SOM') else ''), fontsize=9)
        ax.set_xticks([])
        for s in starts[1:]:
            ax.axhline(s - 0.5, color='k', lw=0.6)
    axes[0][0].set_yticks(starts)
    axes[0][0].set_yticklabels([TABLE1[t].name for t in TERRAINS], fontsize=7)
    fig.colorbar(im, ax=axes[0].tolist(), label='predicted c2 [m/s]', shrink=0.8)
    fig.suptitle('Predicted velocity cost c2 on the labelled test descriptors G')
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def fig4_paths(art, paths, path: Path) -> Path:
    """Zig-zag grid 1 (hard terrain red, blocks blue) with each model's optimal path (Fig. 4)."""
    plt = _pyplot()
    from matplotlib.colors import ListedColormap

    terrain = art.terrain
    cls = np.zeros(terrain.shape, dtype=int)
    for t in ('black_fabric_floor', 'wooden_slope'):
        cls[terrain == TERRAINS.index(t)] = 2
    for t in ('wooden_blocks', 'black_fabric_blocks', 'turf_blocks'):
        cls[terrain == TERRAINS.index(t)] = 1
    fig, ax = plt.subplots(figsize=(14, 3.6))
    ax.imshow(
        cls,
        cmap=ListedColormap(['white', '#9ecae1', '#fc9272']),
        vmin=0,
        vmax=2,
        origin='lower',
        aspect='equal',
        interpolation='nearest',
    )
    first = art.first_paths
    colours = plt.get_cmap('tab10')
    for i, key in enumerate(k for k in FIG4_MODELS if k in first):
        ev = first[key]
        cells = ev.path.cells
        ax.plot(
            cells[:, 1],
            cells[:, 0],
            color=colours(i),
            lw=1.4 if key != 'M_ref' else 2.4,
            ls='-' if key != 'M_ref' else '--',
            label=f'{key}: C_pred = {ev.predicted_cost:.1f}, C = {ev.cost:.1f}',
        )
    ax.plot([paths.start_row_col[1]], [paths.start_row_col[0]], 'ko')
    ax.plot([paths.goal_row_col[1]], [paths.goal_row_col[0]], 'k*', ms=10)
    ax.set_xlabel('x [cell]')
    ax.set_ylabel('y [cell]')
    ax.set_title('Optimal c1 paths on zig-zag grid 1 (C priced with M_ref) [W * cells]')
    ax.legend(fontsize=7, loc='upper center', bbox_to_anchor=(0.5, -0.25), ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def fig5_umatrix(art: dict, path: Path) -> Path:
    """U-matrix of the trial-1 SOM with the cluster of every prototype as a cross (Fig. 5)."""
    plt = _pyplot()
    u = art.umatrix
    labels = np.asarray(art.proto_clusters).reshape(u.shape)
    fig, ax = plt.subplots(figsize=(6.2, 5.4))
    im = ax.imshow(u, cmap='gray_r', interpolation='nearest')
    fig.colorbar(im, ax=ax, label='mean distance to 4-neighbours')
    cmap = plt.get_cmap('tab20')
    rr, cc = np.mgrid[0 : u.shape[0], 0 : u.shape[1]]
    for c in np.unique(labels):
        sel = labels == c
        ax.scatter(
            cc[sel],
            rr[sel],
            marker='x',
            s=40,
            color=cmap(int(c) % 20),
            label=f'cluster {int(c) + 1}',
        )
    ax.set_title(f'U-matrix of the {u.shape[0]}x{u.shape[1]} SOM with its clusters')
    ax.legend(fontsize=7, loc='center left', bbox_to_anchor=(1.25, 0.5))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
