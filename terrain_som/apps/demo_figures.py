"""The demo's pictures (matplotlib, PNG): costmap with paths, terrain types, U-matrix, learning."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from terrain_som.core.table1 import TABLE1, TERRAINS  # noqa: E402

#: One colour per terrain (Table 1 order), for layouts and legends.
TERRAIN_COLOURS = ('#222222', '#6b4f3a', '#c8a165', '#5f9e3a', '#d9d9d9', '#e07b39', '#9fd36b')


def _extent(tg, geometry):
    r0, r1 = tg.rows[0], tg.rows[-1] + 1
    c0, c1 = tg.cols[0], tg.cols[-1] + 1
    x0, y0 = geometry.origin
    res = geometry.resolution
    return (x0 + c0 * res, x0 + c1 * res, y0 + r0 * res, y0 + r1 * res)


def _draw_classes(ax, classes: np.ndarray, colours, ext) -> None:
    """Draw an integer class image (-1: none, blank), class k in ``colours[k]``."""
    image = classes.astype(float)
    image[image < 0] = np.nan
    ax.imshow(
        image,
        origin='lower',
        extent=ext,
        cmap=ListedColormap(colours),
        vmin=-0.5,
        vmax=len(colours) - 0.5,
        interpolation='nearest',
    )


def costmap_figure(path: Path, grid, tg, geometry, planned, optimum, truth) -> None:
    """Predicted c1 over the true layout, the planned path and the true-optimal path."""
    ext = _extent(tg, geometry)
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2), constrained_layout=True)
    ax = axes[0]
    _draw_classes(ax, tg.crop(tg.labels), TERRAIN_COLOURS, ext)
    ax.set_title('true terrain layout')
    ax.legend(
        handles=[
            Patch(color=TERRAIN_COLOURS[i], label=TABLE1[t].name) for i, t in enumerate(TERRAINS)
        ],
        loc='upper center',
        bbox_to_anchor=(0.5, -0.1),
        ncol=2,
        fontsize=8,
        frameon=False,
    )
    ax = axes[1]
    c1 = tg.crop(grid.costs[..., 0])
    im = ax.imshow(c1, origin='lower', extent=ext, cmap='viridis', interpolation='nearest')
    fig.colorbar(im, ax=ax, label='predicted c1 [W]', shrink=0.85)
    ax.set_title('predicted c1 costmap (blank: not seen) and paths')
    for a in axes:
        _draw_paths(a, geometry, planned, optimum)
        a.set_xlabel('x [m] (odom)')
        a.set_ylabel('y [m] (odom)')
        a.set_xlim(ext[0], ext[1])
        a.set_ylim(ext[2], ext[3])
        # scale bar of 1 m
        x, y = ext[0] + 0.3, ext[2] + 0.3
        a.plot([x, x + 1.0], [y, y], color='k', lw=3)
        a.text(x + 0.5, y + 0.12, '1 m', ha='center', fontsize=8)
    sx, sy = truth['demo']['start']
    gx, gy = truth['demo']['goal']
    for a in axes:
        a.plot([sx], [sy], 'o', color='white', mec='k', ms=8)
        a.plot([gx], [gy], '*', color='yellow', mec='k', ms=13)
    axes[1].legend(loc='upper right', fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _draw_paths(ax, geometry, planned, optimum) -> None:
    if optimum is not None and optimum.ok:
        xy = geometry.centres(optimum.cells)
        ax.plot(
            xy[:, 0],
            xy[:, 1],
            '--',
            color='white',
            lw=2.2,
            label=f'true optimum ({optimum.cost:.1f} W m)',
        )
    if planned is not None and planned.ok:
        xy = geometry.centres(planned.cells)
        ax.plot(xy[:, 0], xy[:, 1], '-', color='red', lw=1.6, label='planned on prediction')


def umatrix_figure(path: Path, som, seed: int = 0, types=None) -> int:
    """U-matrix of the learned SOM with the k-means + Davies-Bouldin types (Fig. 5).

    ``types`` (:class:`terrain_som.core.terrain_clustering.TerrainTypes`, the learner's) gives
    the numbers the robot publishes; without it the prototypes are clustered here.
    """
    from terrain_som.core.terrain_clustering import TYPE_COLOURS, clustering_space, select_clusters

    u = som.umatrix()
    if types is not None:
        labels, numbers = np.asarray(types.labels), types.numbers
    else:
        res = select_clusters(clustering_space(som), seed=seed)
        labels, numbers = np.asarray(res.labels), list(range(res.n_clusters))
    fig, ax = plt.subplots(figsize=(6.4, 5.4), constrained_layout=True)
    im = ax.imshow(u, cmap='bone_r', origin='upper')
    fig.colorbar(im, ax=ax, label='mean distance to lattice neighbours')
    lab = labels.reshape(som.rows, som.cols)
    rr, cc = np.mgrid[0 : som.rows, 0 : som.cols]
    for k in numbers:
        m = lab == k
        colour = TYPE_COLOURS[k % len(TYPE_COLOURS)]
        ax.scatter(cc[m], rr[m], marker='+', s=90, color=colour, label=f'type {k}')
    n_types = len(numbers)
    ax.set_title(f'U-matrix of the {som.rows}x{som.cols} SOM, {n_types} terrain types')
    ax.set_xlabel('lattice column')
    ax.set_ylabel('lattice row')
    ax.legend(
        loc='upper center',
        bbox_to_anchor=(0.5, -0.12),
        fontsize=8,
        frameon=False,
        ncol=min(n_types, 5),
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return int(n_types)


def terrain_types_figure(path: Path, products, tg, geometry, truth) -> None:
    """Draw the predicted-c1 costmap beside the terrain-type map the robot publishes.

    ``products`` is the costmap node's last :class:`terrain_som.core.costmap_window.MapProducts`;
    the true patches are outlined on both panels.
    """
    from terrain_som.core.terrain_clustering import TYPE_COLOURS

    ext = _extent(tg, geometry)
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.2), constrained_layout=True)
    c1 = tg.crop(products.grid.costs[..., 0])
    im = axes[0].imshow(c1, origin='lower', extent=ext, cmap='viridis', interpolation='nearest')
    fig.colorbar(im, ax=axes[0], label='predicted c1 [W]', shrink=0.85)
    axes[0].set_title('/terrain_som/costmap: predicted c1 (blank: not seen)')
    ax = axes[1]
    if products.types is not None:
        top = max(e.number for e in products.legend) + 1
        colours = [TYPE_COLOURS[k % len(TYPE_COLOURS)] for k in range(top)]
        _draw_classes(ax, tg.crop(products.types), colours, ext)
        ax.legend(
            handles=[
                Patch(
                    color=TYPE_COLOURS[e.number % len(TYPE_COLOURS)],
                    label=f'type {e.number}: {e.mean_c1:.1f} W ({e.cells} cells)',
                )
                for e in products.legend
            ],
            loc='upper center',
            bbox_to_anchor=(0.5, -0.1),
            ncol=2,
            fontsize=8,
            frameon=False,
        )
    ax.set_title('/terrain_som/terrain_types: type of the nearest prototype on the features')
    for a in axes:
        for p in truth['patches']:
            a.add_patch(
                plt.Rectangle(
                    (p['x0'], p['y0']),
                    p['x1'] - p['x0'],
                    p['y1'] - p['y0'],
                    fill=False,
                    ec='white',
                    lw=1.0,
                    ls='--',
                )
            )
            a.text(p['x0'] + 0.05, p['y1'] - 0.2, TABLE1[p['terrain']].name, fontsize=6, color='w')
        a.set_xlabel('x [m] (odom)')
        a.set_ylabel('y [m] (odom)')
        a.set_xlim(ext[0], ext[1])
        a.set_ylim(ext[2], ext[3])
    fig.savefig(path, dpi=110)
    plt.close(fig)


def learning_figure(path: Path, curve) -> None:
    """Plot the samples learned and the quantization error over bag time."""
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    if curve:
        c = np.asarray(curve, dtype=float)
        t = c[:, 0] - c[0, 0]
        ax.plot(t, c[:, 1], color='tab:blue')
        ax2 = ax.twinx()
        qe = np.where(c[:, 2] > 0, c[:, 2], np.nan)
        ax2.plot(t, qe, color='tab:red')
        ax2.set_yscale('log')
        ax2.set_ylabel('quantization error, last 500 descriptors (log)', color='tab:red')
    ax.set_xlabel('bag time [s]')
    ax.set_ylabel('training descriptors learned', color='tab:blue')
    ax.set_title('online learning over the yard walk')
    fig.savefig(path, dpi=110)
    plt.close(fig)
