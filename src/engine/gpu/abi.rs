//! Everything the shader shares with Rust: the constants, the layouts of
//! the per-variant words (state, step maps, the oil law's words), the
//! bindings, and the prelude generated from them for one network's
//! [`Shape`] (its node count, signals, oil groups and runaway flows),
//! prepended to `shaders/integrate.wgsl`, which declares no binding and
//! writes no count.

use crate::engine::{MAX_LIMITS, NEVER};
use crate::model::network::Structure;
use crate::model::oil::WALTHER_C;
use bytemuck::{Pod, Zeroable};
use std::fmt::Write as _;
use std::mem::{offset_of, size_of};

/// Workgroup size on adapters without a better-known choice, passed to the
/// shader as a pipeline-overridable constant.
pub const WORKGROUP: u32 = 64;

/// Bits of each field of a coefficient-pattern word: the signal, the row,
/// the column of a slot (the constant term's column is the node count)
/// and its group (0: factor 1; `g >= 1`: the oil law's group `g`),
/// `s | row << B | col << 2 B | g << 3 B`.
pub const PATTERN_BITS: usize = 8;
/// `vec4<u32>`s in `Dispatch::limit_node`: the elements of an array in a
/// uniform buffer are 16 bytes apart, so the limits' nodes go four to one.
pub const LIMIT_VEC4S: usize = MAX_LIMITS / 4;
/// Networks up to this many nodes keep a variant's step map in private
/// memory for a whole dispatch; larger ones read it from the buffer.
pub const PRIVATE_MAP_NODES: usize = 16;

const _: () = assert!(MAX_LIMITS.is_multiple_of(4), "Dispatch::limit_node packs the limits' nodes four to a vec4<u32>");
const _: () = assert!(
    crate::model::network::MAX_NODES < 1 << PATTERN_BITS,
    "a pattern word's row and column (the constant term's, n) fit their fields"
);

/// `VState::status` of a variant still running.
pub const STATUS_RUNNING: u32 = 0;
/// `VState::status` of a variant whose state stopped being finite.
pub const STATUS_NON_FINITE: u32 = 1;
/// `VState::status` of a variant a flow of which ran away
/// (`VState::fail_flow` says which).
pub const STATUS_RUNAWAY: u32 = 2;

/// The shader's floating-point constants (WGSL `const` of type `f32`), by
/// name: the Walther law's offset and the logarithms that turn its base-10
/// powers into `exp2`/`log2`.
pub const SHADER_F32_CONSTS: [(&str, f64); 3] =
    [("WALTHER_C", WALTHER_C), ("LOG10_2", std::f64::consts::LOG10_2), ("LOG2_10", std::f64::consts::LOG2_10)];

/// What the generated part of the shader depends on: one network's
/// equations as the GPU runs them.
#[derive(Clone, Debug, PartialEq)]
pub struct Shape {
    /// Node count.
    pub n: usize,
    pub nsig: usize,
    /// Per group (from 0), its factors' rnode slots.
    pub groups: Vec<Vec<usize>>,
    /// The oil nodes whose ratio a group uses.
    pub rnodes: Vec<usize>,
    /// Per runaway flow, its terms `(group, signal)`.
    pub runaway: Vec<Vec<(usize, usize)>>,
}

impl Shape {
    /// The shape of a structure.
    pub fn of(st: &Structure) -> Shape {
        Shape {
            n: st.n,
            nsig: st.basis.len(),
            groups: st.groups.iter().map(|g| g.iter().map(|(s, _)| *s).collect()).collect(),
            rnodes: st.rnodes.clone(),
            runaway: st
                .runaway
                .iter()
                .map(|f| f.terms.iter().map(|&(g, s)| (g as usize, s as usize)).collect())
                .collect(),
        }
    }

    /// Whether the oil law is on (more than group 0).
    pub fn oil(&self) -> bool {
        self.groups.len() > 1
    }

    /// Words per signal row of the stage table: the signals, then the step.
    pub fn sigw(&self) -> usize {
        self.nsig + 1
    }

    /// Every factor's exponent, group by group.
    pub fn exponents(&self) -> usize {
        self.groups.iter().map(|g| g.len()).sum()
    }

    /// The oil law's words of one variant: `a`, `b`, `nu_ref`, `t_ref`,
    /// then the exponents ([`LawLayout`]).
    pub fn law(&self) -> LawLayout {
        let exp0 = 4;
        let run0 = exp0 + self.exponents();
        let runs = self.runaway.iter().map(|f| f.len()).sum::<usize>();
        LawLayout { exp0, run0, words: (run0 + runs).max(1) }
    }

    /// The affine kernel's step-map words ([`MapLayout`]).
    pub fn map(&self) -> MapLayout {
        let d = self.n * self.n;
        MapLayout { d_words: d, c0: d, c1: d + self.n, words: d + 2 * self.n }
    }

    /// The state's words ([`StateLayout`]).
    pub fn state(&self) -> StateLayout {
        StateLayout::new(self.n)
    }
}

/// The oil law's words of a variant (word `w` of variant `v` at
/// `oil[w * n_variants + v]`): `a`, `b`, `nu_ref`, `t_ref` at 0..4, the
/// exponents from `exp0`, the runaway flows' coefficients from `run0`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LawLayout {
    pub exp0: usize,
    pub run0: usize,
    pub words: usize,
}

/// The affine kernel's step map of one variant, word-major as the `coef`
/// binding holds it: `D = M - I` (row-major, `d_words`), then `c0` and `c1`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MapLayout {
    pub d_words: usize,
    pub c0: usize,
    pub c1: usize,
    pub words: usize,
}

/// Byte offsets of the members of WGSL `VState` for `n` nodes (every
/// member 4-byte words: `y`, `comp`, `peak`, `peak_step` of `n`, `limit`,
/// `cross_step` of [`MAX_LIMITS`], then `next_band`, `status`,
/// `fail_step`, `fail_flow`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StateLayout {
    pub n: usize,
    pub y: usize,
    pub comp: usize,
    pub peak: usize,
    pub peak_step: usize,
    pub limit: usize,
    pub cross_step: usize,
    pub next_band: usize,
    pub status: usize,
    pub fail_step: usize,
    pub fail_flow: usize,
    /// Size in bytes.
    pub size: usize,
}

impl StateLayout {
    pub fn new(n: usize) -> StateLayout {
        let w = 4;
        let y = 0;
        let comp = y + w * n;
        let peak = comp + w * n;
        let peak_step = peak + w * n;
        let limit = peak_step + w * n;
        let cross_step = limit + w * MAX_LIMITS;
        let next_band = cross_step + w * MAX_LIMITS;
        StateLayout {
            n,
            y,
            comp,
            peak,
            peak_step,
            limit,
            cross_step,
            next_band,
            status: next_band + w,
            fail_step: next_band + 2 * w,
            fail_flow: next_band + 3 * w,
            size: next_band + 4 * w,
        }
    }

    /// Words per variant.
    pub fn words(&self) -> usize {
        self.size / 4
    }

    /// `(member, offset, size)` in declaration order, for the layout test.
    pub fn members(&self) -> Vec<(&'static str, usize, usize)> {
        let (n, l) = (4 * self.n, 4 * MAX_LIMITS);
        vec![
            ("y", self.y, n),
            ("comp", self.comp, n),
            ("peak", self.peak, n),
            ("peak_step", self.peak_step, n),
            ("limit", self.limit, l),
            ("cross_step", self.cross_step, l),
            ("next_band", self.next_band, 4),
            ("status", self.status, 4),
            ("fail_step", self.fail_step, 4),
            ("fail_flow", self.fail_flow, 4),
        ]
    }
}

/// Per-dispatch scalars (WGSL `Dispatch`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct DispatchUniform {
    pub n_variants: u32,
    pub n_nodes: u32,
    pub n_entries: u32,
    pub step_begin: u32,
    pub step_end: u32,
    pub band_total: u32,
    pub n_limits: u32,
    pub row_stride: u32,
    pub seg_first: u32,
    /// The RK4 kernel's `n_entries` words of the pattern start here, the
    /// first `n_folded` of them folded ([`super::pack::Stretch`]).
    pub pattern_base: u32,
    pub n_folded: u32,
    pub pad: u32,
    /// The node of limit `j` at `[j / 4][j % 4]`.
    pub limit_node: [[u32; 4]; LIMIT_VEC4S],
}

// WGSL's uniform layout: an array member starts on a 16-byte boundary, and
// the struct (aligned as its array, to 16) is a multiple of 16 bytes long.
const _: () =
    assert!(offset_of!(DispatchUniform, limit_node).is_multiple_of(16), "Dispatch.limit_node is 16-byte aligned");
const _: () = assert!(size_of::<DispatchUniform>().is_multiple_of(16), "Dispatch is a multiple of 16 bytes");

/// How the shader uses a binding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Access {
    Uniform,
    /// A read-only storage buffer.
    Read,
    /// A read-write storage buffer (read back after the chunk).
    ReadWrite,
}

impl Access {
    /// The address space of its WGSL declaration, `var<...>`.
    pub fn wgsl(self) -> &'static str {
        match self {
            Access::Uniform => "uniform",
            Access::Read => "storage, read",
            Access::ReadWrite => "storage, read_write",
        }
    }

    pub(super) fn binding_type(self) -> wgpu::BufferBindingType {
        match self {
            Access::Uniform => wgpu::BufferBindingType::Uniform,
            Access::Read => wgpu::BufferBindingType::Storage { read_only: true },
            Access::ReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
        }
    }

    /// What a buffer bound here is made for: filled by the queue, copied
    /// out if the shader writes it.
    pub(super) fn usage(self) -> wgpu::BufferUsages {
        use wgpu::BufferUsages as U;
        match self {
            Access::Uniform => U::UNIFORM | U::COPY_DST,
            Access::Read => U::STORAGE | U::COPY_DST,
            Access::ReadWrite => U::STORAGE | U::COPY_DST | U::COPY_SRC,
        }
    }
}

/// The bindings of group 0; a slot's value is its binding index.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Slot {
    Dispatch,
    Pattern,
    Coef,
    Sigtab,
    BandSteps,
    State,
    Bands,
    Oil,
}

impl Slot {
    /// Its `@binding(i)`.
    pub const fn index(self) -> u32 {
        self as u32
    }
}

/// One binding of the shader's group 0.
#[derive(Clone, Copy, Debug)]
pub struct Binding {
    pub slot: Slot,
    /// The variable's name in the shader.
    pub name: &'static str,
    pub access: Access,
    /// Its WGSL type.
    pub ty: &'static str,
    /// The smallest buffer it may bind (bytes): one element.
    pub min_size: u64,
    /// What it holds, written above its declaration in the prelude.
    pub doc: &'static str,
}

/// The bind group of both kernels, in binding order: the one definition of
/// the layout, of the bind groups and of the shader's declarations.
pub const BINDINGS: [Binding; 8] = [
    Binding {
        slot: Slot::Dispatch,
        name: "d",
        access: Access::Uniform,
        ty: "Dispatch",
        min_size: size_of::<DispatchUniform>() as u64,
        doc: "Per-dispatch scalars.",
    },
    Binding {
        slot: Slot::Pattern,
        name: "pattern",
        access: Access::Read,
        ty: "array<u32>",
        min_size: 4,
        doc: "Coefficient slots, one pattern per set of still signals (Dispatch.pattern_base, n_entries): \
              signal | row << PATTERN_BITS | column << 2 PATTERN_BITS | group << 3 PATTERN_BITS, the first \
              n_folded without a signal (folded into the coefficient).",
    },
    Binding {
        slot: Slot::Coef,
        name: "coef",
        access: Access::Read,
        ty: "array<f32>",
        min_size: 4,
        doc: "A stretch's coefficients, entry-major: coef[e * n_variants + v], so that neighbouring invocations \
              read neighbouring words; for the affine kernel a stretch's step maps (MAP_*), word-major alike.",
    },
    Binding {
        slot: Slot::Sigtab,
        name: "sigtab",
        access: Access::Read,
        ty: "array<f32>",
        min_size: 4,
        doc: "Signals of each step's three RK4 stage times: sigtab[(step * 3 + stage) * SIGW + s]; \
              slot SIGW - 1 of stage 0 holds the step h.",
    },
    Binding {
        slot: Slot::BandSteps,
        name: "band_steps",
        access: Access::Read,
        ty: "array<u32>",
        min_size: 4,
        doc: "Global step indices after which a band sample is taken, increasing.",
    },
    Binding {
        slot: Slot::State,
        name: "state",
        access: Access::ReadWrite,
        ty: "array<VState>",
        // The state's size follows the network (one layout serves all).
        min_size: 0,
        doc: "Per-variant state and results.",
    },
    Binding {
        slot: Slot::Bands,
        name: "bands",
        access: Access::ReadWrite,
        ty: "array<f32>",
        min_size: 4,
        doc: "Band samples: bands[(v * band_total + b) * MAX_NODES + k].",
    },
    Binding {
        slot: Slot::Oil,
        name: "oil",
        access: Access::Read,
        ty: "array<f32>",
        min_size: 4,
        doc: "Per-variant oil-law words, word-major: oil[w * n_variants + v] (LAW_*); read by the OIL pipeline only.",
    },
];

const _: () = {
    let mut i = 0;
    while i < BINDINGS.len() {
        assert!(BINDINGS[i].slot as usize == i, "BINDINGS lists every slot once, in binding order");
        i += 1;
    }
};

/// Every integer constant the shader shares with Rust for `shape`, by its
/// name there (a WGSL `const` of type `u32`).
pub fn shader_consts(shape: &Shape) -> Vec<(&'static str, usize)> {
    let (law, map) = (shape.law(), shape.map());
    let private = shape.n <= PRIVATE_MAP_NODES;
    vec![
        ("MAX_NODES", shape.n),
        // The column of a slot that holds the constant term.
        ("CONST_COL", shape.n),
        ("MAX_LIMITS", MAX_LIMITS),
        ("LIMIT_VEC4S", LIMIT_VEC4S),
        ("SIGW", shape.sigw()),
        ("NEVER", NEVER as usize),
        ("PATTERN_BITS", PATTERN_BITS),
        // The shift of a pattern word's group field.
        ("GROUP_SHIFT", 3 * PATTERN_BITS),
        ("MAP_D", 0),
        ("MAP_D_WORDS", map.d_words),
        ("MAP_C0", map.c0),
        ("MAP_C1", map.c1),
        ("MAP_WORDS", map.words),
        // Words of D a variant keeps in private memory (1: it reads the buffer).
        ("PRIVATE_D_WORDS", if private { map.d_words } else { 1 }),
        ("N_GROUPS", shape.groups.len()),
        ("N_RNODES", shape.rnodes.len().max(1)),
        ("LAW_A", 0),
        ("LAW_B", 1),
        ("LAW_NU_REF", 2),
        ("LAW_T_REF", 3),
        ("LAW_EXP0", law.exp0),
        ("LAW_RUN0", law.run0),
        ("LAW_WORDS", law.words),
        ("STATUS_NON_FINITE", STATUS_NON_FINITE as usize),
        ("STATUS_RUNAWAY", STATUS_RUNAWAY as usize),
    ]
}

/// The shader's prelude for `shape`: its constants, the bindings'
/// declarations, and two functions written for the network's terms: each
/// oil group's factor at a state, and the index of the first flow that has
/// run away (the oil law's runaway rule).
pub fn prelude(shape: &Shape) -> String {
    let mut s = String::from("// Generated by `prelude` in src/engine/gpu/abi.rs: what the shader shares with Rust.\n");
    for (name, value) in shader_consts(shape) {
        let _ = writeln!(s, "const {name}: u32 = {value}u;");
    }
    let _ = writeln!(s, "const MAPS_PRIVATE: bool = {};", shape.n <= PRIVATE_MAP_NODES);
    for (name, value) in SHADER_F32_CONSTS {
        // Debug prints the shortest text that reads back as the same f32.
        let _ = writeln!(s, "const {name}: f32 = {:?}f;", value as f32);
    }
    for b in &BINDINGS {
        let _ = writeln!(s, "// {}", b.doc);
        let _ = writeln!(s, "@group(0) @binding({}) var<{}> {}: {};", b.slot.index(), b.access.wgsl(), b.name, b.ty);
    }
    // Group factors: f[g] = prod of r(rnode)^e over the group's factors.
    s.push_str("\n// Each group's factor at stage state y (the rise), group 0's being 1.\n");
    s.push_str("fn group_factors(v: u32, y: ptr<function, Nodes>, f: ptr<function, Factors>) {\n");
    s.push_str("    (*f)[0] = 1.0;\n");
    if shape.oil() {
        s.push_str("    var r: array<f32, N_RNODES>;\n");
        for (i, &node) in shape.rnodes.iter().enumerate() {
            let _ = writeln!(s, "    r[{i}u] = ratio((*y)[{node}u] + law_t_ref);");
        }
        let mut e = shape.law().exp0;
        for (g, fs) in shape.groups.iter().enumerate().skip(1) {
            let terms: Vec<String> = fs
                .iter()
                .map(|&slot| {
                    let t = format!("pw(r[{slot}u], oil[{e}u * d.n_variants + v])");
                    e += 1;
                    t
                })
                .collect();
            let _ = writeln!(
                s,
                "    (*f)[{g}u] = {};",
                if terms.is_empty() { "1.0".to_string() } else { terms.join(" * ") }
            );
        }
    }
    s.push_str("}\n");
    // Runaway: the first flow whose rate is <= 0 while it is > 0 with every r() at 1.
    s.push_str("\n// 1 + the first flow that has run away at a state whose group factors are f, the signals of\n");
    s.push_str("// sigtab[send..], else 0.\n");
    s.push_str("fn runaway_flow(v: u32, send: u32, f: ptr<function, Factors>) -> u32 {\n");
    if shape.oil() && !shape.runaway.is_empty() {
        s.push_str("    var rate = 0.0;\n    var one = 0.0;\n    var q = 0.0;\n");
        let mut w = shape.law().run0;
        for (fi, terms) in shape.runaway.iter().enumerate() {
            s.push_str("    rate = 0.0;\n    one = 0.0;\n");
            for &(g, sig) in terms {
                let _ = writeln!(s, "    q = oil[{w}u * d.n_variants + v] * sigtab[send + {sig}u];");
                let _ = writeln!(s, "    one = one + q;\n    rate = rate + q * (*f)[{g}u];");
                w += 1;
            }
            let _ = writeln!(s, "    if (rate <= 0.0 && one > 0.0) {{\n        return {}u;\n    }}", fi + 1);
        }
    }
    s.push_str("    return 0u;\n}\n\n");
    s
}

/// The full shader source for `shape`: prelude, then `shaders/integrate.wgsl`.
pub fn shader_source(shape: &Shape) -> String {
    prelude(shape) + include_str!("../../../shaders/integrate.wgsl")
}
