"""Pictures of plans: the tip path inside the hematoma, one panel per plan (PNG, off-screen)."""

from __future__ import annotations

import os

import numpy as np

from .atomic import write_with


def _boundary_points(mask: np.ndarray) -> np.ndarray:
    from scipy import ndimage

    inner = ndimage.binary_erosion(mask)
    return np.argwhere(mask & ~inner)


def plot_plans(path: str | os.PathLike, results: list, titles: list[str] | None = None) -> None:
    """One 3-D panel per plan result: hematoma wall (dots), visits coloured by order, vias in grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(6 * len(results), 5.5), dpi=110)
    for n, res in enumerate(results):
        ax = fig.add_subplot(1, len(results), n + 1, projection="3d")
        ws = res.prepared.workspace
        wall = ws.hematoma.ijk_to_ras_points(_boundary_points(ws.hematoma.mask))
        if len(wall) > 4000:
            wall = wall[np.random.default_rng(0).choice(len(wall), 4000, replace=False)]
        ax.scatter(*wall.T, s=1, c="#d9a07a", alpha=0.25, depthshade=False)
        p = res.plan
        if len(p):
            tips = p.tip_ras
            ax.plot(*tips.T, lw=0.4, c="#555555", alpha=0.6)
            vis = p.visit_mask
            ax.scatter(*tips[vis].T, s=1.5, c=np.arange(vis.sum()), cmap="viridis", depthshade=False)
            ax.scatter(*tips[0], s=40, c="red", marker="*")
        m = res.metrics
        title = (titles[n] if titles else res.plan.params.planner) + (
            f"\ncoverage {100 * m['coverage']:.1f} %  distQ {m['dist_q']:.0f}  distR3 {m['dist_r3']:.0f} mm"
        )
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("R (mm)")
        ax.set_ylabel("A (mm)")
        ax.set_zlabel("S (mm)")
    fig.tight_layout()
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"), suffix=".png")
    plt.close(fig)
