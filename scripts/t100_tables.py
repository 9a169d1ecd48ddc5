"""Tables 4-6 at 100 trials per cell (docs/results.md): the rows, the committed CSVs and the plot.

    python scripts/t100_tables.py RUNS_DIR    # the runs/t100_* folders of the script in docs/results.md
    python scripts/t100_tables.py RUNS_DIR --prefix h100 --out docs/results/heldout
                                              # scripts/heldout_tables.sh (held-out instances)

Prints the markdown rows (place at the first try, with the retry and its Wilson 95 %
interval, VGN grasp), copies each run's trials.csv to OUT (docs/results/t100/) and draws
OUT_place.png (every table a panel) and OUT/<table>_place.png (one per table).
"""

from __future__ import annotations

import collections
import csv
import math
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # after the Agg backend

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results" / "t100"
HAND = {"two_finger": "2-Fin", "five_finger": "5-Fin"}
MODEL = {"min_pnet": "Min-PNet", "cnn": "CNN", "obb": "OBB", "centroid": "Centroid", "oracle": "Oracle"}


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of k successes in n trials, in %."""
    if n == 0:
        return 0.0, 0.0
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return 100 * (c - h), 100 * (c + h)


def main(runs: Path, prefix: str = "t100", out: Path = OUT) -> None:
    """Print the rows, copy the CSVs, draw the plot (``out``.png beside ``out``)."""
    out.mkdir(parents=True, exist_ok=True)
    cells: dict[tuple[str, str, str, str], list[dict[str, str]]] = collections.OrderedDict()
    for d in sorted(runs.glob(f"{prefix}_*")):
        f = d / "trials.csv"
        if not f.is_file():
            continue
        shutil.copy(f, out / f"{d.name}.csv")
        with f.open() as fh:
            for r in csv.DictReader(fh):
                cells.setdefault((r["hand"], r["model"], r["object"], d.name), []).append(r)
    bars: dict[str, list[tuple[str, float, float, float]]] = collections.defaultdict(list)
    for (hand, model, obj, run), rs in cells.items():
        n = len(rs)
        det = ",".join(sorted({r["detector"] for r in rs if r["detector"]}))
        first = sum(r["place_success"] == "1" and r["attempts"] == "1" for r in rs)
        place = sum(r["place_success"] == "1" for r in rs)
        grasp = sum(r["grasp_success"] == "1" for r in rs)
        lo, hi = wilson(place, n)
        src = ",".join(sorted({r["source"].split("/")[0] if r["source"] else r["model"] for r in rs}))
        name = MODEL.get(model, model)
        clutter = {r.get("distractors", "0") or "0" for r in rs} - {"0"}
        if clutter:
            name += f" (clutter {','.join(sorted(clutter))})"
        if run.endswith("_norefine"):
            name += " (no refinement)"
        if run.endswith("_any"):
            name += " (pick any)"
        print(f"| {HAND[hand]} {name} {obj} | {det} | {n} | {100 * first / n:.1f} | "
              f"{100 * place / n:.1f} ({lo:.0f}-{hi:.0f}) | {100 * grasp / n:.1f} |"
              + (f" {src}" if model == "default" else ""))
        table = ("Table 6 (objects out of training)" if "unseen" in run else
                 "Other (held-out boxes, cans, mugs)" if "_other" in run else
                 "Clutter (3 distractors)" if "clutter" in run else
                 "Table 4 (five-finger hand)" if hand == "five_finger" else "Table 5 (two-finger gripper)")
        bars[table].append((f"{HAND[hand]} {name} {obj}", 100 * place / n, lo, hi))
    # one plot per table: OUT_place.png holds them all as panels, OUT_<table>.png each alone
    order = sorted(bars, key=lambda t: (not t.startswith("Table"), t))
    fig, axs = plt.subplots(len(order), 1, figsize=(12, 3.6 * len(order)), squeeze=False)
    for ax, table in zip(axs[:, 0], order, strict=True):
        _panel(ax, table, bars[table])
    fig.tight_layout()
    fig.savefig(out.parent / f"{out.name}_place.png", dpi=80)
    plt.close(fig)
    for table in order:
        fig, ax = plt.subplots(figsize=(12, 4))
        _panel(ax, table, bars[table])
        fig.tight_layout()
        slug = table.split(" (")[0].lower().replace(" ", "")
        fig.savefig(out / f"{slug}_place.png", dpi=80)
        plt.close(fig)


def _panel(ax, title: str, b: list[tuple[str, float, float, float]]) -> None:
    x = list(range(len(b)))
    err = [[max(0.0, p - lo) for _, p, lo, _ in b], [max(0.0, hi - p) for _, p, _, hi in b]]
    colours = ["C0" if lab.startswith("2-Fin") else "C1" for lab, _, _, _ in b]
    ax.bar(x, [p for _, p, _, _ in b], yerr=err, capsize=2, color=colours)
    ax.set_xticks(x)
    ax.set_xticklabels([lab for lab, _, _, _ in b], rotation=60, ha="right", fontsize=7)
    ax.set_ylim(0, 105)
    ax.set_ylabel("place, with retry (%)")
    ax.set_title(f"{title}: place with retry, 95 % Wilson intervals (blue 2-Fin, orange 5-Fin)", fontsize=9)

if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="?", default="runs")
    ap.add_argument("--prefix", default="t100", help="run folders RUNS/PREFIX_*")
    ap.add_argument("--out", default=str(OUT), help="folder for the CSVs; the plot is OUT_place.png")
    a = ap.parse_args()
    main(Path(a.runs), a.prefix, Path(a.out))
