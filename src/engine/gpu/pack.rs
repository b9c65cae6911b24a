//! A job packed for the shader, and its results unpacked: the
//! coefficients of every variant on the rise `u = T - t_ref` above its
//! reference (the first node's initial temperature), word-major; the step
//! maps of a stretch; the stage signals; the initial state; the oil law's
//! words.

use super::abi::{Shape, StateLayout, PATTERN_BITS, STATUS_NON_FINITE, STATUS_RUNAWAY, STATUS_RUNNING};
use crate::engine::{ChunkJob, Failure, StepClock, VariantOutput, NEVER};
use crate::integrate::{rk4_step_map_at, MapSignals, Segment, StepMap};
use crate::model::network::Structure;
use crate::model::schedule::Schedule;
use crate::model::{step_map_on, Affine};
use rayon::prelude::*;
use std::collections::BTreeMap;

/// A job packed for the shader.
pub struct Pack {
    pub shape: Shape,
    /// The RK4 kernel's coefficient patterns, one per distinct set of
    /// signals that do not move on a stretch ([`Stretch`]), one after the other.
    pub pattern: Vec<u32>,
    /// The distinct RK4 stretch patterns.
    pub stretches: Vec<Stretch>,
    /// Per segment of the job's grid, its pattern in `stretches` (none
    /// where the affine kernel runs it on step maps).
    pub of_segment: Vec<Option<usize>>,
    /// Every variant's state words.
    pub state: Vec<u32>,
    /// Each variant's reference temperature (K): `u = T - t_ref`.
    pub t_ref: Vec<f64>,
    /// The oil law's words, word-major; empty where the oil is constant.
    pub oil: Vec<f32>,
}

/// The RK4 kernel's slots on stretches where the same signals hold still:
/// the structure moved to the rise `u = T - t_ref` (each slot with a
/// temperature's coefficient adds `A t_ref` to its row's constant term),
/// with the signals that do not move folded into the coefficients. First
/// `folded` words `(group, row, column)` whose coefficient is
/// `sum_s c_s sig_s` over the still signals, then one word `(group, row,
/// column, signal)` per slot of a moving signal, its coefficient `c_s`.
#[derive(Clone, Debug, PartialEq)]
pub struct Stretch {
    /// Its first word in [`Pack::pattern`].
    pub base: usize,
    /// Its folded words (the first ones).
    pub folded: usize,
    /// All its words.
    pub words: usize,
    /// Per signal, whether it holds still (is folded in).
    still: Vec<bool>,
    /// Per entry of the structure, its slot and, where it has a column,
    /// the slot of its row's constant term.
    targets: Vec<(usize, Option<usize>)>,
}

impl Stretch {
    /// The slots of `st` where the signals marked `still` hold still; its
    /// pattern words are appended to `pattern`.
    fn new(st: &Structure, still: Vec<bool>, pattern: &mut Vec<u32>) -> Stretch {
        let n = st.n;
        // (moves, group, row, column, signal): the folded slots sort first.
        let key = |e: &crate::model::network::Entry, col: usize| {
            let moves = !still[e.signal as usize];
            (moves, e.group as usize, e.row as usize, col, if moves { e.signal as usize } else { 0 })
        };
        let mut slots: BTreeMap<(bool, usize, usize, usize, usize), usize> = BTreeMap::new();
        for e in &st.entries {
            slots.insert(key(e, e.col as usize), 0);
            slots.insert(key(e, n), 0);
        }
        for (i, v) in slots.values_mut().enumerate() {
            *v = i;
        }
        let targets = st
            .entries
            .iter()
            .map(|e| {
                let col = e.col as usize;
                (slots[&key(e, col)], (col != n).then(|| slots[&key(e, n)]))
            })
            .collect();
        let base = pattern.len();
        pattern.extend(slots.keys().map(|&(_, g, row, col, s)| pattern_word(s, row, col, g)));
        let folded = slots.keys().filter(|k| !k.0).count();
        Stretch { base, folded, words: slots.len(), still, targets }
    }

    /// Every variant's coefficients on grid segment `seg` (the still
    /// signals at its start), summed in f64, then cast; word-major
    /// (`coef[w * n_variants + v]`).
    pub fn coef(&self, systems: &[Affine], t_ref: &[f64], schedule: &Schedule, seg: &Segment) -> Vec<f32> {
        let mut sig = vec![0.0; schedule.nsig()];
        schedule.signals_into(seg.sched_seg, seg.t0, &mut sig);
        let scale: Vec<f64> = sig.iter().zip(&self.still).map(|(&x, &still)| if still { x } else { 1.0 }).collect();
        let entries = &systems[0].structure.entries;
        let per_variant: Vec<Vec<f64>> = systems
            .par_iter()
            .zip(t_ref)
            .map(|(a, &t)| {
                let mut w = vec![0.0; self.words];
                for ((e, c), &(own, shift)) in entries.iter().zip(&a.coef).zip(&self.targets) {
                    let c = c * scale[e.signal as usize];
                    w[own] += c;
                    if let Some(sh) = shift {
                        w[sh] += c * t;
                    }
                }
                w
            })
            .collect();
        word_major(&per_variant, self.words)
    }
}

/// Per-variant words (`per[v][w]`, `words` each) cast and laid out
/// word-major, `out[w * n_variants + v]`, as the shader reads them.
fn word_major(per: &[Vec<f64>], words: usize) -> Vec<f32> {
    let nv = per.len();
    let mut out = vec![0f32; words * nv];
    out.par_chunks_mut(nv.max(1)).enumerate().for_each(|(w, dst)| {
        for (x, p) in dst.iter_mut().zip(per) {
            *x = p[w] as f32;
        }
    });
    out
}

/// A pattern word: signal, row, column and group.
fn pattern_word(s: usize, row: usize, col: usize, group: usize) -> u32 {
    (s | row << PATTERN_BITS | col << (2 * PATTERN_BITS) | group << (3 * PATTERN_BITS)) as u32
}

impl Pack {
    pub fn new(job: &ChunkJob) -> Result<Pack, super::error::GpuError> {
        let st = job.systems[0].structure.clone();
        if job.systems.iter().any(|a| !std::sync::Arc::ptr_eq(&a.structure, &st)) {
            return Err(super::error::GpuError::Job("a job mixes systems of different structures".into()));
        }
        let shape = Shape::of(&st);
        let nv = job.systems.len();
        let t_ref: Vec<f64> = (0..nv).map(|v| job.initial(v)[0]).collect();
        // One pattern per set of still signals among the RK4 stretches.
        let (mut pattern, mut stretches) = (Vec::new(), Vec::<Stretch>::new());
        let of_segment = job
            .grid
            .segments
            .iter()
            .map(|seg| {
                if step_map_on(&st, job.schedule, seg.sched_seg) {
                    return None;
                }
                let still = job.schedule.signal_constant_on(seg.sched_seg);
                Some(stretches.iter().position(|x| x.still == still).unwrap_or_else(|| {
                    stretches.push(Stretch::new(&st, still, &mut pattern));
                    stretches.len() - 1
                }))
            })
            .collect();
        let oil = if shape.oil() { law_words(job.systems, &t_ref, &shape) } else { Vec::new() };
        let state = initial_state(job, &t_ref, &shape.state());
        Ok(Pack { shape, pattern, stretches, of_segment, state, t_ref, oil })
    }

    pub fn has_oil(&self) -> bool {
        !self.oil.is_empty()
    }

    /// The most coefficient words of any RK4 stretch.
    pub fn max_words(&self) -> usize {
        self.stretches.iter().map(|x| x.words).max().unwrap_or(0)
    }
}

/// The oil law's words of every variant, word-major ([`super::abi::LawLayout`]).
fn law_words(systems: &[Affine], t_ref: &[f64], shape: &Shape) -> Vec<f32> {
    let layout = shape.law();
    let nv = systems.len();
    let mut out = vec![0f32; layout.words * nv];
    for (v, (a, &t)) in systems.iter().zip(t_ref).enumerate() {
        let Some(o) = &a.oil else { continue };
        let mut w = vec![0.0; layout.words];
        w[0] = o.law.a;
        w[1] = o.law.b;
        w[2] = o.law.nu_ref;
        w[3] = t;
        for (i, e) in (layout.exp0..).zip(o.exponents.iter().flatten()) {
            w[i] = *e;
        }
        for (i, c) in (layout.run0..).zip(o.runaway_coef.iter().flatten()) {
            w[i] = *c;
        }
        for (k, x) in w.iter().enumerate() {
            out[k * nv + v] = *x as f32;
        }
    }
    out
}

/// The initial state of each variant: its rise above the reference, the
/// limits on the rise.
fn initial_state(job: &ChunkJob, t_ref: &[f64], l: &StateLayout) -> Vec<u32> {
    let nv = job.systems.len();
    let w = l.words();
    let mut out = vec![0u32; w * nv];
    for (v, words) in out.chunks_mut(w).enumerate() {
        let y0 = job.initial(v);
        for (k, &y) in y0.iter().enumerate() {
            let u = ((y - t_ref[v]) as f32).to_bits();
            words[l.y / 4 + k] = u;
            words[l.peak / 4 + k] = u;
        }
        for (j, &(node, lim)) in job.limits.iter().enumerate() {
            words[l.limit / 4 + j] = ((lim - t_ref[v]) as f32).to_bits();
            // Above the limit from the start: crossed at step 0.
            words[l.cross_step / 4 + j] = if y0[node] > lim { 0 } else { NEVER };
        }
        for j in job.limits.len()..crate::engine::MAX_LIMITS {
            words[l.cross_step / 4 + j] = NEVER;
        }
    }
    out
}

/// The affine kernel's coefficients of one stretch: every variant's RK4
/// step map ([`crate::integrate::rk4_step_map`], f64, the stretch's signals
/// computed once), moved to the rise above its reference
/// (`c0 + t_ref (M 1 - 1)`) and cast, in the layout of
/// [`super::abi::MapLayout`], word-major.
pub fn step_maps(systems: &[Affine], t_ref: &[f64], schedule: &Schedule, seg: &Segment, shape: &Shape) -> Vec<f32> {
    let layout = shape.map();
    let n = shape.n;
    // The maps in parallel (n + 2 RK4 steps per variant: on a fast GPU this,
    // not the shader, would otherwise bound the rate), then transposed.
    let at = MapSignals::new(schedule, seg);
    let maps: Vec<StepMap> = systems.par_iter().map(|a| rk4_step_map_at(a, &at)).collect();
    let words = |map: &StepMap, t: f64| -> Vec<f64> {
        let mut w = vec![0.0; layout.words];
        for k in 0..n {
            let mut row = 0.0;
            for j in 0..n {
                let m = map.at(k, j);
                row += m;
                w[k * n + j] = m - if j == k { 1.0 } else { 0.0 };
            }
            w[layout.c0 + k] = map.c0[k] + t * (row - 1.0);
            w[layout.c1 + k] = map.c1[k];
        }
        w
    };
    let per: Vec<Vec<f64>> = maps.par_iter().zip(t_ref.par_iter()).map(|(m, &t)| words(m, t)).collect();
    word_major(&per, layout.words)
}

/// The stage signals of every step of the grid, with the step in the last
/// slot of stage 0 (f32, `steps x 3 x sigw`).
pub fn signal_table(job: &ChunkJob, shape: &Shape) -> Vec<f32> {
    let sigw = shape.sigw();
    let mut out = Vec::with_capacity(job.grid.steps() * 3 * sigw);
    let mut s = vec![0.0; shape.nsig];
    for seg in &job.grid.segments {
        for i in 0..seg.steps {
            let t = seg.t0 + seg.h * i as f64;
            for (stage, ts) in [t, t + 0.5 * seg.h, t + seg.h].into_iter().enumerate() {
                job.schedule.signals_into(seg.sched_seg, ts, &mut s);
                out.extend(s.iter().map(|&x| x as f32));
                out.push(if stage == 0 { seg.h as f32 } else { 0.0 });
            }
        }
    }
    out
}

/// Every variant's output from its state words and band samples.
pub fn unpack(job: &ChunkJob, pack: &Pack, state: &[u32], bands: &[f32]) -> Vec<VariantOutput> {
    let clock = StepClock::new(job);
    let n = job.nodes();
    let bt = job.band_steps.len();
    let l = pack.shape.state();
    let w = l.words();
    let f = |words: &[u32], off: usize, k: usize| f32::from_bits(words[off / 4 + k]) as f64;
    let u = |words: &[u32], off: usize, k: usize| words[off / 4 + k];
    state
        .chunks(w)
        .enumerate()
        .map(|(v, st)| {
            let r = pack.t_ref[v];
            match u(st, l.status, 0) {
                STATUS_RUNNING => {}
                STATUS_RUNAWAY => {
                    let flow =
                        job.systems[v].runaway_label(u(st, l.fail_flow, 0).saturating_sub(1) as usize).to_string();
                    return VariantOutput::failed(
                        job.limits.len(),
                        Failure::Runaway { at_s: clock.at(u(st, l.fail_step, 0) as u64), flow },
                    );
                }
                STATUS_NON_FINITE => {
                    return VariantOutput::failed(job.limits.len(), clock.failure_time(u(st, l.fail_step, 0) as u64))
                }
                other => return VariantOutput::failed(job.limits.len(), Failure::Other(format!("GPU status {other}"))),
            }
            let peak = (0..n).map(|k| f(st, l.peak, k) + r).collect();
            let t_peak = (0..n).map(|k| clock.at(u(st, l.peak_step, k) as u64)).collect();
            let last = (0..n).map(|k| f(st, l.y, k) + r).collect();
            let cross = (0..job.limits.len()).map(|j| clock.crossing(u(st, l.cross_step, j))).collect();
            let mut b = Vec::with_capacity((1 + bt) * n);
            b.extend(job.initial(v).iter().map(|&y| y as f32));
            for s in 0..bt {
                let o = (v * bt + s) * n;
                b.extend(bands[o..o + n].iter().map(|&x| (x as f64 + r) as f32));
            }
            VariantOutput { peak, t_peak, last, cross, bands: b, failure: None }
        })
        .collect()
}
