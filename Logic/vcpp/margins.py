"""What each millimetre of safety costs: predicted removal and residual per safety margin.

For one trajectory and tube, each margin gets the same score the trajectory search uses (the
suction ball around every voxel the tip reaches inside that margin, no tour): the removed and
residual volume, the volume inside the margin band, and the two outcome thresholds. A margin
that leaves nothing is a row that says so. Writes ``margins.csv`` and ``margins.png``.
"""

from __future__ import annotations

import csv
import io
import os
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np

from . import defaults
from .atomic import write_text, write_with
from .errors import NothingLeftError, VCPPError
from .plan.document import PlanRequest


def margin_tradeoff(request: PlanRequest, margins: Sequence[float], hematoma=None) -> list[dict]:
    """One row per margin (mm): reachable voxels, predicted removal and residual, outcome flags."""
    from .planning.metrics import outcome
    from .trajectory import score_candidates
    from .volume.io import load_hematoma
    from .volume.margin import apply_margin

    margins = [float(m) for m in margins]
    if not margins:
        raise VCPPError("give at least one margin («margins»)")
    for m in margins:
        if not (np.isfinite(m) and m >= 0):
            raise VCPPError(f"«margins» must be non-negative numbers of mm, got {m}")
    lv = hematoma or load_hematoma(request.input, request.segment, request.label, request.voxel_size,
                                   request.component)
    tube = request.robot.name or defaults.TUBE
    rows = []
    for m in sorted(margins):
        req = replace(request, margin_mm=m)
        try:
            shrunk_ml = apply_margin(lv.grid, m, req.margin_method).volume_after_ml
            (c,), _ = score_candidates(req, np.asarray([req.entry_ras], float), np.asarray(req.target_ras, float),
                                       [tube], hematoma=lv)
        except NothingLeftError:
            rows.append({"margin_mm": m, "status": "nothing inside the margin", "reachable_voxels": 0,
                         **outcome(lv.clot.volume_ml, 0.0), "margin_loss_ml": lv.grid.volume_ml})
            continue
        rows.append({"margin_mm": m, "status": c.status if c.status != "ok" else "ok", "reachable_voxels": c.reachable_voxels,
                     **outcome(lv.clot.volume_ml, c.covered_ml if c.status == "ok" else 0.0),
                     "margin_loss_ml": lv.grid.volume_ml - shrunk_ml})
    return rows


def margins_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in r.items()})
    return buf.getvalue()


def plot_margins(path: str | os.PathLike, rows: list[dict], title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = [r["margin_mm"] for r in rows]
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100, layout="constrained")
    ax.plot(m, [r["residual_ml"] for r in rows], "o-", color="#b03a2e", label="predicted residual (ml)")
    ax.axhline(15.0, color="#b03a2e", ls="--", lw=0.8, label="15 ml (MISTIE III target)")
    ax.set_xlabel("safety margin from the hematoma wall (mm)")
    ax.set_ylabel("residual (ml)", color="#b03a2e")
    ax2 = ax.twinx()
    ax2.plot(m, [100 * r["removed_fraction"] for r in rows], "s-", color="#1f4e79", label="predicted removal (%)")
    ax2.axhline(70.0, color="#1f4e79", ls=":", lw=0.8, label="70 % reduction")
    ax2.set_ylabel("removal (% of the hematoma)", color="#1f4e79")
    ax2.set_ylim(0, 100)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=8, loc="center right")
    ax.set_title(title or "What each millimetre of margin costs", fontsize=10)
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"), suffix=".png")
    plt.close(fig)


def write_margins(rows: list[dict], out_dir: str | os.PathLike, title: str = "") -> dict[str, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"csv": out / "margins.csv", "picture": out / "margins.png"}
    write_text(files["csv"], margins_csv(rows))
    plot_margins(files["picture"], rows, title)
    return files
