"""Pictures of plans: the tip path over the hematoma in three projections, one row per plan (PNG).

Each panel projects along one RAS axis: the hematoma's silhouette (light brown), the
margin-shrunk volume (darker), and the waypoints coloured from the start (dark blue)
to the end (yellow) over a thin line of the path; intermediate (via) configurations are
grey crosses. The start is a red star. A colour bar gives the order, a legend the
symbols, letters at the panel edges the patient directions.
"""

from __future__ import annotations

import os

import numpy as np

from ..atomic import write_with

#: Waypoint dots drawn per panel at most (every k-th beyond it; the path line is drawn whole).
MAX_DOTS = 5000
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


#: Letters at the low and high end of each RAS axis.
_ENDS = {"R": ("L", "R"), "A": ("P", "A"), "S": ("I", "S")}


def orientation_letters(ax, h: str, v: str) -> None:
    """Patient-direction letters at the panel edges (L/R, P/A, I/S) so a reader needs no legend."""
    kw = dict(transform=ax.transAxes, fontsize=11, fontweight="bold", color="#444444", ha="center", va="center")
    ax.text(0.02, 0.5, _ENDS[h][0], **kw)
    ax.text(0.98, 0.5, _ENDS[h][1], **kw)
    ax.text(0.5, 0.03, _ENDS[v][0], **kw)
    ax.text(0.5, 0.97, _ENDS[v][1], **kw)


def plot_plans(path: str | os.PathLike, results: list, titles: list[str] | None = None) -> None:
    """One row of three projections per plan result (see the module docstring), with a colour bar
    of the visiting order, a legend, and orientation letters on every panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap, Normalize
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    # a fixed layout (inches): matplotlib's constrained layout took 40 % of the drawing time
    height = 5.2 * len(results) + 0.5
    fig = plt.figure(figsize=(15, height), dpi=100)
    rows = fig.subfigures(len(results), 1, squeeze=False, hspace=0)[:, 0]
    for row, res in enumerate(results):
        legend_room = 0.5 * len(results) / height if row == len(results) - 1 else 0.0  # 0.5 in for the legend
        axes_row = rows[row].subplots(1, 3, gridspec_kw=dict(left=0.05, right=0.93, bottom=0.1 + legend_room,
                                                               top=0.9, wspace=0.28))
        ws = res.prepared.workspace
        p = res.plan
        via = np.array([k == "via" for k in p.kind]) if len(p) else np.zeros(0, bool)
        norm = Normalize(0, max(len(p) - 1, 1))
        for col, (h, v, drop) in enumerate(_AXES):
            ax = axes_row[col]
            for grid, color in ((ws.hematoma, "#ecd2bd"), (ws.tips, "#d6a77f")):
                if grid.voxels:
                    img, ext = _silhouette(grid, drop, grid.voxel_size)
                    ax.imshow(img, origin="lower", extent=ext, cmap=ListedColormap([(1, 1, 1, 0), color]),
                              interpolation="nearest")
            if len(p) > 1:
                xy = p.tip_ras[:, [_INDEX[h], _INDEX[v]]]
                # the path as one thin line, the waypoints coloured by their order over it; the line
                # segments into and out of sheathed vias in grey (a few thousand points draw in
                # milliseconds this way, where one coloured segment each took seconds)
                ax.plot(xy[:, 0], xy[:, 1], color="#555555", linewidth=0.25, alpha=0.5, rasterized=True)
                keep = ~via
                if keep.sum() > MAX_DOTS:  # a panel ~500 px wide shows no more dots than this apart
                    keep &= np.arange(len(keep)) % int(np.ceil(keep.sum() / MAX_DOTS)) == 0
                ax.scatter(xy[keep, 0], xy[keep, 1], c=np.nonzero(keep)[0], cmap="viridis", norm=norm, s=2,
                           linewidths=0, rasterized=True)
                if via.any():
                    ax.scatter(xy[via, 0], xy[via, 1], color="#888888", s=4, marker="x", linewidths=0.5, rasterized=True)
                ax.plot(*xy[0], marker="*", color="red", markersize=13, markeredgecolor="k", markeredgewidth=0.5)
            ax.set_xlabel(f"{h} (mm)")
            ax.set_ylabel(f"{v} (mm)")
            ax.set_title(f"seen along {'RAS'[drop]}", fontsize=9, color="#555555")
            ax.set_aspect("equal")
            ax.autoscale_view()
            orientation_letters(ax, h, v)
        m = res.metrics
        name = titles[row] if titles else res.plan.params.planner
        rows[row].suptitle(f"{name}: removes {100 * m['removed_fraction']:.0f} % of the {m['total_ml']:.1f} ml clot "
                           f"(residual {m['residual_ml']:.1f} ml, {m.get('aspiration_radius_mm', 2.0):g} mm suction), "
                           f"{m['waypoints']} waypoints, tip path {m['dist_r3']:.0f} mm, about {m['est_time_s'] / 60:.0f} min",
                           fontsize=11, fontweight="bold")
        if len(p) > 1:
            sm = plt.cm.ScalarMappable(norm=norm, cmap="viridis")
            bottom, top = axes_row[0].get_position().y0, axes_row[0].get_position().y1
            cb = rows[row].colorbar(sm, cax=rows[row].add_axes((0.945, bottom, 0.012, top - bottom)))
            cb.set_label("waypoint (visiting order)")
    handles = [Patch(color="#ecd2bd", label="hematoma"), Patch(color="#d6a77f", label="safety-margin volume (tip targets)"),
               Line2D([], [], color=plt.cm.viridis(0.6), marker="o", markersize=4, label="waypoints (colour: order)"),
               Line2D([], [], color="#888888", marker="x", linestyle="", label="via (inner tube sheathed)"),
               Line2D([], [], marker="*", color="red", markeredgecolor="k", linestyle="", markersize=11, label="start")]
    fig.legend(handles=handles, loc="lower center", ncol=5, frameon=False, fontsize=9)
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"), suffix=".png")
    plt.close(fig)


class Painter:
    """A child process that loads matplotlib while this one plans, then draws one picture of plans
    (:func:`plot_plans`) while this one writes the other files: on a machine with a second core the
    picture, the slowest file (0.3 s of imports, 1-2 s of drawing), costs the user little or no wait.

    ``draw(path, results, titles)`` hands the plans over (pickled through a temporary file), ``wait()``
    returns when the picture is written (:class:`VCPPError` if the child failed), ``cancel()`` stops the
    child (an interrupted or failed command). Where processes cannot be forked, ``draw`` draws at once."""

    def __init__(self):
        self.pid = None
        self._w = None
        self._job = None
        if not hasattr(os, "fork"):  # pragma: no cover - Windows: draw in this process
            return
        import signal

        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: get matplotlib ready, then wait for the plans
            code = 1
            try:
                signal.signal(signal.SIGINT, signal.SIG_DFL)  # Ctrl-C ends the child quietly; the parent reports
                os.close(w)
                _warm_matplotlib()
                with os.fdopen(r, "rb") as pipe:
                    name = pipe.read().decode()
                if name:
                    import pickle

                    with open(name, "rb") as f:
                        path, results, titles = pickle.load(f)
                    os.unlink(name)
                    plot_plans(path, results, titles)
                code = 0
            finally:
                os._exit(code)
        os.close(r)
        self.pid, self._w = pid, w

    def draw(self, path: str | os.PathLike, results: list, titles: list[str] | None = None) -> None:
        if self.pid is None:
            plot_plans(path, results, titles)
            return
        import pickle
        import tempfile

        fd, name = tempfile.mkstemp(prefix="vcpp-picture-", suffix=".pickle")
        with os.fdopen(fd, "wb") as f:
            pickle.dump((str(path), results, titles), f, protocol=pickle.HIGHEST_PROTOCOL)
        self._job = name
        os.write(self._w, name.encode())
        os.close(self._w)
        self._w = None

    def wait(self) -> None:
        if self.pid is None:
            return
        if self._w is not None:  # nothing to draw: let the child go
            os.close(self._w)
            self._w = None
        _, status = os.waitpid(self.pid, 0)
        self.pid = None
        self._forget_job()
        if status != 0:
            from ..errors import VCPPError

            raise VCPPError("drawing the picture of the plan failed (matplotlib): run again, or report it with "
                            "the plan.json")

    def cancel(self) -> None:
        if self._w is not None:
            os.close(self._w)
            self._w = None
        if self.pid is not None:
            import signal

            try:
                os.kill(self.pid, signal.SIGKILL)
                os.waitpid(self.pid, 0)
            except OSError:  # pragma: no cover - already gone
                pass
            self.pid = None
        self._forget_job()

    def _forget_job(self) -> None:
        if self._job and os.path.exists(self._job):
            os.unlink(self._job)
        self._job = None


def _warm_matplotlib() -> None:
    """Import matplotlib (Agg) and draw a tiny figure, so fonts and the renderer are loaded."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(1, 1), dpi=20)
    ax = fig.add_subplot()
    ax.set_title("x")
    ax.scatter([0], [0], c=[0], cmap="viridis")
    fig.savefig(io.BytesIO(), format="png")
    plt.close(fig)
