"""Pictures of plans: the tip path over the hematoma in three projections, one row per plan (PNG).

Each panel projects along one RAS axis: the hematoma's silhouette (light brown), the
margin-shrunk volume (darker), and the tip path coloured from the start (dark blue)
to the end (yellow); moves through intermediate configurations are grey. The start
is a red star.
"""

from __future__ import annotations

import os

import numpy as np

from ..atomic import write_with

_AXES = (("R", "A", 2), ("R", "S", 1), ("A", "S", 0))  # (horizontal, vertical, the axis projected away)
_INDEX = {"R": 0, "A": 1, "S": 2}


def _silhouette(grid, drop: int, res: float):
    """A 2-D occupancy image of ``grid``'s mask projected along RAS axis ``drop`` (pixel ``res`` mm)."""
    pts = grid.centers_ras()
    keep = [a for a in range(3) if a != drop]
    p = pts[:, keep]
    lo = p.min(axis=0) - 2 * res
    n = np.ceil((p.max(axis=0) + 2 * res - lo) / res).astype(int) + 1
    img = np.zeros((n[1], n[0]), dtype=bool)
    ij = np.floor((p - lo) / res).astype(int)
    img[ij[:, 1], ij[:, 0]] = True
    from scipy import ndimage

    # an oblique lattice projected onto pixels leaves empty pixels inside: close them
    img = ndimage.binary_fill_holes(ndimage.binary_closing(img, iterations=1))
    extent = (lo[0], lo[0] + n[0] * res, lo[1], lo[1] + n[1] * res)
    return img, extent


def plot_plans(path: str | os.PathLike, results: list, titles: list[str] | None = None) -> None:
    """One row of three projections per plan result (see the module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.colors import ListedColormap

    fig, axes = plt.subplots(len(results), 3, figsize=(14, 4.6 * len(results)), dpi=100, squeeze=False)
    for row, res in enumerate(results):
        ws = res.prepared.workspace
        p = res.plan
        via = np.array([k == "via" for k in p.kind]) if len(p) else np.zeros(0, bool)
        for col, (h, v, drop) in enumerate(_AXES):
            ax = axes[row][col]
            for grid, color in ((ws.hematoma, "#ecd2bd"), (ws.tips, "#d6a77f")):
                if grid.voxels:
                    img, ext = _silhouette(grid, drop, grid.voxel_size)
                    ax.imshow(img, origin="lower", extent=ext, cmap=ListedColormap([(1, 1, 1, 0), color]),
                              interpolation="nearest")
            if len(p) > 1:
                xy = p.tip_ras[:, [_INDEX[h], _INDEX[v]]]
                segs = np.stack([xy[:-1], xy[1:]], axis=1)
                through_via = via[:-1] | via[1:]
                t = np.linspace(0, 1, len(segs))
                lc = LineCollection(segs[~through_via], array=t[~through_via], cmap="viridis", linewidths=0.6)
                ax.add_collection(lc)
                ax.add_collection(LineCollection(segs[through_via], colors="#888888", linewidths=0.4, alpha=0.5))
                ax.plot(*xy[0], marker="*", color="red", markersize=12)
            ax.set_xlabel(f"{h} (mm)")
            ax.set_ylabel(f"{v} (mm)")
            ax.set_aspect("equal")
            ax.autoscale_view()
        m = res.metrics
        name = titles[row] if titles else res.plan.params.planner
        axes[row][0].set_title(f"{name}: coverage {100 * m['coverage']:.1f} %, {m['visits']} visits, "
                               f"distQ {m['dist_q']:.0f}, distR3 {m['dist_r3']:.0f} mm", loc="left", fontsize=10)
    fig.tight_layout()
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"), suffix=".png")
    plt.close(fig)
