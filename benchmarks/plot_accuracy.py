"""Dot product per frame from one or more `bench_accuracy.py --json` files, one line per row (a
sequence x albedo x method of one run), labelled with the run's overrides: how estimates drift over
a long sequence, and what a setting changes.

    .venv/bin/python benchmarks/plot_accuracy.py A.json [B.json ...] --out docs/decline.png
        [--title "both-move, 100 frames"] [--follow]

--follow draws the rows with light switches (`light-switch`) in two panels, against the distant
truth (solid) and against the probe above the table (dashed): the dot product, and the error of
the irradiance on the floor's normal with the scale removed, relative to the truth or to a
quarter of the lit level, whichever is larger (`core.metrics.light.follow_terms`' err_i), with the 0.2
that `frames_to_follow` accepts; the switches as vertical lines.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def row_label(run: dict, row: dict, several_rows: bool) -> str:
    """`ART4 (3 m rays)`, `RM light.gain_mode=fixed`, ...; the sequence and albedo too when a
    file holds several."""
    parts = [row["method"]]
    parts += run.get("set") or []
    if several_rows:
        parts.insert(0, f"{row['sequence']}/{row['albedo']}")
    if not (run.get("set") or "@" in row["method"]):
        parts.append("(defaults)")
    return " ".join(parts)


def load_runs(paths: list[str]) -> list[dict]:
    runs = []
    for p in paths:
        try:
            run = json.loads(Path(p).read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise SystemExit(f"plot_accuracy: {p}: {e}") from None
        rows = run.get("rows")
        if not isinstance(rows, list) or any("dots" not in r or "dot_frames" not in r for r in rows):
            raise SystemExit(f"plot_accuracy: {p}: no per-frame dots (key rows[].dots); rerun "
                             "bench_accuracy.py, which writes them since 4e317c1")
        runs.append(run)
    return runs


def plot(runs: list[dict], out: str, title: str | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=110)
    for run in runs:
        several = len(run["rows"]) > 1
        for r in run["rows"]:
            ax.plot(r["dot_frames"], r["dots"], lw=1.6, label=row_label(run, r, several))
    ax.set_xlabel("frame")
    ax.set_ylabel("dominant-direction dot product vs ground truth")
    ax.grid(alpha=0.3)
    ax.axhline(0.95, color="k", lw=0.8, ls=":")
    if title:
        ax.set_title(title)
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


def plot_follow(runs: list[dict], out: str, title: str | None = None, rel_tol: float = 0.2) -> None:
    """The rows with switches: dot product and floor-irradiance error per frame, against both
    truths (module doc)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(run, r) for run in runs for r in run["rows"] if r.get("switches")]
    if not rows:
        raise SystemExit("plot_accuracy --follow: no row with light switches (run bench_accuracy.py "
                         "--sequences light-switch; rows carry `switches` and `floor_error` since "
                         "the follow plot came)")
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6.5), dpi=110, sharex=True)
    for i, (run, r) in enumerate(rows):
        c = f"C{i}"
        lab = " ".join([r["albedo"], r["method"], *(run.get("set") or [])])
        ax1.plot(r["dot_frames"], r["dots"], c=c, lw=1.6, label=lab)
        ax1.plot(r["dot_frames"], r["dots_probe"], c=c, lw=1.2, ls="--")
        f = range(len(r["floor_error"]))
        ax2.plot(f, r["floor_error"], c=c, lw=1.6, label=lab)
        ax2.plot(f, r["floor_error_probe"], c=c, lw=1.2, ls="--")
    switches = sorted({s for _, r in rows for s in r["switches"]})  # every row's
    for ax in (ax1, ax2):
        for s in switches:
            ax.axvline(s, color="k", lw=0.8, alpha=0.5)
        ax.grid(alpha=0.3)
    ax1.axhline(0.95, color="k", lw=0.8, ls=":")
    ax1.set_ylabel("dominant-direction dot product")
    ax2.axhline(rel_tol, color="g", lw=1.0, ls=":")
    ax2.set_ylim(0, 1)  # the switch frame itself (the old level, 5-7 x off) is cut off
    ax2.set_ylabel("floor irradiance error")
    ax2.set_xlabel("frame (vertical lines: light switched off, on; solid: against the distant "
                   "light, dashed: against the probe)")
    ax2.legend(fontsize=8, loc="upper right")
    if title:
        ax1.set_title(title)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("json", nargs="+", help="bench_accuracy.py --json files")
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--title")
    ap.add_argument("--follow", action="store_true",
                    help="light switches: dot product and floor irradiance against both truths")
    a = ap.parse_args(argv)
    (plot_follow if a.follow else plot)(load_runs(a.json), a.out, a.title)
    print(f"plot_accuracy: wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
