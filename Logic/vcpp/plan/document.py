"""The plan document: what a plan is made from and what it is, typed, with ``plan.json`` I/O.

``plan.json`` (format ``vcpp-plan``, version 1) is read here and nowhere else: the robot
link, the re-planner, the comparison, the aspiration model, the command line and the Slicer
module all take a :class:`PlanDocument`. This module needs numpy and the robot's kinematics
only, so executing a plan loads no planner, numba, scipy or matplotlib.

Frames and units: ``tip_ras`` and every point in RAS millimetres; ``q`` is
``(beta1 mm, beta2 mm, alpha rad)``; ``robot_to_ras`` a 4x4 robot-frame -> RAS matrix;
``voxel`` an index ``[i, j, k]`` of the planning grid (``grid_ijk_to_ras``), ``-1`` where a
waypoint visits no voxel (vias, a start configuration given by the user).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Literal, Optional

import numpy as np

from .. import __version__, defaults
from ..atomic import write_text
from ..errors import PlanFileError, VCPPError
from ..robot.kinematics import Robot, robot_by_name

PLAN_FORMAT = "vcpp-plan"
PLAN_VERSION = 1
KINDS = ("start", "visit", "via", "final")

MarginMethod = Literal["distance", "centroid"]
BodyMode = Literal["hematoma", "shrunk"]
Vec3 = tuple[float, float, float]


def _vec3(v: Any, what: str) -> Optional[Vec3]:
    if v is None:
        return None
    a = np.asarray(v, float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise VCPPError(f"{what} must be three finite numbers, got {v}")
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(frozen=True)
class PlannerParams:
    """Planner parameters with the paper's defaults (lengths in mm, RAS points).

    ``planner`` names a registered planner (:mod:`vcpp.planning.registry`, which checks the name
    when the plan is made); ``start_ras`` /
    ``final_ras`` pick the voxels nearest those points as first / last; ``start_q`` starts
    from a robot configuration instead (re-planning from where the robot is).
    """

    planner: str = defaults.PLANNER
    weights: tuple[float, float, float] = defaults.WEIGHTS
    shells: int = defaults.SHELLS
    jump_mm: float = defaults.JUMP_MM
    seed: int = defaults.SEED
    start_ras: Optional[Vec3] = None
    final_ras: Optional[Vec3] = None
    start_q: Optional[Vec3] = None

    def __post_init__(self) -> None:
        # the planner's name is checked where planners are known (the planning floor), not here
        if not isinstance(self.planner, str) or not self.planner:
            raise VCPPError(f"the planner must be named, got {self.planner!r}")
        w = np.asarray(self.weights, float)
        if w.shape != (3,) or np.any(w < 0) or not np.all(np.isfinite(w)) or w.sum() <= 0:
            raise VCPPError(f"«weights» must be three non-negative numbers, not all zero, got {self.weights}")
        if int(self.shells) < 1:
            raise VCPPError(f"«shells» must be at least 1, got {self.shells}")
        if not (np.isfinite(self.jump_mm) and self.jump_mm > 0):
            raise VCPPError(f"«jump_mm» must be a positive number of mm, got {self.jump_mm}")
        object.__setattr__(self, "weights", tuple(float(x) for x in w))
        for name in ("start_ras", "final_ras", "start_q"):
            object.__setattr__(self, name, _vec3(getattr(self, name), name))

    def to_dict(self) -> dict:
        return {
            "planner": self.planner,
            "weights": list(self.weights),
            "shells": int(self.shells),
            "jump_mm": float(self.jump_mm),
            "seed": int(self.seed),
            "start_ras": list(self.start_ras) if self.start_ras is not None else None,
            "final_ras": list(self.final_ras) if self.final_ras is not None else None,
            "start_q": list(self.start_q) if self.start_q is not None else None,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "PlannerParams":
        """The inverse of :meth:`to_dict`; missing keys take the defaults, unknown keys are an error."""
        known = {f.name for f in fields(cls)}
        extra = set(d) - known
        if extra:
            raise VCPPError(f"unknown planner parameter(s) {sorted(extra)}: the plan was written by another VCPP")
        return cls(**d)


@dataclass
class PlanRequest:
    """Everything a plan is made from (mm, RAS, rad): the input file, the trajectory, the robot,
    the margin and the planner parameters."""

    input: str
    entry_ras: Vec3
    target_ras: Vec3
    robot: Robot = field(default_factory=lambda: robot_by_name(defaults.TUBE))
    segment: Optional[str] = None
    label: Optional[int] = None
    component: Any = "largest"
    voxel_size: float = defaults.VOXEL_SIZE_MM
    margin_mm: float = defaults.MARGIN_MM
    margin_method: MarginMethod = defaults.MARGIN_METHOD  # type: ignore[assignment]
    body: BodyMode = "hematoma"
    standoff: float = 0.0
    avoid: list[str] = field(default_factory=list)
    avoid_files: list[str] = field(default_factory=list)
    clearance_mm: float = defaults.CLEARANCE_MM
    aspiration_radius_mm: float = defaults.ASPIRATION_RADIUS_MM
    dwell_s: float = defaults.DWELL_S
    params: PlannerParams = field(default_factory=PlannerParams)

    def __post_init__(self) -> None:
        self.entry_ras = _vec3(self.entry_ras, "the entry point")  # type: ignore[assignment]
        self.target_ras = _vec3(self.target_ras, "the target point")  # type: ignore[assignment]
        checks = {"«voxel_size»": (self.voxel_size, False), "«margin_mm»": (self.margin_mm, True),
                  "«aspiration_radius_mm»": (self.aspiration_radius_mm, True), "«clearance_mm»": (self.clearance_mm, True),
                  "«standoff»": (self.standoff, True), "«dwell_s»": (self.dwell_s, True)}
        for option, (v, zero_ok) in checks.items():
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise VCPPError(f"{option} must be a number of {'s' if option == '«dwell_s»' else 'mm'}, got {v!r}") from None
            if not np.isfinite(v) or v < 0 or (v == 0 and not zero_ok):
                unit = "s" if option == "«dwell_s»" else "mm"
                raise VCPPError(f"{option} must be a {'non-negative' if zero_ok else 'positive'} number of {unit}, got {v}")
        if self.margin_method not in ("distance", "centroid"):
            raise VCPPError(f"«margin_method» must be 'distance' or 'centroid', got {self.margin_method!r}")
        if self.body not in ("hematoma", "shrunk"):
            raise VCPPError(f"«body» must be 'hematoma' or 'shrunk', got {self.body!r}")

    def with_params(self, **changes: Any) -> "PlanRequest":
        """A copy with some planner parameters changed."""
        return replace(self, params=replace(self.params, **changes))

    def to_dict(self) -> dict:
        return {
            "input": self.input,
            "segment": self.segment,
            "label": self.label,
            "component": self.component,
            "entry_ras": [float(v) for v in self.entry_ras],
            "target_ras": [float(v) for v in self.target_ras],
            "standoff_mm": self.standoff,
            "voxel_size_mm": self.voxel_size,
            "margin_mm": self.margin_mm,
            "margin_method": self.margin_method,
            "body": self.body,
            "avoid": list(self.avoid),
            "avoid_files": list(self.avoid_files),
            "clearance_mm": self.clearance_mm,
            "aspiration_radius_mm": self.aspiration_radius_mm,
            "dwell_s": self.dwell_s,
            "robot": self.robot.to_dict(),
            "planner": self.params.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "PlanRequest":
        """The inverse of :meth:`to_dict` (the ``inputs`` of a ``plan.json``)."""
        try:
            return cls(input=d["input"], entry_ras=d["entry_ras"], target_ras=d["target_ras"],
                       robot=Robot.from_dict(d["robot"]), segment=d.get("segment"), label=d.get("label"),
                       component=d.get("component") or "largest",
                       voxel_size=float(d.get("voxel_size_mm", defaults.VOXEL_SIZE_MM)),
                       margin_mm=float(d.get("margin_mm", defaults.MARGIN_MM)),
                       margin_method=d.get("margin_method", defaults.MARGIN_METHOD),
                       body=d.get("body", "hematoma"), standoff=float(d.get("standoff_mm", 0.0)),
                       avoid=list(d.get("avoid", [])), avoid_files=list(d.get("avoid_files", [])),
                       clearance_mm=float(d.get("clearance_mm", defaults.CLEARANCE_MM)),
                       aspiration_radius_mm=float(d.get("aspiration_radius_mm", defaults.ASPIRATION_RADIUS_MM)),
                       dwell_s=float(d.get("dwell_s", defaults.DWELL_S)),
                       params=PlannerParams.from_dict(d.get("planner", {})))
        except (KeyError, TypeError) as exc:
            raise VCPPError(f"the plan's inputs are incomplete ({exc})") from None


def visit_mask(kind: list[str], voxel: np.ndarray) -> np.ndarray:
    """The one rule of which waypoints visit a voxel: a voxel index (``-1`` rows visit none: vias, a
    start configuration given by the user) on a waypoint that is not a via."""
    if not len(kind):
        return np.zeros(0, bool)
    return (np.asarray(voxel)[:, 0] >= 0) & np.array([k != "via" for k in kind], bool)


@dataclass
class Waypoints:
    """The waypoints of a plan, the one container the planner fills and the plan document keeps.

    ``kind`` (n,) of :data:`KINDS`, ``q`` (n, 3) configurations (beta1 mm, beta2 mm, alpha rad),
    ``tip_ras`` (n, 3) their tips (RAS mm), ``voxel`` (n, 3) int planning-grid indices with ``-1`` rows
    where no voxel is visited."""

    kind: list[str]
    q: np.ndarray
    tip_ras: np.ndarray
    voxel: np.ndarray

    def __len__(self) -> int:
        return len(self.kind)

    @property
    def visit_mask(self) -> np.ndarray:
        """Waypoints that visit a voxel of the planning grid (:func:`visit_mask`)."""
        return visit_mask(self.kind, self.voxel)

    def visited_voxels(self) -> np.ndarray:
        """(m, 3) planning-grid indices of the visited voxels, in visiting order."""
        return self.voxel[self.visit_mask]


@dataclass
class PlanDocument(Waypoints):
    """A plan as written to and read from ``plan.json`` (see the module docstring for frames): its
    :class:`Waypoints` and what it was made from. ``swept`` (n,), optional: the
    share of the hematoma's voxels the tip path has swept (the ``swept_coverage`` rule) once it
    reaches each waypoint, what an execution reports as its progress; ``suction`` (n,) bool,
    optional: whether suction is on during the move into each waypoint (off for moves that leave the
    margin, the sheathed vias and the first waypoint; a plan without it reads as suction on throughout).
    """

    request: Optional[PlanRequest] = None  # None for a plan made elsewhere that says only how to move
    robot: Optional[Robot] = None
    robot_to_ras: Optional[np.ndarray] = None
    grid_ijk_to_ras: Optional[np.ndarray] = None
    grid_shape: Optional[tuple[int, int, int]] = None
    entry_axis: dict = field(default_factory=dict)
    shell_width_mm: float = 0.0
    metrics: dict = field(default_factory=dict)
    timing: dict = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    vcpp_version: str = __version__
    source: str = ""  # the file it was read from, for messages
    swept: Optional[np.ndarray] = None  # (n,) share of the hematoma swept up to each waypoint, if known
    suction: Optional[np.ndarray] = None  # (n,) suction on during the move into each waypoint, if known

    def __post_init__(self) -> None:
        if self.robot is None or self.robot_to_ras is None:
            raise PlanFileError("a plan document needs its robot and robot_to_ras")

    @property
    def plan_id(self) -> str:
        """A stable id of the plan's motion: SHA-256 of its waypoint configurations (little-endian f8)."""
        return hashlib.sha256(np.ascontiguousarray(self.q, "<f8").tobytes()).hexdigest()[:20]

    def to_dict(self) -> dict:
        """The ``plan.json`` content without the waypoints (see :meth:`write` for those)."""
        return {
            "format": PLAN_FORMAT,
            "version": PLAN_VERSION,
            "vcpp_version": self.vcpp_version,
            "units": {"q": ["mm", "mm", "rad"], "tip_ras": "mm (RAS)", "voxel": "index [i, j, k] of the planning grid"},
            "inputs": None if self.request is None else self.request.to_dict(),
            "robot": self.robot.to_dict(),
            "robot_to_ras": np.asarray(self.robot_to_ras, float).tolist(),
            "grid": None if self.grid_ijk_to_ras is None else
            {"ijk_to_ras": np.asarray(self.grid_ijk_to_ras, float).tolist(), "shape": list(self.grid_shape or ())},
            "entry_axis": self.entry_axis,
            "shell_width_mm": self.shell_width_mm,
            "metrics": self.metrics,
            "timing": self.timing,
            "notes": list(self.notes),
            "warnings": list(self.warnings),
        }

    def waypoint_dicts(self) -> list[dict]:
        """The waypoints as ``plan.json`` lists them (index, kind, q, tip_ras, voxel when visited)."""
        qs, tips, vox, visit = self.q.tolist(), self.tip_ras.tolist(), self.voxel.tolist(), self.visit_mask.tolist()
        out = []
        for i, k in enumerate(self.kind):
            w = {"index": i, "kind": k, "q": qs[i], "tip_ras": tips[i]}
            if visit[i]:
                w["voxel"] = vox[i]
            if self.swept is not None:
                w["swept"] = round(float(self.swept[i]), 6)
            if self.suction is not None:
                w["suction"] = bool(self.suction[i])
            out.append(w)
        return out

    def dumps(self) -> str:
        """``plan.json`` text: the header indented, one compact line per waypoint. The waypoint lines
        are formatted directly (``repr`` of a float is what json writes), a third of the time of
        building a dict per waypoint for the encoder; the same JSON document as the encoder's."""
        for what, a in (("q", self.q), ("tip_ras", self.tip_ras)):
            if len(a) and not np.all(np.isfinite(a)):
                raise PlanFileError(f"the plan has a non-finite {what}: it cannot be written")
        head = json.dumps(self.to_dict(), indent=1, allow_nan=False)
        qs, tips, vox, visit = self.q.tolist(), self.tip_ras.tolist(), self.voxel.tolist(), self.visit_mask.tolist()
        swept = None if self.swept is None else [round(float(v), 6) for v in self.swept]
        suction = None if self.suction is None else [bool(v) for v in self.suction]
        rows = []
        for i, k in enumerate(self.kind):
            q, t = qs[i], tips[i]
            row = (f'  {{"index": {i}, "kind": "{k}", "q": [{q[0]!r}, {q[1]!r}, {q[2]!r}], '
                   f'"tip_ras": [{t[0]!r}, {t[1]!r}, {t[2]!r}]')
            if visit[i]:
                v = vox[i]
                row += f', "voxel": [{v[0]}, {v[1]}, {v[2]}]'
            if swept is not None:
                row += f', "swept": {swept[i]!r}'
            if suction is not None:
                row += f', "suction": {"true" if suction[i] else "false"}'
            rows.append(row + "}")
        return head[:-2] + ',\n "waypoints": [\n' + ",\n".join(rows) + "\n ]\n}\n"

    def write(self, path: str | os.PathLike) -> Path:
        """Write ``plan.json`` atomically."""
        write_text(path, self.dumps())
        return Path(path)

    @classmethod
    def from_dict(cls, doc: Any, source: str = "the plan") -> "PlanDocument":
        """Validate a parsed ``plan.json``: format, version, robot, waypoint kinds, finite numbers."""
        p = source
        if not isinstance(doc, dict) or doc.get("format") != PLAN_FORMAT:
            raise PlanFileError(f"{p} is not a VCPP plan (format must be '{PLAN_FORMAT}')")
        if doc.get("version") != PLAN_VERSION:
            raise PlanFileError(f"{p} has plan version {doc.get('version')}; this VCPP reads version {PLAN_VERSION}")
        wps = doc.get("waypoints")
        if not isinstance(wps, list):
            raise PlanFileError(f"{p}: 'waypoints' must be a list")
        try:
            kind = [w["kind"] for w in wps]
            q = np.array([w["q"] for w in wps], float).reshape(-1, 3)
            tip = np.array([w["tip_ras"] for w in wps], float).reshape(-1, 3)
        except (KeyError, TypeError, ValueError):
            raise PlanFileError(f"{p}: every waypoint needs a 'kind', 3 numbers 'q' and 3 numbers 'tip_ras'") from None
        if len(q) != len(wps) or len(tip) != len(wps):
            raise PlanFileError(f"{p}: every waypoint needs 3 numbers 'q' and 3 numbers 'tip_ras'")
        bad = np.nonzero(~(np.all(np.isfinite(q), axis=1) & np.all(np.isfinite(tip), axis=1)))[0]
        if len(bad):
            raise PlanFileError(f"{p}: waypoint {bad[0]} must have 3 finite q values and 3 finite tip_ras values")
        for i, (w, k) in enumerate(zip(wps, kind)):
            if k not in KINDS:
                raise PlanFileError(f"{p}: waypoint {i} has kind '{k}', expected one of {KINDS}")
            if w.get("index", i) != i:
                raise PlanFileError(f"{p}: waypoint {i} carries index {w.get('index')}: the plan file is damaged")
        voxel = np.full((len(wps), 3), -1, np.int64)
        for i, w in enumerate(wps):
            if "voxel" in w:
                voxel[i] = w["voxel"]
        swept = None  # optional: the share of the hematoma swept up to each waypoint (older plans lack it)
        if wps and all("swept" in w for w in wps):
            try:
                swept = np.array([w["swept"] for w in wps], float)
            except (TypeError, ValueError):
                raise PlanFileError(f"{p}: 'swept' of every waypoint must be a number") from None
            if not np.all(np.isfinite(swept) & (swept >= 0) & (swept <= 1)):
                raise PlanFileError(f"{p}: 'swept' of every waypoint must be a share between 0 and 1")
        suction = None  # optional: suction on or off during the move into each waypoint (older plans: on)
        if wps and all("suction" in w for w in wps):
            if not all(isinstance(w["suction"], bool) for w in wps):
                raise PlanFileError(f"{p}: 'suction' of every waypoint must be true or false")
            suction = np.array([w["suction"] for w in wps], bool)
        try:
            robot = Robot.from_dict(doc["robot"])
            robot_to_ras = np.array(doc["robot_to_ras"], float)
        except (KeyError, TypeError, ValueError) as exc:
            raise PlanFileError(f"{p} has no usable robot description or robot_to_ras ({exc})") from None
        if robot_to_ras.shape != (4, 4) or not np.all(np.isfinite(robot_to_ras)):
            raise PlanFileError(f"{p}: robot_to_ras must be a finite 4x4 matrix")
        g = doc.get("grid") or None
        return cls(
            request=PlanRequest.from_dict(doc["inputs"]) if doc.get("inputs") else None, robot=robot,
            robot_to_ras=robot_to_ras,
            kind=kind, q=q, tip_ras=tip, voxel=voxel,
            grid_ijk_to_ras=None if g is None else np.array(g["ijk_to_ras"], float),
            grid_shape=None if g is None else tuple(int(v) for v in g["shape"]),
            entry_axis=dict(doc.get("entry_axis") or {}), shell_width_mm=float(doc.get("shell_width_mm") or 0.0),
            metrics=dict(doc.get("metrics") or {}), timing=dict(doc.get("timing") or {}),
            notes=list(doc.get("notes") or []), warnings=list(doc.get("warnings") or []),
            vcpp_version=str(doc.get("vcpp_version", "")), source=p, swept=swept, suction=suction)

    def inputs(self, what: str) -> PlanRequest:
        """What the plan was made from, needed for ``what``; a clear error for a plan without inputs."""
        if self.request is None:
            raise PlanFileError(f"{self.source} does not say what it was planned from ('inputs'), which {what} needs: "
                                "use a plan.json written by vcpp plan")
        return self.request

    def check_limits(self) -> None:
        """Every waypoint within the robot's joint limits, else :class:`PlanFileError` naming the first."""
        if len(self) == 0:
            raise PlanFileError(f"{self.source} has no waypoints: nothing to execute")
        bad = np.nonzero(~self.robot.within_limits(self.q))[0]
        if len(bad):
            raise PlanFileError(f"waypoint {bad[0]} of {self.source} is outside the joint limits: the plan was not sent")


def load_plan(path: str | os.PathLike) -> PlanDocument:
    """Read and validate a ``plan.json`` (see :meth:`PlanDocument.from_dict`)."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PlanFileError(f"plan file {p} does not exist") from None
    except (OSError, ValueError) as exc:
        raise PlanFileError(f"{p} is not a readable plan file ({exc})") from None
    return PlanDocument.from_dict(doc, str(p))
