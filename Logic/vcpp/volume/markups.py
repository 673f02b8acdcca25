"""Slicer markups JSON (``.mrk.json``): trajectory lines in, path curves out.

Files are written in LPS as Slicer writes them and read in either system
(the ``coordinateSystem`` field says which); the API is RAS mm.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..atomic import write_json, write_text
from ..errors import VCPPError

SCHEMA = "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/markups-schema-v1.0.3.json#"
_FLIP = np.array([-1.0, -1.0, 1.0])


def _control_point(n: int, label: str, lps: list[float]) -> dict:
    return {
        "id": str(n),
        "label": label,
        "description": "",
        "associatedNodeID": "",
        "position": lps,
        "orientation": [-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0],
        "selected": True,
        "locked": False,
        "visibility": True,
        "positionStatus": "defined",
    }


def markups_document(kind: str, points_ras: np.ndarray, labels: list[str], name: str, color=(1.0, 0.5, 0.0)) -> dict:
    """A markups JSON document holding one markup of type ``kind`` (``Line``, ``Curve``, ``Fiducial``)."""
    pts = np.asarray(points_ras, float).reshape(-1, 3)
    return {
        "@schema": SCHEMA,
        "markups": [
            {
                "type": kind,
                "name": name,
                "coordinateSystem": "LPS",
                "coordinateUnits": "mm",
                "locked": False,
                "fixedNumberOfControlPoints": False,
                "labelFormat": "%N-%d",
                "lastUsedControlPointNumber": len(pts),
                "controlPoints": [_control_point(i + 1, labels[i], p) for i, p in enumerate((pts * _FLIP).tolist())],
                "measurements": [],
                "display": {"visibility": True, "opacity": 1.0, "color": list(color), "selectedColor": list(color)},
            }
        ],
    }


def write_markups(path: str | os.PathLike, kind: str, points_ras: np.ndarray, labels: list[str] | None = None,
                  name: str = "VCPP", color=(1.0, 0.5, 0.0)) -> None:
    """Write control points (RAS mm) as a Slicer markups file, atomically."""
    pts = np.asarray(points_ras, float).reshape(-1, 3)
    labels = labels or [f"{name}-{i + 1}" for i in range(len(pts))]
    doc = markups_document(kind, pts, labels, name, color)
    if len(pts) <= 100:
        write_json(path, doc)
    else:  # thousands of points: json's C encoder (no indent), a second instead of tens
        write_text(path, json.dumps(doc, allow_nan=False) + "\n")


def write_trajectory(path: str | os.PathLike, entry_ras: np.ndarray, target_ras: np.ndarray, name: str = "Trajectory") -> None:
    """The surgeon's trajectory as a markups line: control point 1 = entry, 2 = target."""
    write_markups(path, "Line", np.vstack([entry_ras, target_ras]), ["Entry", "Target"], name, (0.2, 0.9, 0.2))


def read_control_points(path: str | os.PathLike) -> tuple[str, np.ndarray]:
    """The type and RAS control points of the first markup in a ``.mrk.json`` file."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
        markup = doc["markups"][0]
        cps = markup["controlPoints"]
        pts = np.array([cp["position"] for cp in cps], dtype=float).reshape(-1, 3)
    except FileNotFoundError:
        raise VCPPError(f"markups file {p} does not exist") from None
    except (OSError, ValueError, KeyError, IndexError, TypeError) as exc:
        raise VCPPError(f"{p} is not a Slicer markups JSON file ({exc.__class__.__name__}: {exc})") from None
    system = str(markup.get("coordinateSystem", "LPS")).upper()
    if system == "LPS":
        pts = pts * _FLIP
    elif system != "RAS":
        raise VCPPError(f"{p}: coordinateSystem {system} is not supported (LPS or RAS)")
    return str(markup.get("type", "")), pts


def read_trajectory(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(entry_ras, target_ras) from a markups line (or any markup with exactly two points)."""
    _, pts = read_control_points(path)
    if len(pts) != 2:
        raise VCPPError(f"{path}: a trajectory needs exactly two control points (entry, target), found {len(pts)}")
    return pts[0], pts[1]
