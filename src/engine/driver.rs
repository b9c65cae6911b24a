//! The sweep engine: a checked plan, the variants it defines, the chunked
//! run on a [`Backend`], and the per-variant rows every statistic is
//! computed from.
//!
//! Determinism: variant `i`'s parameters depend only on the design and `i`;
//! chunks are processed in index order and each chunk's outputs are
//! collected in index order, so thread counts and shard splits give the
//! same rows. Every statistic is computed from the rows *as written* to
//! `variants.csv` (values rounded to the CSV's decimals), so a merged run
//! reproduces an unsharded one byte for byte.

use crate::engine::bands::Bands;
use crate::engine::{Backend, ChunkJob, CpuBackend, VariantOutput};
use crate::input::case::{validate_variant, Case};
use crate::input::sweep::SweepSpec;
use crate::input::InputError;
use crate::integrate::{auto_step, TimeGrid};
use crate::model::params::{to_celsius, to_kelvin, Params};
use crate::model::{Affine, ModelKind, EHA_NODES, MAX_NODES};
use crate::sampling::Design;
use rayon::prelude::*;
use std::fmt::Write as _;
use std::ops::Range;

/// One slice `k` of `n` (1-based) of a sweep's runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub k: u64,
    pub n: u64,
}

impl Shard {
    pub const WHOLE: Shard = Shard { k: 1, n: 1 };

    /// Parse `K/N` with `1 <= K <= N`.
    pub fn parse(s: &str) -> Result<Shard, InputError> {
        let bad = |m: String| InputError::flag("--shard", m);
        let (a, b) = s.split_once('/').ok_or_else(|| bad(format!("{s:?}: expected K/N, e.g. 3/8")))?;
        let k: u64 = a.trim().parse().map_err(|_| bad(format!("{s:?}: K must be a whole number")))?;
        let n: u64 = b.trim().parse().map_err(|_| bad(format!("{s:?}: N must be a whole number")))?;
        if n == 0 || k == 0 || k > n {
            return Err(bad(format!("{s:?}: need 1 <= K <= N")));
        }
        Ok(Shard { k, n })
    }

    /// The runs of this shard out of `total`.
    pub fn range(&self, total: usize) -> Range<usize> {
        let lo = (total as u128 * (self.k - 1) as u128 / self.n as u128) as usize;
        let hi = (total as u128 * self.k as u128 / self.n as u128) as usize;
        lo..hi
    }

    pub fn is_whole(&self) -> bool {
        self.n == 1
    }
}

/// A checked sweep, ready to run.
pub struct Plan {
    pub case: Case,
    pub spec: SweepSpec,
    pub design: Design,
    pub shard: Shard,
    /// Runs of this shard.
    pub range: Range<usize>,
    /// The common RK4 step (s) and grid.
    pub dt: f64,
    pub grid: TimeGrid,
    /// Band sample steps (into the grid's step ends) and their times (s);
    /// time 0 comes first in `band_times`.
    pub band_steps: Vec<usize>,
    pub band_times: Vec<f64>,
    /// (node, limit K) for the first-crossing times.
    pub limits_k: Vec<(usize, f64)>,
}

/// The rows of variants that failed, with why.
pub type Failure = String;

/// One variant's results, rounded as `variants.csv` writes them.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub index: u64,
    /// The sampled values, in the order of `spec.uncertain`.
    pub sampled: Vec<f64>,
    /// Peak, time of peak and final temperature per EHA node (C, s).
    pub peak_c: [f64; 8],
    pub t_peak_s: [f64; 8],
    pub final_c: [f64; 8],
    /// First crossing time of each limit (s), NaN if never.
    pub cross_s: Vec<f64>,
    pub failure: Option<Failure>,
}

/// Round to `decimals` places so that the value `variants.csv` shows reads
/// back bit-identical to the one the statistics used: `N / 10^d` with `N`
/// an integer is the double nearest that decimal, which prints with `d`
/// decimals as exactly that decimal.
pub fn rounded(x: f64, decimals: usize) -> f64 {
    if !x.is_finite() {
        return f64::NAN;
    }
    let scale = 10f64.powi(decimals as i32);
    let r = (x * scale).round() / scale;
    if r == 0.0 {
        0.0 // no negative zero in the CSV
    } else {
        r
    }
}

impl Plan {
    /// Build and check the plan. Every draw of the whole design is checked
    /// against the parameter ranges up front; with an automatic step, the
    /// step is the same for every shard (the bound over all variants).
    pub fn new(case: Case, spec: SweepSpec, shard: Shard) -> Result<Plan, InputError> {
        let design =
            Design::new(spec.method, spec.uncertain.len(), spec.samples as usize, spec.seed, spec.rank_corr.as_deref());
        let total = design.runs();
        if shard.n as usize > total {
            return Err(InputError::flag(
                "--shard",
                format!("{}/{}: more shards than the {total} runs", shard.k, shard.n),
            ));
        }
        let range = shard.range(total);
        let file = case.file.clone();
        check_memory(&file, &spec, range.len())?;
        // Every draw in range, in parallel; the first bad one by index.
        let bad = (0..total).into_par_iter().find_first(|&i| {
            let p = variant_params(&case.params, &spec, &design, i);
            validate_variant(&p, &case.schedule).is_err()
        });
        if let Some(i) = bad {
            let p = variant_params(&case.params, &spec, &design, i);
            let v = validate_variant(&p, &case.schedule).unwrap_err();
            let sampled = spec.uncertain.iter().any(|u| u.key == v.key);
            let key = if sampled { format!("uncertain.{}", v.key) } else { "uncertain".to_string() };
            return Err(InputError::new(
                &file,
                key,
                format!(
                    "draw {i} gives {}; truncate the distribution (truncnormal, or uniform bounds) inside the range",
                    v
                ),
            ));
        }
        let dt = match case.simulation.dt_s {
            Some(dt) => dt,
            None => {
                let stable = (0..total)
                    .into_par_iter()
                    .map(|i| case.stable_step(&variant_params(&case.params, &spec, &design, i)))
                    .reduce(|| f64::INFINITY, f64::min);
                auto_step(stable, case.simulation.output_interval_s.min(case.simulation.t_end_s))
            }
        };
        let grid = case.grid_with(dt);
        let band_steps = grid.sample_steps(spec.band_interval_s);
        let times = grid.step_times();
        let mut band_times = vec![0.0];
        band_times.extend(band_steps.iter().map(|&i| times[i]));
        let limits_k = spec.limits.iter().map(|(k, _, c)| (*k, to_kelvin(*c))).collect();
        Ok(Plan { case, spec, design, shard, range, dt, grid, band_steps, band_times, limits_k })
    }

    /// Total runs of the design (all shards).
    pub fn total_runs(&self) -> usize {
        self.design.runs()
    }

    /// Parameters of run `i`.
    pub fn params(&self, i: usize) -> Params {
        variant_params(&self.case.params, &self.spec, &self.design, i)
    }

    /// Steps of the grid.
    pub fn steps(&self) -> usize {
        self.grid.steps()
    }
}

/// Bytes one variant's row takes in memory until the statistics are done.
pub fn row_bytes(spec: &SweepSpec) -> usize {
    std::mem::size_of::<Row>() + 8 * (spec.uncertain.len() + spec.limits.len()) + 32
}

/// Memory the machine can give (Linux: MemAvailable), if known.
fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Refuse a shard whose rows would not fit in memory, saying how much it
/// would need (the rows stay in memory for the statistics).
fn check_memory(file: &str, spec: &SweepSpec, runs: usize) -> Result<(), InputError> {
    let need = runs as u64 * row_bytes(spec) as u64 + (256 << 20);
    if let Some(avail) = available_memory() {
        if need > avail {
            return Err(InputError::new(
                file,
                "sweep.samples (or --samples)",
                format!(
                    "{runs} runs need about {:.1} GiB for their rows, more than the {:.1} GiB available; split the sweep with --shard K/N",
                    need as f64 / (1u64 << 30) as f64,
                    avail as f64 / (1u64 << 30) as f64
                ),
            ));
        }
    }
    Ok(())
}

/// The nominal parameters with run `i`'s draws applied.
pub fn variant_params(nominal: &Params, spec: &SweepSpec, design: &Design, i: usize) -> Params {
    let mut p = *nominal;
    if spec.uncertain.is_empty() {
        return p;
    }
    let u = design.point(i);
    for (j, unc) in spec.uncertain.iter().enumerate() {
        *p.get_mut(&unc.key).expect("checked key") = unc.dist.quantile(u[j]);
    }
    p
}

/// What a run of a plan produced.
pub struct Outcome {
    pub rows: Vec<Row>,
    pub bands: Bands,
    /// Chunks the primary backend failed and the CPU computed instead.
    pub fallback_chunks: Vec<String>,
    pub wall_s: f64,
}

/// Variants per chunk: enough to fill every core, small enough to keep
/// the band samples of a chunk in memory.
pub const CHUNK: usize = 4096;

/// Run the plan's shard on `backend`, reporting progress through `progress`
/// (variants done), streaming rows to `sink` in index order.
pub fn run_plan(
    plan: &Plan,
    backend: &dyn Backend,
    mut sink: impl FnMut(&[Row]) -> std::io::Result<()>,
    progress: impl Fn(u64),
) -> Result<Outcome, anyhow::Error> {
    run_plan_from(plan, backend, None, None, |rows, _, _| sink(rows), progress)
}

/// Where a resumed run starts: the rows and bands of the chunks already done.
pub struct Resume {
    pub rows: Vec<Row>,
    pub bands: Bands,
}

/// [`run_plan`] with a resume point, a chunk size (None: the backend's),
/// and a sink that also sees the bands and the fallback notes after each
/// chunk (for checkpoints).
pub fn run_plan_from(
    plan: &Plan,
    backend: &dyn Backend,
    resume: Option<Resume>,
    chunk: Option<usize>,
    mut sink: impl FnMut(&[Row], &Bands, &[String]) -> std::io::Result<()>,
    progress: impl Fn(u64),
) -> Result<Outcome, anyhow::Error> {
    let start = std::time::Instant::now();
    let n = ModelKind::Eha.node_count();
    let (mut rows_all, mut bands) = match resume {
        Some(r) => (r.rows, r.bands),
        None => (Vec::with_capacity(plan.range.len()), Bands::new(plan.band_times.len(), n)),
    };
    let mut fallback_chunks = Vec::new();
    let chunk = chunk.unwrap_or_else(|| backend.chunk_size(plan.band_steps.len())).max(1);
    let mut lo = plan.range.start + rows_all.len();
    progress(rows_all.len() as u64);
    // The next chunk is assembled and checked on the CPU while the backend
    // integrates the current one (a GPU then waits less for its input).
    let mut next = (lo < plan.range.end).then(|| prepare(plan, lo, (lo + chunk).min(plan.range.end)));
    while let Some(prep) = next.take() {
        let hi = (lo + chunk).min(plan.range.end);
        let job = ChunkJob {
            systems: &prep.systems,
            t0: &prep.t0,
            schedule: &plan.case.schedule,
            grid: &plan.grid,
            band_steps: &plan.band_steps,
            limits: &plan.limits_k,
        };
        let (result, following) = rayon::join(
            || run_with_fallback(backend, &job, lo, hi),
            || (hi < plan.range.end).then(|| prepare(plan, hi, (hi + chunk).min(plan.range.end))),
        );
        next = following;
        let (outputs, note) = result?;
        fallback_chunks.extend(note);
        let mut out_iter = outputs.into_iter();
        let mut chunk_rows = Vec::with_capacity(hi - lo);
        for (v, (p, failure)) in prep.params.iter().zip(prep.failures).enumerate() {
            let i = lo + v;
            let sampled: Vec<f64> = plan.spec.uncertain.iter().map(|u| p.get(&u.key).unwrap()).collect();
            let row = match failure {
                Some(f) => failed_row(i, sampled, plan.limits_k.len(), f),
                None => {
                    let o = out_iter.next().expect("one output per run variant");
                    row_from_output(i, sampled, &o, &mut bands)
                }
            };
            chunk_rows.push(row);
        }
        rows_all.extend_from_slice(&chunk_rows);
        sink(&chunk_rows, &bands, &fallback_chunks)?;
        progress((hi - lo) as u64);
        lo = hi;
    }
    Ok(Outcome { rows: rows_all, bands, fallback_chunks, wall_s: start.elapsed().as_secs_f64() })
}

/// One chunk assembled for a backend: every variant's parameters and
/// failure (an unstable step), and the systems of those that run.
struct Prepared {
    params: Vec<Params>,
    failures: Vec<Option<Failure>>,
    systems: Vec<Affine>,
    t0: Vec<f64>,
}

/// Assemble runs `lo..hi` and check each one's stability at the common step.
fn prepare(plan: &Plan, lo: usize, hi: usize) -> Prepared {
    let each: Vec<(Params, Affine, Option<Failure>)> = (lo..hi)
        .into_par_iter()
        .map(|i| {
            let p = plan.params(i);
            let aff = Affine::eha(&p);
            let failure = if plan.case.simulation.dt_s.is_some() {
                crate::integrate::check_step(&aff, &plan.case.schedule, plan.case.simulation.t_end_s, plan.dt)
                    .err()
                    .map(|s| format!("unstable step: dt {} s > largest stable step {:.4} s", plan.dt, s))
            } else {
                None
            };
            (p, aff, failure)
        })
        .collect();
    let mut out = Prepared { params: Vec::new(), failures: Vec::new(), systems: Vec::new(), t0: Vec::new() };
    for (p, aff, failure) in each {
        if failure.is_none() {
            out.systems.push(aff);
            out.t0.push(to_kelvin(p.T_0));
        }
        out.params.push(p);
        out.failures.push(failure);
    }
    out
}

/// Run a chunk on `backend`; on failure (an error, or a wrong number of
/// results) retry once, then compute it on the CPU. Returns the outputs and,
/// for a fallback, the note the manifest records.
fn run_with_fallback(
    backend: &dyn Backend,
    job: &ChunkJob,
    lo: usize,
    hi: usize,
) -> Result<(Vec<VariantOutput>, Option<String>), anyhow::Error> {
    let n = job.systems.len();
    let why = match backend.run(job) {
        Ok(o) if o.len() == n => return Ok((o, None)),
        Err(e) => e.to_string(),
        Ok(o) => format!("{} returned {} results for {n} variants", backend.name(), o.len()),
    };
    match backend.run(job) {
        Ok(o) if o.len() == n => Ok((o, None)),
        _ => {
            let note = format!("runs {lo}..{hi}: {why}; computed on the cpu backend");
            Ok((CpuBackend.run(job).map_err(anyhow::Error::from)?, Some(note)))
        }
    }
}

fn failed_row(i: usize, sampled: Vec<f64>, limits: usize, why: String) -> Row {
    Row {
        index: i as u64,
        sampled,
        peak_c: [f64::NAN; 8],
        t_peak_s: [f64::NAN; 8],
        final_c: [f64::NAN; 8],
        cross_s: vec![f64::NAN; limits],
        failure: Some(why),
    }
}

fn row_from_output(i: usize, sampled: Vec<f64>, o: &VariantOutput, bands: &mut Bands) -> Row {
    if let Some(f) = &o.failure {
        return failed_row(i, sampled, o.cross.len(), f.clone());
    }
    let finite = o.peak[..8].iter().chain(&o.last[..8]).all(|v| v.is_finite());
    if !finite {
        return failed_row(i, sampled, o.cross.len(), "non-finite result".into());
    }
    bands.add(&o.bands);
    let c = |a: &[f64; MAX_NODES]| {
        let mut out = [0.0; 8];
        for k in 0..8 {
            out[k] = rounded(to_celsius(a[k]), 4);
        }
        out
    };
    let mut t_peak = [0.0; 8];
    for k in 0..8 {
        t_peak[k] = rounded(o.t_peak[k], 3);
    }
    Row {
        index: i as u64,
        sampled,
        peak_c: c(&o.peak),
        t_peak_s: t_peak,
        final_c: c(&o.last),
        cross_s: o.cross.iter().map(|t| t.map_or(f64::NAN, |t| rounded(t, 3))).collect(),
        failure: None,
    }
}

/// The header of `variants.csv`.
pub fn variants_header(spec: &SweepSpec) -> String {
    let mut s = String::from("variant");
    for u in &spec.uncertain {
        let _ = write!(s, ",{}", u.key);
    }
    for node in EHA_NODES {
        let _ = write!(s, ",peak_{node}_c,t_peak_{node}_s,final_{node}_c");
    }
    for (_, node, _) in &spec.limits {
        let _ = write!(s, ",t_cross_{node}_s");
    }
    s.push_str(",status\n");
    s
}

fn num(x: f64, decimals: usize) -> String {
    if x.is_finite() {
        format!("{x:.decimals$}")
    } else {
        String::new()
    }
}

/// Rows of `variants.csv`.
pub fn variants_rows(rows: &[Row]) -> String {
    let mut s = String::with_capacity(rows.len() * 300);
    for r in rows {
        let _ = write!(s, "{}", r.index);
        for v in &r.sampled {
            // Shortest representation that reads back to the same f64.
            let _ = write!(s, ",{v:?}");
        }
        for k in 0..8 {
            let _ = write!(s, ",{},{},{}", num(r.peak_c[k], 4), num(r.t_peak_s[k], 3), num(r.final_c[k], 4));
        }
        for t in &r.cross_s {
            let _ = write!(s, ",{}", num(*t, 3));
        }
        match &r.failure {
            None => s.push_str(",ok\n"),
            Some(f) => {
                let _ = writeln!(s, ",\"failed: {}\"", f.replace('"', "'"));
            }
        }
    }
    s
}

/// Read `variants.csv` back into rows (for `merge`).
pub fn read_variants(path: &std::path::Path, spec: &SweepSpec) -> Result<Vec<Row>, String> {
    let mut rdr = csv::Reader::from_path(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let want = variants_header(spec);
    let header: Vec<String> = rdr.headers().map_err(|e| e.to_string())?.iter().map(str::to_string).collect();
    if header.join(",") + "\n" != want {
        return Err(format!("{}: the columns do not match the sweep file", path.display()));
    }
    let d = spec.uncertain.len();
    let nl = spec.limits.len();
    let mut rows = Vec::new();
    for rec in rdr.records() {
        let rec = rec.map_err(|e| format!("{}: {e}", path.display()))?;
        let f = |i: usize| -> Result<f64, String> {
            let s = &rec[i];
            if s.is_empty() {
                Ok(f64::NAN)
            } else {
                s.parse().map_err(|_| format!("{}: bad number {s:?}", path.display()))
            }
        };
        let index: u64 = rec[0].parse().map_err(|_| format!("{}: bad variant index", path.display()))?;
        let sampled = (0..d).map(|j| f(1 + j)).collect::<Result<Vec<_>, _>>()?;
        let mut peak_c = [0.0; 8];
        let mut t_peak_s = [0.0; 8];
        let mut final_c = [0.0; 8];
        for k in 0..8 {
            peak_c[k] = f(1 + d + 3 * k)?;
            t_peak_s[k] = f(2 + d + 3 * k)?;
            final_c[k] = f(3 + d + 3 * k)?;
        }
        let cross_s = (0..nl).map(|j| f(1 + d + 24 + j)).collect::<Result<Vec<_>, _>>()?;
        let status = &rec[1 + d + 24 + nl];
        let failure = if status == "ok" { None } else { Some(status.trim_start_matches("failed: ").to_string()) };
        rows.push(Row { index, sampled, peak_c, t_peak_s, final_c, cross_s, failure });
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_tile_the_runs() {
        let total = 1001;
        let mut next = 0;
        for k in 1..=7 {
            let r = Shard { k, n: 7 }.range(total);
            assert_eq!(r.start, next);
            next = r.end;
        }
        assert_eq!(next, total);
        assert!(Shard::parse("3/2").is_err());
        assert!(Shard::parse("0/2").is_err());
        assert!(Shard::parse("x").is_err());
        assert_eq!(Shard::parse("2/5").unwrap(), Shard { k: 2, n: 5 });
    }

    #[test]
    fn rounding_reads_back_identically() {
        for i in 0..200_000 {
            let x = -50.0 + i as f64 * 0.001_234_567;
            let r = rounded(x, 4);
            assert_eq!(format!("{r:.4}").parse::<f64>().unwrap(), r, "{x}");
            let t = rounded(x * 10.0, 3);
            assert_eq!(format!("{t:.3}").parse::<f64>().unwrap(), t, "{x}");
        }
    }
}
