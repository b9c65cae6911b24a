"""OpenTURNS on the rare-hot-day limit state through eha_sweep's adapter:
FORM and subset simulation of P(peak pump outlet > 92 C) on the one-hour
hot-day mission, with the input model read from sweeps/rare-hot-day.toml
(no hand-copied distributions) and every OpenTURNS sample integrated as
one batch by the eha-sweep engine.

    python python/examples/openturns_rare_hot_day.py [--repeats 10]

Compare with results/rare-hot-day/rare_events.csv (eha-sweep's own FORM,
subset simulation and importance sampling of the same limit state).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import openturns as ot

import eha_sweep
import eha_sweep.openturns as eot

ROOT = Path(__file__).resolve().parents[2]
NODE = "pump_outlet"


def event(case: eha_sweep.Case):
    """peak_pump_outlet_c > the study's limit, over the case's input model:
    the event and its function (which counts its runs)."""
    limit = case.limits[NODE]
    x = ot.RandomVector(eot.distribution(case))
    g = eot.function(case, list(case.uncertain), f"peak_{NODE}_c")
    return ot.ThresholdEvent(ot.CompositeRandomVector(g, x), ot.Greater(), limit), g


def form(case: eha_sweep.Case):
    """FORM (Abdo-Rackwitz on OpenTURNS' finite-difference gradient) from
    the input model's medians: (beta, P, design point in physical space,
    evaluations counted by OpenTURNS)."""
    ev, g = event(case)
    dist = eot.distribution(case)
    before = g.getEvaluationCallsNumber()
    optimizer = ot.AbdoRackwitz()
    optimizer.setMaximumIterationNumber(100)
    optimizer.setMaximumConstraintError(1e-6)
    # From the origin of the standard space (every input at its median), as
    # eha-sweep's own FORM starts; the starting point is given in physical
    # space.
    median = [dist.getMarginal(j).computeQuantile(0.5)[0] for j in range(dist.getDimension())]
    optimizer.setStartingPoint(median)
    algo = ot.FORM(optimizer, ev)
    algo.run()
    res = algo.getResult()
    runs = g.getEvaluationCallsNumber() - before
    return res.getHasoferReliabilityIndex(), res.getEventProbability(), res.getPhysicalSpaceDesignPoint(), runs


def subset(case: eha_sweep.Case, repeats: int = 10, per_level: int = 2000, seed: int = 0):
    """Subset simulation (p0 = 0.1, `per_level` samples a level, each level
    one batch), repeated `repeats` times independently as the project's
    study does: (mean P, each run's P, runs)."""
    ot.RandomGenerator.SetSeed(seed)
    ev, g = event(case)
    before = g.getEvaluationCallsNumber()
    ps = []
    for _ in range(repeats):
        algo = ot.SubsetSampling(ev)
        algo.setConditionalProbability(0.1)
        algo.setBlockSize(per_level)
        algo.setMaximumOuterSampling(1)
        algo.run()
        ps.append(algo.getResult().getProbabilityEstimate())
    return float(np.mean(ps)), ps, g.getEvaluationCallsNumber() - before


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    case = eha_sweep.load(ROOT / "sweeps/rare-hot-day.toml")
    t = time.perf_counter()
    beta, p, x, runs = form(case)
    print(f"FORM: beta = {beta:.4f}, P = {p:.4e}, {runs} runs, {time.perf_counter() - t:.1f} s")
    for name, v in zip(case.uncertain, x):
        print(f"  design point {name:>8} = {v:.6g}")
    t = time.perf_counter()
    mean, ps, runs = subset(case, args.repeats, seed=args.seed)
    spread = np.std(ps, ddof=1) / np.sqrt(len(ps)) if len(ps) > 1 else float("nan")
    print(
        f"subset simulation: P = {mean:.4e} (mean of {len(ps)} runs, its standard error {spread:.2e}), "
        f"{runs} runs, {time.perf_counter() - t:.1f} s"
    )
    committed = eha_sweep.open(ROOT / "results/rare-hot-day").rare_events
    print(committed[["method", "probability", "ci_lo", "ci_hi", "beta", "runs"]].to_string(index=False))


if __name__ == "__main__":
    main()
