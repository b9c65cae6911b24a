"""Notebook-style: load a results folder and plot its bands with matplotlib.

    python python/examples/plot_bands.py [results/certification-hot-day] [--out bands.png]

Each cell below is what one would type in Jupyter.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # no display needed; in Jupyter leave this out
import matplotlib.pyplot as plt

import eha_sweep

ROOT = Path(__file__).resolve().parents[2]


def plot(folder: Path, out: Path) -> Path:
    # %% the folder's tables, one line each
    res = eha_sweep.open(folder)
    bands = res.bands
    limits = res.exceedance.set_index("node")["limit_c"] if "exceedance" in res.tables else {}
    nodes = list(dict.fromkeys(c[: -len("_p50_c")] for c in bands.columns if c.endswith("_p50_c")))

    # %% p5 / p50 / p95 of every node over time, with the limits
    fig, ax = plt.subplots(figsize=(9, 5))
    t = bands["time_s"] / 60.0
    for node in nodes:
        line, = ax.plot(t, bands[f"{node}_p50_c"], label=node)
        ax.fill_between(t, bands[f"{node}_p5_c"], bands[f"{node}_p95_c"], color=line.get_color(), alpha=0.2)
        if node in limits:
            ax.axhline(limits[node], color=line.get_color(), linestyle="--", linewidth=0.8)
    ax.set_xlabel("time (min)")
    ax.set_ylabel("temperature (C)")
    ax.set_title(f"{res.manifest.get('case', folder.name)}: p5 / p50 / p95 of {res.manifest.get('samples', '?')} variants")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", nargs="?", default=str(ROOT / "results/certification-hot-day"))
    ap.add_argument("--out", default="bands.png")
    args = ap.parse_args()
    print(f"wrote {plot(Path(args.folder), Path(args.out))}")


if __name__ == "__main__":
    main()
