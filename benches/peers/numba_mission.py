"""A numba peer of eha-sweep's CPU kernel, on the same variants and grid.

Export a sweep's variants first (their systems, initial states and the
schedule's signals at every RK4 stage time), then time this kernel on them:

    cargo run --release --example export_systems -- sweeps/certification-hot-day.toml /tmp/hot
    python benches/peers/numba_mission.py /tmp/hot --check results/certification-hot-day/variants.csv

Per variant (numba prange over the variants): classic RK4 on
dT/dt = A(t) [T; 1], A(t) = sum_e c_e s_e(t) at (row_e, col_e), each stage's
dense matrix rebuilt only where its signal set changes (a constant stretch
builds it once); peaks, times of peak, first crossings of the limits and the
band samples are recorded as eha-sweep records them. The time printed is the
kernel alone, after a warm-up call that compiles it. `--check` compares the
peaks with an eha-sweep `variants.csv` of the same sweep (printed to 4
decimals, so agreement is to 5e-5 C).

Needs numpy and numba (not dependencies of eha-sweep: this is a benchmark
peer, run by hand, not by CI).
"""
import argparse
import csv
import json
import time

try:
    import numba
    import numpy as np
    from numba import njit, prange
except ImportError as e:
    raise SystemExit(f"this peer needs numpy and numba ({e}): pip install numba")

ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
ap.add_argument("dir", help="a folder written by `cargo run --example export_systems`")
ap.add_argument("--threads", type=int, default=numba.config.NUMBA_NUM_THREADS)
ap.add_argument("--check", help="an eha-sweep variants.csv of the same sweep")
args = ap.parse_args()

d = args.dir
meta = json.load(open(f"{d}/meta.json"))
V, N, E, S, NS = meta["variants"], meta["nodes"], meta["terms"], meta["signals"], meta["steps"]
coef = np.fromfile(f"{d}/coef.bin", dtype="<f8").reshape(V, E)
y0 = np.fromfile(f"{d}/y0.bin", dtype="<f8").reshape(V, N)
sig = np.fromfile(f"{d}/sig.bin", dtype="<f8").reshape(NS, 3, S)
hs = np.fromfile(f"{d}/h.bin", dtype="<f8")
terms = np.fromfile(f"{d}/terms.bin", dtype="<u2").reshape(E, 3).astype(np.int64)
# Each stage's signal set, numbered: a stage whose set is the one its matrix
# was built for reuses the matrix.
_, sid = np.unique(sig.reshape(NS * 3, S), axis=0, return_inverse=True)
sid = sid.reshape(NS, 3).astype(np.int64)
band_steps = np.array(meta["band_steps"], dtype=np.int64)
limits = np.array(meta["limits_k"], dtype=np.float64).reshape(-1, 2)


@njit(inline="always")
def build(c, rows, cols, sgs, s, a):
    for k in range(N):
        for j in range(N + 1):
            a[k, j] = 0.0
    for e in range(c.shape[0]):
        a[rows[e], cols[e]] += c[e] * s[sgs[e]]


@njit(inline="always")
def rhs(a, x, dy):
    for k in range(N):
        acc = a[k, N]
        for j in range(N):
            acc += a[k, j] * x[j]
        dy[k] = acc


@njit(parallel=True)
def run(coef, y0, sig, sid, hs, terms, band_steps, limits):
    V = y0.shape[0]
    NS = hs.shape[0]
    rows, cols, sgs = terms[:, 0].copy(), terms[:, 1].copy(), terms[:, 2].copy()
    peak = np.empty((V, N))
    tpeak = np.zeros((V, N), dtype=np.int64)
    cross = np.full((V, limits.shape[0]), -1, dtype=np.int64)
    bands = np.empty((V, band_steps.shape[0] + 1, N), dtype=np.float32)
    for v in prange(V):
        y = y0[v].copy()
        c = coef[v]
        a = np.empty((3, N, N + 1))
        cur = np.full(3, -1, dtype=np.int64)
        k1 = np.empty(N)
        k2 = np.empty(N)
        k3 = np.empty(N)
        k4 = np.empty(N)
        tmp = np.empty(N)
        for k in range(N):
            peak[v, k] = y[k]
            bands[v, 0, k] = y[k]
        nb = 0
        for i in range(NS):
            h = hs[i]
            for st in range(3):
                if sid[i, st] != cur[st]:
                    build(c, rows, cols, sgs, sig[i, st], a[st])
                    cur[st] = sid[i, st]
            rhs(a[0], y, k1)
            for k in range(N):
                tmp[k] = y[k] + 0.5 * h * k1[k]
            rhs(a[1], tmp, k2)
            for k in range(N):
                tmp[k] = y[k] + 0.5 * h * k2[k]
            rhs(a[1], tmp, k3)
            for k in range(N):
                tmp[k] = y[k] + h * k3[k]
            rhs(a[2], tmp, k4)
            for k in range(N):
                y[k] += h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k])
                if y[k] > peak[v, k]:
                    peak[v, k] = y[k]
                    tpeak[v, k] = i + 1
            for q in range(limits.shape[0]):
                node = int(limits[q, 0])
                if cross[v, q] < 0 and y[node] > limits[q, 1]:
                    cross[v, q] = i + 1
            if nb < band_steps.shape[0] and band_steps[nb] == i:
                nb += 1
                for k in range(N):
                    bands[v, nb, k] = y[k]
    return peak, tpeak, cross, bands


numba.set_num_threads(args.threads)
run(coef[:16], y0[:16], sig[:8], sid[:8], hs[:8], terms, band_steps[:0], limits)  # compile
t = time.perf_counter()
peak, tpeak, cross, bands = run(coef, y0, sig, sid, hs, terms, band_steps, limits)
wall = time.perf_counter() - t
print(
    f"numba {numba.__version__}, {args.threads} threads: {V} variants x {NS} steps in {wall:.3f} s "
    f"({V * NS / wall:.4e} variant-steps/s)"
)
if args.check:
    rows = list(csv.DictReader(open(args.check)))
    names = [k[len("peak_"):-len("_c")] for k in rows[0] if k.startswith("peak_") and k.endswith("_c")]
    ours = np.array([[float(r[f"peak_{n}_c"]) for n in names] for r in rows])
    diff = np.abs(peak - 273.15 - ours).max()
    print(f"largest |peak - eha-sweep's| over {len(rows)} variants and {len(names)} nodes: {diff:.2e} K")
