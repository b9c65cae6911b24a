//! A sweep's variants as plain arrays, for a peer implementation (numba,
//! JAX, C) to integrate the same systems on the same grid
//! (`benches/peers/numba_mission.py`, written by
//! `cargo run --example export_systems`). The files, all little-endian:
//!
//! - `coef.bin`: f64, `variants x terms`, each variant's coefficient of
//!   each term of the network's affine system;
//! - `terms.bin`: u16, `terms x 3`, each term's row, column (`nodes` for
//!   the constant column) and signal: `dT_row/dt += coef * signal * T_col`;
//! - `y0.bin`: f64, `variants x nodes`, the initial states (K);
//! - `sig.bin`: f64, `steps x 3 x signals`, the schedule's signals at each
//!   RK4 step's stage times `t`, `t + h/2`, `t + h`, as the kernels use them;
//! - `h.bin`: f64, `steps`, each step's length (s);
//! - `meta.json`: the counts, the band sample steps (0-based step indices
//!   after which a sample is taken) and the limits as `[node, K]`.

use crate::engine::plan::Plan;

/// Why a sweep's variants cannot be exported.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("the oil follows a viscosity law: the export is for constant oil only")]
    OilLaw,
    #[error("the sweep has no variants")]
    Empty,
}

/// The files of an export, by name.
pub struct PeerExport {
    pub files: Vec<(&'static str, Vec<u8>)>,
    pub variants: usize,
    pub steps: usize,
}

fn f64_bytes(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Every variant of `plan`, its network's terms and its grid's stage
/// signals, as the files above.
pub fn export(plan: &Plan) -> Result<PeerExport, ExportError> {
    let (mut coef, mut y0) = (Vec::new(), Vec::new());
    let mut st = None;
    for i in 0..plan.total_runs() {
        let p = plan.params(i);
        let s = plan.system(&p);
        if !s.is_affine() {
            return Err(ExportError::OilLaw);
        }
        coef.extend_from_slice(&s.coef);
        y0.extend(plan.case.initial_state(&p));
        st.get_or_insert(s.structure.clone());
    }
    let st = st.ok_or(ExportError::Empty)?;
    let terms: Vec<u8> = st.entries.iter().flat_map(|e| [e.row, e.col, e.signal]).flat_map(u16::to_le_bytes).collect();
    let nsig = plan.case.schedule.nsig();
    let (mut sig, mut h, mut buf) = (Vec::new(), Vec::new(), vec![0.0; nsig]);
    for seg in &plan.grid.segments {
        for i in 0..seg.steps {
            let t = seg.t0 + seg.h * i as f64;
            for ts in [t, t + 0.5 * seg.h, t + seg.h] {
                plan.case.schedule.signals_into(seg.sched_seg, ts, &mut buf);
                sig.extend_from_slice(&buf);
            }
            h.push(seg.h);
        }
    }
    let limits: Vec<String> = plan.limits_k.iter().map(|(n, k)| format!("[{n}, {k:?}]")).collect();
    let meta = format!(
        "{{\"variants\": {}, \"nodes\": {}, \"terms\": {}, \"signals\": {}, \"steps\": {}, \"band_steps\": {:?}, \"limits_k\": [{}]}}\n",
        plan.total_runs(),
        st.n,
        st.entries.len(),
        nsig,
        h.len(),
        plan.band_steps,
        limits.join(", ")
    );
    Ok(PeerExport {
        variants: plan.total_runs(),
        steps: h.len(),
        files: vec![
            ("coef.bin", f64_bytes(&coef)),
            ("terms.bin", terms),
            ("y0.bin", f64_bytes(&y0)),
            ("sig.bin", f64_bytes(&sig)),
            ("h.bin", f64_bytes(&h)),
            ("meta.json", meta.into_bytes()),
        ],
    })
}
