"""The overhead of `Case.evaluate` over the CLI's own integration, measured
in one session: the 10 000 variants of the certification study
(sweeps/certification-hot-day.toml) integrated by `eha-sweep run` (its
integration time, the `N runs in X s` it prints and the manifest's
`wall_time_s`: the driver's chunks, overlapped with assembling and
post-processing) and by `evaluate` on the same inputs (from the DataFrame
in to the DataFrame out), alternately, on the CPU backend.

    python python/examples/evaluate_overhead.py [--rounds 5] [--binary target/release/eha-sweep]

docs/PERFORMANCE.md quotes its output.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import eha_sweep

ROOT = Path(__file__).resolve().parents[2]
SWEEP = ROOT / "sweeps/certification-hot-day.toml"


def cli_integration_s(out: Path, binary: str | None) -> float:
    """One `eha-sweep run` of the study; its integration time (s)."""
    if binary:
        p = subprocess.run(
            [binary, "run", str(SWEEP), "--out", str(out), "--backend", "cpu", "--force", "--quiet"],
            capture_output=True, text=True, check=True,
        )
        return float(re.search(r"runs in ([0-9.]+) s", p.stderr).group(1))
    eha_sweep.run(SWEEP, out=out, backend="cpu", force=True)
    return json.loads((out / "manifest.json").read_text())["wall_time_s"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--binary", default=None, help="the eha-sweep binary (default: the CLI's code in-process)")
    args = ap.parse_args()
    case = eha_sweep.load(SWEEP)
    inputs = case.design()
    cli, ev = [], []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        case.evaluate(inputs.iloc[:256])  # warm: pages, caches
        for _ in range(args.rounds):
            cli.append(cli_integration_s(out, args.binary))
            t = time.perf_counter()
            df = case.evaluate(inputs)
            ev.append(time.perf_counter() - t)
            assert len(df) == 10000 and (df["status"] == "ok").all()
    c, e = statistics.median(cli), statistics.median(ev)
    print(f"CPU: {os.cpu_count()} logical cores; {args.rounds} rounds, alternating")
    print(f"CLI integration ({'binary' if args.binary else 'in-process'}): " + ", ".join(f"{x:.3f}" for x in cli) + f" s; median {c:.3f} s")
    print("evaluate, DataFrame to DataFrame:   " + ", ".join(f"{x:.3f}" for x in ev) + f" s; median {e:.3f} s")
    print(f"ratio evaluate / CLI: {e / c:.3f}")


if __name__ == "__main__":
    main()
