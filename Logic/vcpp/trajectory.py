"""Choosing the trajectory and the tube: candidates scored by the residual they leave.

Reachability, not the tour, limits what a trajectory can remove: a candidate (entry point,
tube) is scored without planning a tour, by the **predicted residual**: the hematoma's volume
minus what the suction (a ball of the aspiration radius) clears around every voxel the tip
can reach from that entry with that tube while keeping the margin. That is what a full plan
sweeps with the tip inside the margin, within the suction model's tolerance (a test compares
the two). Candidates whose straight part crosses a structure to avoid are refused by name.

Candidate entries: the control points of a markups file (``entry_region``: the surgeon's
region on the skull, e.g. a closed curve or a point list), or directions within a cone around
a given entry's direction (``cone_deg``), with the entry point at the given entry's distance
from the target. The target is given, or ``auto``: the point deepest inside the hematoma.
The best few get full plans; the ranking goes to a CSV, the best trajectories to Slicer
markups lines, the scores over the directions to a picture.
"""

from __future__ import annotations

import csv
import io
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from . import defaults
from .atomic import write_json, write_text, write_with
from .errors import VCPPError
from .plan.document import PlanRequest
from .robot.kinematics import resolve_robot

FORMAT = "vcpp-trajectory-search"
VERSION = 2  # 2: whole-clot figures (total_ml, residual_ml, removed_ml)


@dataclass
class Candidate:
    """One scored (entry, tube): RAS mm; ``residual_ml`` predicted; ``status`` ok or refused."""

    entry_ras: np.ndarray
    target_ras: np.ndarray
    tube: str
    status: str = "ok"
    reason: str = ""
    reachable_voxels: int = 0
    covered_ml: float = 0.0
    residual_ml: float = float("nan")
    angle_deg: float = 0.0  # from the reference direction
    azimuth_deg: float = 0.0

    def row(self, hematoma_ml: float) -> dict:
        return {"entry_r": self.entry_ras[0], "entry_a": self.entry_ras[1], "entry_s": self.entry_ras[2],
                "target_r": self.target_ras[0], "target_a": self.target_ras[1], "target_s": self.target_ras[2],
                "tube": self.tube, "status": self.status, "reason": self.reason,
                "reachable_voxels": self.reachable_voxels, "residual_ml": self.residual_ml,
                "removed_ml": self.covered_ml,
                "removed_fraction": self.covered_ml / hematoma_ml if hematoma_ml else 0.0,
                "angle_from_reference_deg": self.angle_deg, "azimuth_deg": self.azimuth_deg}


@dataclass
class SearchResult:
    """Every candidate (best first), the reference (given) trajectory's own score, and timing."""

    candidates: list[Candidate]
    hematoma_ml: float  # the whole clot, every piece
    target_ras: np.ndarray
    reference: Optional[Candidate]
    seconds: float
    params: dict = field(default_factory=dict)

    @property
    def best(self) -> list[Candidate]:
        return [c for c in self.candidates if c.status == "ok"]


def deepest_point(grid) -> np.ndarray:
    """The RAS point deepest inside a mask: the voxel centre farthest from the wall (ties: nearest the centroid)."""
    from scipy import ndimage

    if grid.voxels == 0:
        raise VCPPError("the hematoma is empty: there is no point inside it to aim at")
    d = ndimage.distance_transform_edt(grid.mask, sampling=grid.spacing)
    idx = np.argwhere(d >= d.max() - 1e-9)
    pts = grid.ijk_to_ras_points(idx)
    return pts[int(np.argmin(np.linalg.norm(pts - grid.centroid_ras(), axis=1)))]


def perpendicular_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors ``u, v`` with ``(u, v, axis)`` right-handed and orthonormal."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def cone_directions(axis: np.ndarray, cone_deg: float, n: int) -> np.ndarray:
    """``n`` unit directions evenly spread (a Fibonacci spiral) over the cap within ``cone_deg`` of ``axis``;
    the first is ``axis`` itself."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    if not (0 <= cone_deg <= 90):
        raise VCPPError(f"«cone_deg» must be between 0 and 90 degrees, got {cone_deg}")
    if n < 1:
        raise VCPPError(f"«candidates» must be at least 1, got {n}")
    cos_max = np.cos(np.deg2rad(cone_deg))
    k = np.arange(n)
    z = 1 - (1 - cos_max) * (k / max(n - 1, 1)) if n > 1 else np.ones(1)
    phi = k * np.pi * (3 - np.sqrt(5))
    r = np.sqrt(np.clip(1 - z * z, 0, None))
    local = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    u, v = perpendicular_basis(axis)  # rotate +z onto the axis
    return local @ np.stack([u, v, axis])


_SHARED: dict = {}  # the inputs every candidate shares (the hematoma, its margin, obstacles, target)


def reachable_tips(request: PlanRequest, grid, margin, robot, entry, target, obstacles) -> tuple[int, np.ndarray]:
    """How many voxels of ``margin``'s shrunk volume the tip reaches from ``entry`` toward ``target``
    (RAS mm) with ``robot``, and their centres (RAS mm): what a trajectory is scored by."""
    from .planning.workspace import build_workspace, compute_reachability
    from .robot.entry import EntryFrame

    frame = EntryFrame.from_points(entry, target, request.standoff)
    reach = compute_reachability(build_workspace(grid, margin, robot, frame, request.body, obstacles))
    return int(reach.reachable_voxels), reach.tips_ras[reach.reachable]


def _score_one(job: tuple[int, np.ndarray, str]) -> Candidate:
    from .planning.metrics import cleared_ml

    _, e, tube = job
    sh = _SHARED
    request, lv, margin, obstacles, target = sh["request"], sh["lv"], sh["margin"], sh["obstacles"], sh["target"]
    c = Candidate(np.asarray(e, float), np.asarray(target, float), tube)
    try:
        c.reachable_voxels, tips = reachable_tips(request, lv.grid, margin, resolve_robot(tube), e, target, obstacles)
        # what suction at every reachable voxel clears of the whole clot (every piece counts)
        c.covered_ml = cleared_ml(lv.clot, tips, request.aspiration_radius_mm)
        c.residual_ml = lv.clot.volume_ml - c.covered_ml
    except VCPPError as exc:  # e.g. the straight part crosses a structure to avoid
        c.status, c.reason = "refused", str(exc)
    return c


def score_candidates(request: PlanRequest, entries: np.ndarray, target: np.ndarray, tubes: Sequence[str],
                     hematoma=None, progress: Optional[Callable[[int, int, str], None]] = None
                     ) -> tuple[list[Candidate], object]:
    """Score every (entry, tube): reachability and the suction ball, no tour. Returns the candidates
    (in input order) and the loaded hematoma. One process: forked workers were slower on this
    2-vCPU machine (9.4 s against 6.8 s for 200 candidates of the 72 ml case)."""
    from .planning.pipeline import load_obstacles, warm_up
    from .volume.io import load_hematoma
    from .volume.margin import apply_margin

    warm_up()
    lv = hematoma or load_hematoma(request.input, request.segment, request.label, request.voxel_size,
                                   request.component)
    for t in tubes:
        resolve_robot(t)  # a bad tube name is an error before any work
    _SHARED.update(request=request, lv=lv, margin=apply_margin(lv.grid, request.margin_mm, request.margin_method),
                   obstacles=load_obstacles(request), target=np.asarray(target, float))
    jobs = [(i, e, tube) for i, e in enumerate(entries) for tube in tubes]
    out: list[Candidate] = []
    for job in jobs:
        out.append(_score_one(job))
        if progress:
            progress(len(out), len(jobs), f"candidate trajectories ({job[2]})")
    return out, lv


def search(request: PlanRequest, target: str | Sequence[float] = "auto", entry_region: Optional[str] = None,
           cone_deg: float = 30.0, candidates: int = 50, tubes: Sequence[str] = (defaults.TUBE,),
           progress: Optional[Callable[[int, int, str], None]] = None, hematoma=None) -> SearchResult:
    """Rank candidate trajectories for ``request``'s hematoma (see the module docstring).

    ``request.entry_ras`` is the reference entry: the cone is around its direction and its
    distance from the target places the candidate entries; ``entry_region`` (a markups file)
    gives the candidate entries instead. ``hematoma`` (a loaded volume) is used instead of reading
    ``request.input`` (the Slicer module passes a segment in memory)."""
    from .volume.io import load_hematoma
    from .volume.markups import read_control_points

    t0 = time.perf_counter()
    lv = hematoma or load_hematoma(request.input, request.segment, request.label, request.voxel_size,
                                   request.component)
    tgt = deepest_point(lv.grid) if isinstance(target, str) and target == "auto" else np.asarray(target, float)
    if tgt.shape != (3,) or not np.all(np.isfinite(tgt)):
        raise VCPPError(f"«target» must be R,A,S or 'auto', got {target!r}")
    ref_entry = np.asarray(request.entry_ras, float)
    if np.linalg.norm(ref_entry - tgt) < 1e-6:
        raise VCPPError("the entry point is the target: give an entry point on the skull")
    if entry_region:
        _, entries = read_control_points(entry_region)
        if len(entries) == 0:
            raise VCPPError(f"{entry_region} has no control points: mark the entry region first")
    else:
        axis = (tgt - ref_entry) / np.linalg.norm(tgt - ref_entry)
        dist = np.linalg.norm(tgt - ref_entry)
        entries = tgt - cone_directions(axis, cone_deg, candidates) * dist
    tubes = list(tubes)
    if not tubes:
        raise VCPPError("name at least one tube («tubes»)")
    scored, _ = score_candidates(request, entries, tgt, tubes, hematoma=lv, progress=progress)
    ref_axis = (tgt - ref_entry) / np.linalg.norm(tgt - ref_entry)
    u, v = perpendicular_basis(ref_axis)
    for c in scored:
        d = (c.target_ras - c.entry_ras) / np.linalg.norm(c.target_ras - c.entry_ras)
        c.angle_deg = float(np.degrees(np.arccos(np.clip(d @ ref_axis, -1, 1))))
        c.azimuth_deg = float(np.degrees(np.arctan2(d @ v, d @ u)))
    # the surgeon's own trajectory (entry -> given target, given tube), scored the same way
    reference, _ = score_candidates(request, ref_entry[None], np.asarray(request.target_ras, float),
                                    [request.robot.name or defaults.TUBE], hematoma=lv)
    ranked = sorted(scored, key=lambda c: (c.status != "ok", c.residual_ml if c.status == "ok" else 0.0,
                                           c.angle_deg))
    params = {"target": "auto" if isinstance(target, str) else list(map(float, tgt)), "entry_region": entry_region,
              "cone_deg": cone_deg, "candidates": int(candidates), "tubes": tubes,
              "aspiration_radius_mm": request.aspiration_radius_mm, "margin_mm": request.margin_mm}
    return SearchResult(ranked, lv.clot.volume_ml, tgt, reference[0], time.perf_counter() - t0, params)


def ranking_csv(result: SearchResult) -> str:
    rows = [c.row(result.hematoma_ml) for c in result.candidates]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["rank", *rows[0].keys()] if rows else ["rank"], lineterminator="\n")
    w.writeheader()
    for i, r in enumerate(rows):
        w.writerow({"rank": i + 1, **{k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()}})
    return buf.getvalue()


def plot_search(path: str | os.PathLike, result: SearchResult, best: int = 3) -> None:
    """Predicted residual over the candidate directions (angle from the reference, azimuth), per tube."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [c for c in result.candidates if c.status == "ok"]
    tubes = list(dict.fromkeys(c.tube for c in result.candidates))
    fig, axes = plt.subplots(1, len(tubes), figsize=(4.6 * len(tubes) + 1, 4.4), dpi=100, squeeze=False,
                             subplot_kw={"projection": "polar"}, layout="constrained")
    vals = [c.residual_ml for c in ok]
    vmin, vmax = (min(vals), max(vals)) if vals else (0, 1)
    for ax, tube in zip(axes[0], tubes):
        cs = [c for c in ok if c.tube == tube]
        sc = ax.scatter([np.radians(c.azimuth_deg) for c in cs], [c.angle_deg for c in cs], c=[c.residual_ml for c in cs],
                        cmap="viridis_r", vmin=vmin, vmax=vmax, s=28)
        ref = [c for c in result.candidates if c.status != "ok" and c.tube == tube]
        ax.scatter([np.radians(c.azimuth_deg) for c in ref], [c.angle_deg for c in ref], marker="x", color="red", s=30,
                   label="refused (crosses a structure)" if ref else None)
        top = [c for c in ok[:best] if c.tube == tube]
        ax.scatter([np.radians(c.azimuth_deg) for c in top], [c.angle_deg for c in top], marker="*", s=180,
                   facecolors="none", edgecolors="k", label="best")
        ax.set_title(f"tube {tube}", fontsize=10)
        ax.set_rlabel_position(90)
        ax.legend(loc="lower left", fontsize=7, bbox_to_anchor=(-0.1, -0.15))
    if ok:
        cb = fig.colorbar(sc, ax=list(axes[0]), fraction=0.03)
        cb.set_label("predicted residual (ml)")
    fig.suptitle(f"Candidate directions: radius = degrees from the reference trajectory, angle = azimuth; "
                 f"{result.hematoma_ml:.1f} ml clot (all pieces)", fontsize=10)
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"), suffix=".png")
    plt.close(fig)


def write_search(result: SearchResult, out_dir: str | os.PathLike, best: int = 3) -> dict[str, Path]:
    """ranking.csv, search.json, the best trajectories as markups lines, the picture."""
    from .volume.markups import write_trajectory

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"ranking": out / "ranking.csv", "summary": out / "search.json", "picture": out / "directions.png"}
    write_text(files["ranking"], ranking_csv(result))
    for i, c in enumerate(result.best[:best]):
        files[f"trajectory_{i + 1}"] = out / f"trajectory_{i + 1}.mrk.json"
        write_trajectory(files[f"trajectory_{i + 1}"], c.entry_ras, c.target_ras, name=f"VCPP suggested {i + 1} ({c.tube})")
    ref = result.reference
    write_json(files["summary"], {
        "format": FORMAT, "version": VERSION, "parameters": result.params, "total_ml": result.hematoma_ml,
        "target_ras": result.target_ras.tolist(), "seconds": result.seconds,
        "reference": None if ref is None else ref.row(result.hematoma_ml) | {"entry_ras": ref.entry_ras.tolist()},
        "best": [c.row(result.hematoma_ml) for c in result.best[:best]],
        "refused": sum(c.status != "ok" for c in result.candidates)})
    plot_search(files["picture"], result, best)
    return files
