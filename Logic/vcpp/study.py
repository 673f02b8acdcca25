"""Batch simulation studies like the paper's Section IV, and tube selection.

A study is every combination of case x entry path x tube x planner. Entry
paths are drawn per case from a seed: the target is the hematoma centroid, the
direction is uniform within 60 degrees of superior, and the entry point is
where that line leaves the phantoms' skull ellipsoid (70 mm from the target
when the case lies outside it). Each run is a plain function of its row, so
runs go to local processes or to an existing Dask cluster alike, and a row
equals a single ``vcpp plan`` with the same entry, target, tube and seed.

The output folder holds ``runs.csv`` (one line per finished run, appended and
flushed as each ends: an interrupted study resumes without recomputing),
``summary.csv``, the figures and ``report.md``.
"""

from __future__ import annotations

import csv
import functools
import io
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from .atomic import write_text, write_with
from . import defaults
from .errors import VCPPError
from .measures import MEASURES
from .robot.kinematics import SIMULATION_SET
from .volume.phantoms import SKULL_SEMI_AXES, ray_exit_ellipsoid, shipped_phantoms_dir

#: What defines a run, then its measures (keys of :mod:`vcpp.measures`: the header reads the table).
RUN_COLUMNS = ["run", "case", "entry", "entry_r", "entry_a", "entry_s", "target_r", "target_a", "target_s",
               "tube", "planner", "seed", "status", "reason"]
MEASURE_COLUMNS = [m.key for m in MEASURES if m.key not in ("coverage_shrunk", "margin_loss_ml", "cost_sum",
                                                               "tip_path_outside_margin_fraction")]
COLUMNS = RUN_COLUMNS + MEASURE_COLUMNS
CASE_SUFFIXES = (".seg.nrrd", ".nrrd", ".nhdr", ".nii", ".nii.gz", ".stl", ".ply", ".obj", ".vtk", ".vtp")


def find_cases(folder: str | os.PathLike) -> list[Path]:
    """The input files of a folder, sorted; ``phantoms`` means the seven shipped cases."""
    p = shipped_phantoms_dir() if str(folder) == "phantoms" else Path(folder)
    if not p.is_dir():
        raise VCPPError(f"cases folder {p} does not exist (or give 'phantoms' for the shipped cases)")
    files = sorted(f for f in p.iterdir() if f.is_file() and f.name.lower().endswith(CASE_SUFFIXES)
                   and not f.name.endswith(".mrk.json"))
    if not files:
        raise VCPPError(f"no hematoma files ({', '.join(CASE_SUFFIXES)}) in {p}")
    return files


def case_name(path: Path) -> str:
    name = path.name
    for s in CASE_SUFFIXES:
        if name.lower().endswith(s):
            return name[: -len(s)]
    return name


def sample_entries(centroid: np.ndarray, n: int, seed: int, max_angle_deg: float = 60.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` (entry, target) pairs: target the centroid, direction within ``max_angle_deg`` of superior."""
    rng = np.random.default_rng(seed)
    out = []
    cos_max = math.cos(math.radians(max_angle_deg))
    inside_skull = np.sum((centroid / SKULL_SEMI_AXES) ** 2) < 1
    while len(out) < n:
        # uniform on the spherical cap around +S
        z = rng.uniform(cos_max, 1.0)
        phi = rng.uniform(0, 2 * np.pi)
        u = np.array([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z])
        entry = ray_exit_ellipsoid(centroid, u, SKULL_SEMI_AXES) if inside_skull else centroid + 70.0 * u
        out.append((entry, centroid.copy()))
    return out


@dataclass(frozen=True)
class RunSpec:
    run: str
    case: str
    path: str
    entry: int
    entry_ras: tuple[float, float, float]
    target_ras: tuple[float, float, float]
    tube: str
    planner: str
    seed: int
    margin_mm: float
    voxel_size: float


def tube_robot(tube: str):
    """The robot of a study's tube name (a named tube or ``r<radius mm>``)."""
    from .robot.kinematics import resolve_robot

    return resolve_robot(tube)


@functools.lru_cache(maxsize=16)
def _loaded(path: str, voxel_size: float):
    from .volume.io import load_hematoma

    return load_hematoma(path, voxel_size=voxel_size)


def run_one(spec: RunSpec) -> dict:
    """One plan of the study; never raises: a failure is a row with its reason."""
    from .plan.document import PlannerParams, PlanRequest
    from .planning.pipeline import plan_prepared, prepare, warm_up

    row = {"run": spec.run, "case": spec.case, "entry": spec.entry, "tube": spec.tube, "planner": spec.planner,
           "seed": spec.seed, "entry_r": spec.entry_ras[0], "entry_a": spec.entry_ras[1], "entry_s": spec.entry_ras[2],
           "target_r": spec.target_ras[0], "target_a": spec.target_ras[1], "target_s": spec.target_ras[2]}
    try:
        warm_up()
        lv = _loaded(spec.path, spec.voxel_size)
        req = PlanRequest(spec.path, spec.entry_ras, spec.target_ras, robot=tube_robot(spec.tube),
                          voxel_size=spec.voxel_size, margin_mm=spec.margin_mm,
                          params=PlannerParams(planner=spec.planner, seed=spec.seed))
        res = plan_prepared(req, prepare(req, hematoma=lv))
        m = res.metrics
        row.update(status="ok", reason="", **{k: m.get(k, "") for k in MEASURE_COLUMNS})
    except Exception as exc:  # a study goes on whatever one run does
        row.update(status="failed", reason=f"{type(exc).__name__}: {exc}"[:300])
    return row


def build_specs(cases: list[Path], entries: int, tubes: list[str], planners: list[str], seed: int, margin_mm: float,
                voxel_size: float) -> list[RunSpec]:
    from .volume.io import load_hematoma

    specs = []
    for ci, path in enumerate(cases):
        name = case_name(path)
        lv = load_hematoma(path, voxel_size=voxel_size)
        for ei, (e, t) in enumerate(sample_entries(lv.grid.centroid_ras(), entries, seed + 1000 * ci)):
            for tube in tubes:
                for planner in planners:
                    run = f"{name}|e{ei}|{tube}|{planner}"
                    specs.append(RunSpec(run, name, str(path), ei, tuple(float(v) for v in e),
                                         tuple(float(v) for v in t), tube, planner, seed + ei, margin_mm, voxel_size))
    return specs


STUDY_FORMAT, STUDY_VERSION = "vcpp-study", 2  # 2: whole-clot measures, the columns of vcpp.measures


def _check_study_file(path: Path, params: dict) -> None:
    """Record the study's parameters; a folder holding another study's runs is refused."""
    import json

    if path.exists():
        try:
            old = json.loads(path.read_text(encoding="utf-8"))
        except ValueError:
            raise VCPPError(f"{path} is damaged: remove it (and runs.csv) or choose another «out»") from None
        if old.get("format") == STUDY_FORMAT and old.get("version") != STUDY_VERSION:
            raise VCPPError(f"{path.parent} holds a study of format version {old.get('version')} (this VCPP writes "
                            f"{STUDY_VERSION}): choose another «out» to run it again")
        if old.get("format") != STUDY_FORMAT or old.get("parameters") != params:
            raise VCPPError(f"{path.parent} holds a study with other parameters; resume it with the same ones "
                            "or choose another «out»")
        return
    from .atomic import write_json

    write_json(path, {"format": STUDY_FORMAT, "version": STUDY_VERSION, "parameters": params})


def read_rows(path: Path) -> list[dict]:
    """The finished rows of a ``runs.csv``; a torn last line (a killed study) is dropped."""
    if not path.exists():
        return []
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    if text and not text.endswith("\n"):
        lines = lines[:-1]
    rows = list(csv.DictReader(io.StringIO("\n".join(lines) + "\n")))
    return [r for r in rows if r.get("run") and r.get("status") in ("ok", "failed")]


def _append_row(path: Path, row: dict) -> None:
    new = not path.exists() or path.stat().st_size == 0
    with path.open("a", encoding="utf-8", newline="") as f:
        w = csv.DictWriter(f, COLUMNS, extrasaction="ignore", lineterminator="\n")
        if new:
            w.writeheader()
        w.writerow({k: _fmt(row.get(k, "")) for k in COLUMNS})
        f.flush()
        os.fsync(f.fileno())


def _fmt(v) -> str:
    if isinstance(v, float):
        return repr(v)
    return str(v)


def progress_line(done: int, total: int, t0: float, skipped: int) -> str:
    frac = done / total if total else 1.0
    ran = done - skipped
    el = time.monotonic() - t0
    eta = el / ran * (total - done) if ran else float("nan")
    eta_s = "--:--" if not np.isfinite(eta) else f"{int(eta // 60):02d}:{int(eta % 60):02d}"
    bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
    return f"[{bar}] {done}/{total} runs  left {eta_s}"


def run_study(cases: list[Path], out: str | os.PathLike, entries: int = 10, tubes: Iterable[str] = SIMULATION_SET,
              planners: Iterable[str] = ("vcpp", "layered"), seed: int = defaults.SEED,
              margin_mm: float = defaults.MARGIN_MM, voxel_size: float = defaults.VOXEL_SIZE_MM,
              workers: int | None = None, scheduler: str | None = None, progress: Callable[[str], None] | None = None,
              limit: int | None = None) -> list[dict]:
    """Run (or resume) a study; returns every row. ``scheduler`` is a Dask scheduler address;
    otherwise local processes (``workers``, default all cores). ``limit`` stops after that many
    new runs (for tests of the resume)."""
    # refuse bad parameters before the folder exists: a half-made study folder blocks the next run
    if int(entries) < 1:
        raise VCPPError(f"«entries» must be at least 1, got {entries}")
    if not list(tubes):
        raise VCPPError("name at least one tube («radii»)")
    if not list(planners):
        raise VCPPError("name at least one planner («planners»)")
    if not (np.isfinite(margin_mm) and margin_mm >= 0):
        raise VCPPError(f"«margin_mm» must be a non-negative number of mm, got {margin_mm}")
    if not (np.isfinite(voxel_size) and voxel_size > 0):
        raise VCPPError(f"«voxel_size» must be a positive number of mm, got {voxel_size}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs_csv = out / "runs.csv"
    _check_study_file(out / "study.json", {
        "cases": [str(c) for c in cases], "entries": int(entries), "tubes": list(tubes), "planners": list(planners),
        "seed": int(seed), "margin_mm": float(margin_mm), "voxel_size_mm": float(voxel_size)})
    specs = build_specs(cases, entries, list(tubes), list(planners), seed, margin_mm, voxel_size)
    done_rows = {r["run"]: r for r in read_rows(runs_csv)}
    if runs_csv.exists() and done_rows:
        # rewrite without a torn tail so appends start on a fresh line
        buf = io.StringIO()
        w = csv.DictWriter(buf, COLUMNS, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in done_rows.values():
            w.writerow(r)
        write_text(runs_csv, buf.getvalue())
    todo = [s for s in specs if s.run not in done_rows]
    if limit is not None:
        todo = todo[:limit]
    total, skipped = len(specs), len(specs) - len([s for s in specs if s.run not in done_rows])
    t0 = time.monotonic()
    done = skipped
    from .progress import ProgressReporter

    bar = ProgressReporter(quiet_s=0.0)  # a bar on a terminal, a line now and then in a log
    show = progress or (lambda line: bar.update(done, total, line.split("] ", 1)[-1]))  # the reporter draws its own bar
    show(progress_line(done, total, t0, skipped))
    for row in _execute(todo, workers, scheduler):
        _append_row(runs_csv, row)
        done_rows[row["run"]] = {k: _fmt(row.get(k, "")) for k in COLUMNS}
        done += 1
        show(progress_line(done, total, t0, skipped))
    if progress is None:
        bar.close()
    order = {s.run: i for i, s in enumerate(specs)}
    rows = sorted((r for r in done_rows.values() if r["run"] in order), key=lambda r: order[r["run"]])
    if len(rows) == total:
        write_summary(rows, out)
    return rows


def _execute(specs: list[RunSpec], workers: int | None, scheduler: str | None):
    if not specs:
        return
    if scheduler:
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise VCPPError("«scheduler» needs Dask's distributed scheduler: pip install 'vcpp[cluster]'") from None

        try:
            client = Client(scheduler, timeout=10)
        except (OSError, TimeoutError) as exc:
            raise VCPPError(f"cannot reach the Dask scheduler at {scheduler} ({exc})") from None
        with client:
            futures = client.map(run_one, specs, pure=False)
            for fut in as_completed(futures):
                yield fut.result()
        return
    n = workers or os.cpu_count() or 1
    if n == 1:
        for s in specs:
            yield run_one(s)
        return
    from concurrent.futures import ProcessPoolExecutor, as_completed as done_first
    import multiprocessing as mp

    with ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn")) as pool:
        futs = [pool.submit(run_one, s) for s in specs]
        for f in done_first(futs):
            yield f.result()


# ------------------------------------------------------------- summary ----
def _num(rows, key):
    return np.array([float(r[key]) for r in rows if r["status"] == "ok" and r.get(key) not in ("", None)])


def summarize(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["status"] == "ok"]
    tubes = sorted({r["tube"] for r in rows}, key=lambda t: (len(t), t))
    cases = list(dict.fromkeys(r["case"] for r in rows))
    planners = list(dict.fromkeys(r["planner"] for r in rows))
    per_tube = {}
    for t in tubes:
        cov = _num([r for r in ok if r["tube"] == t and r["planner"] == planners[0]], "coverage")
        per_tube[t] = (float(cov.mean()) if len(cov) else float("nan"), float(cov.std()) if len(cov) else float("nan"), len(cov))
    per_case = {}
    for c in cases:
        for p in planners:
            sel = [r for r in ok if r["case"] == c and r["planner"] == p]
            per_case[(c, p)] = {k: _num(sel, k) for k in ("dist_q", "dist_r3")}
    ratios, wins, pairs = {}, 0, 0
    if {"vcpp", "layered"} <= set(planners):
        by = {(r["case"], r["entry"], r["tube"], r["planner"]): float(r["dist_q"]) for r in ok}
        for c in cases:
            vv = [by[k] for k in by if k[0] == c and k[3] == "vcpp" and (c, k[1], k[2], "layered") in by]
            bb = [by[(c, k[1], k[2], "layered")] for k in by if k[0] == c and k[3] == "vcpp" and (c, k[1], k[2], "layered") in by]
            if vv:
                ratios[c] = float(np.mean(vv) / np.mean(bb)) if np.mean(bb) else float("nan")
                wins += sum(v < b for v, b in zip(vv, bb))
                pairs += len(vv)
    return {"per_tube": per_tube, "per_case": per_case, "ratios": ratios, "wins": wins, "pairs": pairs,
            "tubes": tubes, "cases": cases, "planners": planners, "failed": len(rows) - len(ok),
            "times": _num(rows, "planning_time_s")}


def write_summary(rows: list[dict], out: Path) -> dict:
    s = summarize(rows)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["table", "case", "tube", "planner", "mean", "sd", "n"])
    for t, (m, sd, n) in s["per_tube"].items():
        w.writerow(["coverage", "", t, s["planners"][0], m, sd, n])
    for (c, p), d in s["per_case"].items():
        for k, v in d.items():
            w.writerow([k, c, "", p, float(v.mean()) if len(v) else "", float(v.std()) if len(v) else "", len(v)])
    write_text(out / "summary.csv", buf.getvalue())
    _figures(s, out)
    lines = ["# VCPP study", "", f"{len(rows)} runs ({s['failed']} failed): {len(s['cases'])} cases, tubes "
             f"{', '.join(s['tubes'])}, planners {', '.join(s['planners'])}.", "",
             "## Coverage per tube (Fig. 5)", "", "![coverage per tube](coverage_per_tube.png)", "",
             "| tube | mean coverage | sd | runs |", "|---|---|---|---|"]
    lines += [f"| {t} | {100 * m:.1f} % | {100 * sd:.1f} % | {n} |" for t, (m, sd, n) in s["per_tube"].items()]
    lines += ["", "## Distances per case (Fig. 6)", "", "![distQ](dist_q_per_case.png)", "", "![distR3](dist_r3_per_case.png)", ""]
    if s["ratios"]:
        lines += ["| case | VCPP / layer-by-layer distQ (means) |", "|---|---|"]
        lines += [f"| {c} | {r:.3f} |" for c, r in s["ratios"].items()]
        lines += ["", f"VCPP's distQ is below the baseline's in {s['wins']} of {s['pairs']} paired runs "
                  "(same case, entry and tube)."]
    t = s["times"]
    if len(t):
        lines += ["", "## Planning time", "", "![planning time](planning_time.png)", "",
                  f"{t.mean():.3f} s +- {t.std():.3f} s per plan (min {t.min():.3f}, max {t.max():.3f})."]
    write_text(out / "report.md", "\n".join(lines) + "\n")
    return s


def _figures(s: dict, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def save(fig, name):
        write_with(out / name, lambda tmp: fig.savefig(tmp, format="png"), suffix=".png")
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 4), dpi=100)
    tubes = list(s["per_tube"])
    ax.bar(range(len(tubes)), [100 * s["per_tube"][t][0] for t in tubes],
           yerr=[100 * s["per_tube"][t][1] for t in tubes], capsize=5, color="#4472c4")
    ax.set_xticks(range(len(tubes)), tubes)
    ax.set_ylabel("coverage of the hematoma (%)")
    ax.set_xlabel("tube (curvature radius)")
    ax.set_title(f"Mean coverage +- sd per tube ({sum(n for *_, n in s['per_tube'].values())} plans)", fontsize=10)
    save(fig, "coverage_per_tube.png")
    colors = {"layered": "#9dc3e6", "vcpp": "#1f4e79"}
    for key, label, what in (("dist_q", "distQ (mm of beta1, beta2 + rad of alpha, Eq. 11)", "Joint-space path distQ"),
                             ("dist_r3", "distR3, tip path (mm)", "Tip path length distR3")):
        fig, ax = plt.subplots(figsize=(max(5, 1.4 * len(s["cases"])), 4), dpi=100)
        pos, data, cols = [], [], []
        for ci, c in enumerate(s["cases"]):
            for pi, p in enumerate(s["planners"]):
                pos.append(ci * (len(s["planners"]) + 1) + pi)
                data.append(s["per_case"][(c, p)][key])
                cols.append(colors.get(p, "grey"))
        bp = ax.boxplot([d if len(d) else [np.nan] for d in data], positions=pos, widths=0.8, patch_artist=True,
                        whis=(0, 100))
        for patch, col in zip(bp["boxes"], cols):
            patch.set_facecolor(col)
        step = len(s["planners"]) + 1
        ax.set_xticks([ci * step + (len(s["planners"]) - 1) / 2 for ci in range(len(s["cases"]))], s["cases"])
        ax.set_ylabel(label)
        ax.set_yscale("log")  # small and large cases differ by orders of magnitude
        ax.set_xlabel("case")
        ax.set_title(f"{what} per case and planner (log scale)", fontsize=10)
        from matplotlib.patches import Patch

        ax.legend(handles=[Patch(color=colors.get(p, "grey"), label=p) for p in s["planners"]], fontsize=8)
        save(fig, f"{key}_per_case.png")
    fig, ax = plt.subplots(figsize=(5, 4), dpi=100)
    ax.hist(s["times"], bins=20, color="#4472c4")
    ax.set_xlabel("planning time per plan (s)")
    ax.set_ylabel("plans")
    ax.set_title(f"Planning time of {len(s['times'])} plans", fontsize=10)
    save(fig, "planning_time.png")


# -------------------------------------------------------- tube selection ---
def select_tube(request, tubes: Iterable[str], hematoma=None) -> tuple[list[dict], dict]:
    """For each tube: reachable fraction, coverage, swept share, whole-clot residual, path length; the
    recommendation is the least whole-clot residual, then the shortest tip path. ``hematoma`` (a LoadedVolume) saves
    reading the request's input (the Slicer module passes the segment it converted)."""
    from dataclasses import replace

    from .planning.pipeline import plan_prepared, prepare

    rows = []
    loaded = hematoma
    for t in tubes:
        req = replace(request, robot=tube_robot(t))
        prep = prepare(req, hematoma=loaded)
        loaded = prep.loaded
        res = plan_prepared(req, prep)
        m = res.metrics
        rows.append({"tube": t, "r_mm": req.robot.r, "reachable_fraction": m["reachable_fraction"],
                     "coverage": m["coverage"], "swept_coverage": m["swept_coverage"], "residual_ml": m["residual_ml"],
                     "dist_r3": m["dist_r3"], "dist_q": m["dist_q"],
                     "waypoints": m["waypoints"]})
    best = min(rows, key=lambda r: (round(r["residual_ml"], 6), r["dist_r3"]))
    return rows, best


def parse_tubes(text: str) -> list[str]:
    """``17,19,21,23``, ``r17,paper-physical`` or a range ``15:25:2`` (radii in mm)."""
    out = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if ":" in part:
            try:
                a, b, *st = (float(v) for v in part.split(":"))
            except ValueError:
                raise VCPPError(f"tube range '{part}' must be FROM:TO[:STEP] in mm") from None
            step = st[0] if st else 1.0
            if step <= 0 or b < a:
                raise VCPPError(f"tube range '{part}': need FROM <= TO and a positive STEP")
            out += [f"r{v:g}" for v in np.arange(a, b + step / 2, step)]
        elif part.replace(".", "", 1).isdigit():
            out.append(f"r{float(part):g}")
        else:
            out.append(part)
    if not out:
        raise VCPPError("no tubes given")
    for t in out:
        tube_robot(t)  # validates
    return out
