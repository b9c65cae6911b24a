"""A SALib Sobol study of the hot-day mission through `Case.evaluate`:
SALib's Saltelli sampler draws in the unit cube, the case's own marginals
map the points to its inputs (`Case.quantiles`), one `evaluate` call
integrates the whole design, and SALib's analyser ranks the inputs.

    python python/examples/salib_sobol.py [--n 512]

Compare with results/sensitivity/sensitivity.csv (eha-sweep's own Saltelli
study of the same inputs, sweeps/sensitivity.toml).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import pandas as pd
from SALib.analyze import sobol as sobol_analyze

try:  # SALib >= 1.4.6 names the Saltelli scheme `sobol`
    from SALib.sample import sobol as saltelli
except ImportError:  # pragma: no cover
    from SALib.sample import saltelli

import eha_sweep

ROOT = Path(__file__).resolve().parents[2]


def sobol_indices(case: eha_sweep.Case, node: str, n: int = 512, seed: int = 7) -> pd.DataFrame:
    """First-order and total Sobol indices of node's peak, by input, largest
    total first."""
    names = list(case.uncertain)
    problem = {"num_vars": len(names), "names": names, "bounds": [[0.0, 1.0]] * len(names)}
    unit = saltelli.sample(problem, n, calc_second_order=False, seed=seed)
    # The unit cube's faces have no finite quantile for an unbounded marginal.
    unit = np.clip(unit, 1e-12, 1 - 1e-12)
    out = case.evaluate(case.quantiles(unit))
    failed = out["status"] != "ok"
    if failed.any():
        raise RuntimeError(f"{failed.sum()} variants failed: {out['status'][failed].iloc[0]}")
    y = out[f"peak_{node}_c"].to_numpy()
    si = sobol_analyze.analyze(problem, y, calc_second_order=False, seed=seed)
    table = pd.DataFrame({"S1": si["S1"], "S1_conf": si["S1_conf"], "ST": si["ST"], "ST_conf": si["ST_conf"]},
                         index=names)
    return table.sort_values("ST", ascending=False)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=512, help="base samples (runs: n (d + 2))")
    ap.add_argument("--node", default="pump_outlet")
    args = ap.parse_args()
    case = eha_sweep.load(ROOT / "sweeps/sensitivity.toml")
    t = time.perf_counter()
    table = sobol_indices(case, args.node, args.n)
    runs = args.n * (len(case.uncertain) + 2)
    print(f"SALib Sobol indices of peak_{args.node}_c ({runs} runs, {time.perf_counter() - t:.1f} s):")
    print(table.round(4).to_string())
    ref = eha_sweep.open(ROOT / "results/sensitivity").sensitivity
    ref = ref[ref["node"] == args.node].set_index("parameter").sort_values("sobol_total", ascending=False)
    print("eha-sweep's own study (results/sensitivity):")
    print(ref[["sobol_first", "sobol_total"]].to_string())


if __name__ == "__main__":
    main()
