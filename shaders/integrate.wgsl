// RK4 integration of many systems du/dt = sum_g phi_g sum_s sig_s(t) (A_gs u + b_gs),
// one variant per invocation. The shader knows no physics: the coefficients
// come from Rust (the network compiler, src/model/network/, shifted to the
// rise u = T - T_ref in f64), the signals of every RK4 stage from the
// schedule (src/engine/gpu/pack.rs). Each stretch has its own words: the
// signals that hold still on it are folded into the coefficients (summed
// in f64), so that only the moving ones are read from the signal table.
//
// Where the oil follows a viscosity law (the pipeline with OIL) every
// pattern entry names its group g; group 0's factor is 1, the others' are
// products of powers of viscosity ratios r = nu_ref / nu(T) at oil nodes,
// with the ASTM D341 (Walther) law log10(log10(nu + WALTHER_C)) = a - b log10(T).
// Which ratios make which group, and the flows whose rate can run away, are
// the network's: the prelude writes them into `group_factors` and
// `runaway_flow` for this network; the per-variant law, exponents and rate
// coefficients come in `oil` (LAW_*).
//
// Everything this file shares with Rust is prepended by `prelude` in
// src/engine/gpu/abi.rs, generated from the Rust definitions so that they
// cannot drift apart: the constants (MAX_NODES, CONST_COL, MAX_LIMITS,
// LIMIT_VEC4S, SIGW, NEVER, PATTERN_BITS, GROUP_SHIFT, the step-map layout
// MAP_D, MAP_D_WORDS, MAP_C0, MAP_C1, MAP_WORDS, PRIVATE_D_WORDS,
// MAPS_PRIVATE, the oil law's N_GROUPS, N_RNODES, LAW_*, WALTHER_C, LOG10_2,
// LOG2_10, the statuses STATUS_NON_FINITE, STATUS_RUNAWAY), the
// declarations of the bindings (d, pattern, coef, sigtab, band_steps,
// state, bands, oil) from its table BINDINGS, and `group_factors` and
// `runaway_flow`. No node, limit or group count is written here.

override WG: u32 = 64u;
// Whether the systems' oil follows a viscosity law: the RK4 kernel's second
// pipeline (false, the default, for the affine kernel and constant oil).
override OIL: bool = false;

// One value per node.
alias Nodes = array<f32, MAX_NODES>;
// One factor per group.
alias Factors = array<f32, N_GROUPS>;
// One field of a pattern word.
const PATTERN_MASK: u32 = (1u << PATTERN_BITS) - 1u;

struct Dispatch {
    n_variants: u32,
    n_nodes: u32,
    n_entries: u32,
    step_begin: u32,
    step_end: u32,
    band_total: u32,
    n_limits: u32,
    row_stride: u32,
    // First global step of the current stretch (the affine kernel's n = 0).
    seg_first: u32,
    // The RK4 kernel's words of `pattern`: n_entries from pattern_base, the
    // first n_folded of them with the stretch's still signals folded into
    // their coefficients.
    pattern_base: u32,
    n_folded: u32,
    pad: u32,
    // The node of limit j at [j / 4][j % 4].
    limit_node: array<vec4<u32>, LIMIT_VEC4S>,
}

struct VState {
    y: Nodes,
    comp: Nodes,
    peak: Nodes,
    peak_step: array<u32, MAX_NODES>,
    limit: array<f32, MAX_LIMITS>,
    cross_step: array<u32, MAX_LIMITS>,
    next_band: u32,
    status: u32,
    fail_step: u32,
    // 1 + the flow that ran away (with STATUS_RUNAWAY).
    fail_flow: u32,
}

// The invocation's law, loaded once by the OIL pipeline.
var<private> law_a: f32;
var<private> law_b: f32;
var<private> law_nu_ref: f32;
// T = u + law_t_ref (K).
var<private> law_t_ref: f32;

// A variant's step map D = M - I, where the network is small enough to keep it.
var<private> dm: array<f32, PRIVATE_D_WORDS>;

// r = nu_ref / nu(T) at T (K), with 10^x as exp2(x LOG2_10).
fn ratio(t: f32) -> f32 {
    let w = law_a - law_b * (log2(t) * LOG10_2);
    let nu = exp2(exp2(w * LOG2_10) * LOG2_10) - WALTHER_C;
    return law_nu_ref / nu;
}

// r^e: exactly r, 1/r and 1 for e = 1, -1, 0.
fn pw(r: f32, e: f32) -> f32 {
    if (e == 1.0) {
        return r;
    }
    if (e == -1.0) {
        return 1.0 / r;
    }
    if (e == 0.0) {
        return 1.0;
    }
    return exp2(e * log2(r));
}

// dy = A(stage) y + b(stage) for variant v, stage signals at sigtab[sbase..]
// (with OIL, each entry times its group's factor f at y): the stretch's
// folded words, then those of its moving signals.
fn deriv(v: u32, sbase: u32, f: ptr<function, Factors>, y: ptr<function, Nodes>, dy: ptr<function, Nodes>) {
    for (var k = 0u; k < MAX_NODES; k = k + 1u) {
        (*dy)[k] = 0.0;
    }
    for (var e = 0u; e < d.n_entries; e = e + 1u) {
        let p = pattern[d.pattern_base + e];
        let row = (p >> PATTERN_BITS) & PATTERN_MASK;
        let col = (p >> (2u * PATTERN_BITS)) & PATTERN_MASK;
        var c = coef[e * d.n_variants + v];
        if (e >= d.n_folded) {
            c = c * sigtab[sbase + (p & PATTERN_MASK)];
        }
        if (OIL) {
            c = c * (*f)[p >> GROUP_SHIFT];
        }
        if (col == CONST_COL) {
            (*dy)[row] = (*dy)[row] + c;
        } else {
            (*dy)[row] = (*dy)[row] + c * (*y)[col];
        }
    }
}

// dy as `deriv`, with the group factors at y computed first.
fn deriv_at(v: u32, sbase: u32, y: ptr<function, Nodes>, dy: ptr<function, Nodes>) {
    var f: Factors;
    if (OIL) {
        group_factors(v, y, &f);
    }
    deriv(v, sbase, &f, y, dy);
}

fn non_finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) == 0x7f800000u;
}

// Add the step's increment to the state (Kahan-compensated: the increment
// is a thousandth of the state, so plain f32 addition would lose its low
// digits every step), then track peaks, limit crossings and band samples
// after global step i. Returns false if the state stopped being finite.
fn advance(v: u32, i: u32, inc: ptr<function, Nodes>, y: ptr<function, Nodes>, comp: ptr<function, Nodes>,
           st: ptr<function, VState>) -> bool {
    var bad = false;
    for (var k = 0u; k < MAX_NODES; k = k + 1u) {
        let a = (*inc)[k] - (*comp)[k];
        let t = (*y)[k] + a;
        (*comp)[k] = (t - (*y)[k]) - a;
        (*y)[k] = t;
        bad = bad || non_finite(t);
        if (t > (*st).peak[k]) {
            (*st).peak[k] = t;
            (*st).peak_step[k] = i + 1u;
        }
    }
    if (bad) {
        (*st).status = STATUS_NON_FINITE;
        (*st).fail_step = i + 1u;
        return false;
    }
    for (var j = 0u; j < d.n_limits; j = j + 1u) {
        let node = d.limit_node[j / 4u][j % 4u];
        if ((*st).cross_step[j] == NEVER && (*y)[node] > (*st).limit[j]) {
            (*st).cross_step[j] = i + 1u;
        }
    }
    if ((*st).next_band < d.band_total && band_steps[(*st).next_band] == i) {
        let o = (v * d.band_total + (*st).next_band) * MAX_NODES;
        for (var k = 0u; k < MAX_NODES; k = k + 1u) {
            bands[o + k] = (*y)[k];
        }
        (*st).next_band = (*st).next_band + 1u;
    }
    return true;
}

// Classic RK4 on the sparse coefficients, for stretches where the schedule
// moves the Jacobian or the oil follows a law.
@compute @workgroup_size(WG)
fn integrate(@builtin(global_invocation_id) gid: vec3<u32>) {
    let v = gid.x + gid.y * d.row_stride;
    if (v >= d.n_variants) {
        return;
    }
    var st = state[v];
    if (st.status != 0u) {
        return;
    }
    if (OIL) {
        let nv = d.n_variants;
        law_a = oil[LAW_A * nv + v];
        law_b = oil[LAW_B * nv + v];
        law_nu_ref = oil[LAW_NU_REF * nv + v];
        law_t_ref = oil[LAW_T_REF * nv + v];
    }
    var y = st.y;
    var comp = st.comp;
    // The group factors at y.
    var fy: Factors;
    if (OIL) {
        group_factors(v, &y, &fy);
    }
    for (var i = d.step_begin; i < d.step_end; i = i + 1u) {
        let base = i * 3u * SIGW;
        let h = sigtab[base + SIGW - 1u];
        var k1: Nodes;
        var k2: Nodes;
        var k3: Nodes;
        var k4: Nodes;
        var tmp: Nodes;
        deriv(v, base, &fy, &y, &k1);
        for (var k = 0u; k < MAX_NODES; k = k + 1u) {
            tmp[k] = y[k] + 0.5 * h * k1[k];
        }
        deriv_at(v, base + SIGW, &tmp, &k2);
        for (var k = 0u; k < MAX_NODES; k = k + 1u) {
            tmp[k] = y[k] + 0.5 * h * k2[k];
        }
        deriv_at(v, base + SIGW, &tmp, &k3);
        for (var k = 0u; k < MAX_NODES; k = k + 1u) {
            tmp[k] = y[k] + h * k3[k];
        }
        deriv_at(v, base + 2u * SIGW, &tmp, &k4);
        var inc: Nodes;
        for (var k = 0u; k < MAX_NODES; k = k + 1u) {
            inc[k] = h / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k]);
        }
        if (!advance(v, i, &inc, &y, &comp, &st)) {
            break;
        }
        if (OIL) {
            // The factors at the new state: for the runaway rule (the
            // signals of the step's end) and the next step's first stage.
            group_factors(v, &y, &fy);
            let flow = runaway_flow(v, base + 2u * SIGW, &fy);
            if (flow != 0u) {
                st.status = STATUS_RUNAWAY;
                st.fail_step = i + 1u;
                st.fail_flow = flow;
                break;
            }
        }
    }
    st.y = y;
    st.comp = comp;
    state[v] = st;
}

// Word (k, j) of the variant's D: from private memory where the network is
// small, else from the buffer.
fn dmat(v: u32, nv: u32, w: u32) -> f32 {
    if (MAPS_PRIVATE) {
        return dm[w];
    }
    return coef[(MAP_D + w) * nv + v];
}

// Where the Jacobian is constant one RK4 step is the affine map
// y <- y + D y + c0 + n c1 (D = M - I, n the step within the stretch), from
// rk4_step_map in src/integrate/rk4.rs in f64. Here the binding `coef`
// holds, word-major, every variant's map in the layout of the MAP_*
// constants: the MAP_D_WORDS entries of D (row-major) from MAP_D, c0 from
// MAP_C0, c1 from MAP_C1.
@compute @workgroup_size(WG)
fn affine(@builtin(global_invocation_id) gid: vec3<u32>) {
    let v = gid.x + gid.y * d.row_stride;
    if (v >= d.n_variants) {
        return;
    }
    var st = state[v];
    if (st.status != 0u) {
        return;
    }
    let nv = d.n_variants;
    if (MAPS_PRIVATE) {
        for (var e = 0u; e < PRIVATE_D_WORDS; e = e + 1u) {
            dm[e] = coef[(MAP_D + e) * nv + v];
        }
    }
    var c0: Nodes;
    var c1: Nodes;
    for (var k = 0u; k < MAX_NODES; k = k + 1u) {
        c0[k] = coef[(MAP_C0 + k) * nv + v];
        c1[k] = coef[(MAP_C1 + k) * nv + v];
    }
    var y = st.y;
    var comp = st.comp;
    for (var i = d.step_begin; i < d.step_end; i = i + 1u) {
        let nl = f32(i - d.seg_first);
        var inc: Nodes;
        for (var k = 0u; k < MAX_NODES; k = k + 1u) {
            var a = c0[k] + nl * c1[k];
            for (var j = 0u; j < MAX_NODES; j = j + 1u) {
                a = a + dmat(v, nv, k * MAX_NODES + j) * y[j];
            }
            inc[k] = a;
        }
        if (!advance(v, i, &inc, &y, &comp, &st)) {
            break;
        }
    }
    st.y = y;
    st.comp = comp;
    state[v] = st;
}
