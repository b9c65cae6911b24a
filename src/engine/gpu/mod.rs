//! The wgpu backend: variants packed into storage buffers and integrated by
//! the WGSL compute shader `shaders/integrate.wgsl`, one variant per
//! invocation, in f32 on the rise above each variant's initial temperature.
//!
//! The shader gets no physics: the per-variant coefficients are
//! [`Affine::shifted`] (f64, then cast), the stage signals come from the
//! schedule, and everything it shares with Rust is generated into a prelude
//! ([`prelude`]), the only place those numbers enter the shader: the
//! constants of [`SHADER_CONSTS`] (node and limit counts, the step-map
//! layout of the affine kernel) and the declarations of the bindings of
//! [`BINDINGS`], the one table from which the bind group layout and every
//! bind group are made as well. [`GpuContext::new`] finds an adapter and
//! builds the pipelines once; [`GpuContext::from_device`] takes a device a
//! test made. A context keeps its buffers from one chunk to the next.
//!
//! Where the oil follows a viscosity law ([`crate::model::oil`]) the system
//! is a base part plus groups of terms, each scaled by a factor of one
//! node's temperature. Every stretch then runs the RK4 kernel (the affine
//! step maps need a constant Jacobian) in its `OIL` pipeline: the pattern
//! carries each entry's group, and the per-variant law ([`OilLaw`]: the
//! Walther coefficients, the group nodes and scales, the runaway
//! temperature) lets the shader evaluate the factors at every RK4 stage
//! and stop a variant at the runaway ([`STATUS_RUNAWAY`]).

use crate::engine::Failure;
use crate::engine::{Backend, BackendError, ChunkJob, StepClock, VariantOutput, MAX_LIMITS, NEVER};
use crate::integrate::{rk4_step_map, Segment, StepMap};
use crate::model::oil::{Scale, MAX_GROUPS, WALTHER_C};
use crate::model::schedule::{Schedule, NSIG};
use crate::model::{Affine, COLS, MAX_NODES};
use bytemuck::{Pod, Zeroable};
use std::fmt::Write as _;
use std::mem::{offset_of, size_of, size_of_val};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

/// Words per signal vector in the stage table (NSIG signals, padding, and
/// the step in the last slot).
pub const SIGW: usize = 8;
/// Workgroup size on adapters without a better-known choice, passed to the
/// shader as a pipeline-overridable constant.
pub const WORKGROUP: u32 = 64;

/// The workgroup size for an adapter: 256 on discrete GPUs (a multiple of
/// NVIDIA's 32-wide warps and AMD's 64-wide wavefronts, enough resident
/// threads per multiprocessor to hide memory latency), 64 elsewhere
/// (integrated GPUs, software rasterisers), never above the device limit.
pub fn workgroup_size(info: &wgpu::AdapterInfo, limits: &wgpu::Limits) -> u32 {
    let want = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 256,
        _ => WORKGROUP,
    };
    want.min(limits.max_compute_workgroup_size_x).min(limits.max_compute_invocations_per_workgroup).max(1)
}
/// Wall time one submission should take (s), well under desktop watchdogs.
pub const TARGET_SUBMISSION_S: f64 = 0.25;

/// Bits of each field of a coefficient-pattern word: the signal, the row,
/// the column of a non-zero slot and its group (0: the base part, factor
/// 1; `g >= 1`: the oil law's group `g - 1`), `s | row << B | col << 2 B |
/// g << 3 B`. Without the law every group is 0 and the words are those of
/// the three fields alone.
pub const PATTERN_BITS: usize = 8;
/// Factors per RK4 stage: the base part's 1, then one per oil group.
pub const N_FACTORS: usize = 1 + MAX_GROUPS;
/// `vec4<u32>`s in `Dispatch::limit_node`: the elements of an array in a
/// uniform buffer are 16 bytes apart, so the limits' nodes go four to one.
pub const LIMIT_VEC4S: usize = MAX_LIMITS / 4;

/// The affine kernel's step map of one variant, in words of the binding it
/// reads (word `w` of variant `v` at `coef[w * n_variants + v]`, so that
/// neighbouring invocations read neighbouring words): `D = M - I` from word
/// `MAP_D`, row-major (`D[k][j]` at `MAP_D + k * MAX_NODES + j`), ...
pub const MAP_D: usize = 0;
/// ... its `MAX_NODES x MAX_NODES` words, ...
pub const MAP_D_WORDS: usize = MAX_NODES * MAX_NODES;
/// ... then `c0` (`MAX_NODES` words), ...
pub const MAP_C0: usize = MAP_D + MAP_D_WORDS;
/// ... then `c1` (`MAX_NODES` words), ...
pub const MAP_C1: usize = MAP_C0 + MAX_NODES;
/// ... in all this many words per variant.
pub const MAP_WORDS: usize = MAP_C1 + MAX_NODES;

const _: () = assert!(NSIG < SIGW, "the last signal slot holds the step");
const _: () = assert!(MAX_LIMITS.is_multiple_of(4), "Dispatch::limit_node packs the limits' nodes four to a vec4<u32>");
const _: () = assert!(
    3 * PATTERN_BITS <= 32 && NSIG <= 1 << PATTERN_BITS && COLS <= 1 << PATTERN_BITS,
    "a pattern word holds a signal, a row and a column (the constant term's too)"
);
const _: () = assert!(
    4 * PATTERN_BITS <= 32 && N_FACTORS <= 1 << PATTERN_BITS,
    "a pattern word holds the group above the column"
);

/// `VState::status` of a variant still running.
pub const STATUS_RUNNING: u32 = 0;
/// `VState::status` of a variant whose state stopped being finite.
pub const STATUS_NON_FINITE: u32 = 1;
/// `VState::status` of a variant whose pump outlet reached the oil law's
/// runaway temperature (`Q_d <= 0`).
pub const STATUS_RUNAWAY: u32 = 2;

/// [`OilLaw::scale`] of a group scaled by `r` (leakage).
pub const SCALE_LEAKAGE: u32 = 0;
/// ... by `1/r` (the viscous share of the loss).
pub const SCALE_VISCOUS: u32 = 1;
/// ... by `r^n_film` (an oil-side film).
pub const SCALE_FILM: u32 = 2;

/// A group's scale as the shader codes it.
pub fn scale_code(s: Scale) -> u32 {
    match s {
        Scale::Leakage => SCALE_LEAKAGE,
        Scale::Viscous => SCALE_VISCOUS,
        Scale::Film => SCALE_FILM,
    }
}

/// Every number the shader shares with Rust, by its name there (a WGSL
/// `const` of type `u32`); [`prelude`] is the only place they enter it.
pub const SHADER_CONSTS: [(&str, usize); 20] = [
    ("MAX_NODES", MAX_NODES),
    // The column of a coefficient row that holds the constant term.
    ("CONST_COL", COLS - 1),
    ("MAX_LIMITS", MAX_LIMITS),
    ("LIMIT_VEC4S", LIMIT_VEC4S),
    ("SIGW", SIGW),
    ("NEVER", NEVER as usize),
    ("PATTERN_BITS", PATTERN_BITS),
    ("MAP_D", MAP_D),
    ("MAP_D_WORDS", MAP_D_WORDS),
    ("MAP_C0", MAP_C0),
    ("MAP_C1", MAP_C1),
    ("MAP_WORDS", MAP_WORDS),
    ("MAX_GROUPS", MAX_GROUPS),
    ("N_FACTORS", N_FACTORS),
    ("STATUS_NON_FINITE", STATUS_NON_FINITE as usize),
    ("STATUS_RUNAWAY", STATUS_RUNAWAY as usize),
    ("SCALE_LEAKAGE", SCALE_LEAKAGE as usize),
    ("SCALE_VISCOUS", SCALE_VISCOUS as usize),
    ("SCALE_FILM", SCALE_FILM as usize),
    // The shift of a pattern word's group field.
    ("GROUP_SHIFT", 3 * PATTERN_BITS),
];

/// The shader's floating-point constants (WGSL `const` of type `f32`), by
/// name: the Walther law's offset and the logarithms that turn its base-10
/// powers into `exp2`/`log2`.
pub const SHADER_F32_CONSTS: [(&str, f64); 3] =
    [("WALTHER_C", WALTHER_C), ("LOG10_2", std::f64::consts::LOG10_2), ("LOG2_10", std::f64::consts::LOG2_10)];

const _: () = {
    let mut i = 0;
    while i < SHADER_CONSTS.len() {
        assert!(SHADER_CONSTS[i].1 <= u32::MAX as usize, "the shader's constants are u32");
        i += 1;
    }
};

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

    fn binding_type(self) -> wgpu::BufferBindingType {
        match self {
            Access::Uniform => wgpu::BufferBindingType::Uniform,
            Access::Read => wgpu::BufferBindingType::Storage { read_only: true },
            Access::ReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
        }
    }

    /// What a buffer bound here is made for: filled by the queue, copied
    /// out if the shader writes it.
    fn usage(self) -> wgpu::BufferUsages {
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
/// the layout ([`GpuContext::from_device`]), of the bind groups and of the
/// shader's declarations ([`prelude`]).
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
        doc: "Non-zero coefficient slots: signal | row << PATTERN_BITS | column << 2 PATTERN_BITS.",
    },
    Binding {
        slot: Slot::Coef,
        name: "coef",
        access: Access::Read,
        ty: "array<f32>",
        min_size: 4,
        doc: "Coefficients, entry-major: coef[e * n_variants + v], so that neighbouring invocations read \
              neighbouring words; for the affine kernel a stretch's step maps (MAP_*), word-major alike.",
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
        min_size: size_of::<VState>() as u64,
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
        ty: "array<OilLaw>",
        min_size: size_of::<OilLaw>() as u64,
        doc: "Per-variant viscosity law, read by the OIL pipeline only (one unused element otherwise).",
    },
];

const _: () = {
    let mut i = 0;
    while i < BINDINGS.len() {
        assert!(BINDINGS[i].slot as usize == i, "BINDINGS lists every slot once, in binding order");
        i += 1;
    }
};

/// The shader's prelude, generated from the Rust constants and bindings so
/// that they cannot drift apart.
pub fn prelude() -> String {
    let mut s = String::from("// Generated by `prelude` in src/engine/gpu/mod.rs: what the shader shares with Rust.\n");
    for (name, value) in SHADER_CONSTS {
        let _ = writeln!(s, "const {name}: u32 = {value}u;");
    }
    for (name, value) in SHADER_F32_CONSTS {
        // Debug prints the shortest text that reads back as the same f32.
        let _ = writeln!(s, "const {name}: f32 = {:?}f;", value as f32);
    }
    for b in &BINDINGS {
        let _ = writeln!(s, "// {}", b.doc);
        let _ = writeln!(s, "@group(0) @binding({}) var<{}> {}: {};", b.slot.index(), b.access.wgsl(), b.name, b.ty);
    }
    s
}

/// The full shader source: prelude, then `shaders/integrate.wgsl`.
pub fn shader_source() -> String {
    prelude() + include_str!("../../../shaders/integrate.wgsl")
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
    pub pad: [u32; 3],
    /// The node of limit `j` at `[j / 4][j % 4]`.
    pub limit_node: [[u32; 4]; LIMIT_VEC4S],
}

// WGSL's uniform layout: an array member starts on a 16-byte boundary, and
// the struct (aligned as its array, to 16) is a multiple of 16 bytes long.
const _: () =
    assert!(offset_of!(DispatchUniform, limit_node).is_multiple_of(16), "Dispatch.limit_node is 16-byte aligned");
const _: () = assert!(size_of::<DispatchUniform>().is_multiple_of(16), "Dispatch is a multiple of 16 bytes");

/// Per-variant state and results (WGSL `VState`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct VState {
    pub y: [f32; MAX_NODES],
    pub comp: [f32; MAX_NODES],
    pub peak: [f32; MAX_NODES],
    pub peak_step: [u32; MAX_NODES],
    /// Each limit on the rise above the variant's reference (K).
    pub limit: [f32; MAX_LIMITS],
    /// Step index of each limit's first crossing, or [`NEVER`].
    pub cross_step: [u32; MAX_LIMITS],
    pub next_band: u32,
    pub status: u32,
    pub fail_step: u32,
    pub pad: u32,
}

/// One variant's viscosity law (WGSL `OilLaw`), on the rise `u = T - t_ref`.
/// The group nodes and scales are those of every variant of a job (the
/// union of their groups, by node, in the order of the packed pattern).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct OilLaw {
    /// Walther: `log10(log10(nu + WALTHER_C)) = a - b log10(T)` (T in K).
    pub a: f32,
    pub b: f32,
    /// `nu(T_ref)` (mm^2/s): the ratio is `r = nu_ref / nu(T)`.
    pub nu_ref: f32,
    pub n_film: f32,
    /// The variant's reference temperature (K): `T = u + t_ref`.
    pub t_ref: f32,
    /// The runaway temperature on the rise: the variant stops when
    /// `u[outlet] >= runaway`.
    pub runaway: f32,
    pub outlet: u32,
    pub n_groups: u32,
    /// The node whose temperature sets group `g`'s factor (pattern group `g + 1`).
    pub node: [u32; MAX_GROUPS],
    /// Its scale, [`SCALE_LEAKAGE`], [`SCALE_VISCOUS`] or [`SCALE_FILM`].
    pub scale: [u32; MAX_GROUPS],
}

/// Why the GPU could not be used.
#[derive(Debug, Clone, thiserror::Error)]
pub enum GpuError {
    #[error("no GPU adapter found{0}")]
    NoAdapter(String),
    #[error("could not open the GPU device: {0}")]
    Device(String),
}

/// What wgpu sees: one line per adapter.
pub fn list_adapters() -> Vec<wgpu::AdapterInfo> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all())).iter().map(|a| a.get_info()).collect()
}

/// Whether an adapter is real hardware (not llvmpipe or another CPU device).
pub fn is_hardware(info: &wgpu::AdapterInfo) -> bool {
    matches!(
        info.device_type,
        wgpu::DeviceType::DiscreteGpu | wgpu::DeviceType::IntegratedGpu | wgpu::DeviceType::VirtualGpu
    )
}

fn rank(info: &wgpu::AdapterInfo) -> u32 {
    match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

/// Device, queue and pipeline, built once and reused for every chunk.
pub struct GpuContext {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::ComputePipeline,
    /// The RK4 kernel with `OIL`: the factors of the oil law's groups.
    oil_pipeline: wgpu::ComputePipeline,
    affine_pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    info: wgpu::AdapterInfo,
    limits: wgpu::Limits,
    lost: Arc<Mutex<Option<String>>>,
    /// Workgroup size the pipelines were built with.
    wg: u32,
    /// The buffers and bind groups kept between chunks (one chunk at a
    /// time uses them: [`Backend::run`] takes `&self`).
    buffers: Mutex<Buffers>,
}

/// A buffer kept between chunks, and its size (bytes).
struct Kept {
    buf: wgpu::Buffer,
    size: u64,
}

/// The buffers a context keeps between chunks, as wgpu's repeated-compute
/// example does: a chunk that fits them reuses them (its data uploaded with
/// `Queue::write_buffer`), a larger one replaces those it outgrows, and a
/// bind group is rebuilt only when a buffer it binds was replaced.
#[derive(Default)]
struct Buffers {
    /// One buffer per binding, by [`Slot`]; the `Coef` slot holds the
    /// sparse RK4 coefficients.
    bound: [Option<Kept>; BINDINGS.len()],
    /// A stretch's step maps, which the affine group binds in the `Coef`
    /// slot.
    maps: Option<Kept>,
    /// Read-back staging for the state and the bands.
    back_state: Option<Kept>,
    back_bands: Option<Kept>,
    /// The RK4 kernel's group (`coef` = the coefficients) and the affine
    /// kernel's (`coef` = the step maps).
    rk4_group: Option<wgpu::BindGroup>,
    affine_group: Option<wgpu::BindGroup>,
}

impl Buffers {
    /// The buffer bound at `slot` (allocated before any group is made).
    fn bound(&self, slot: Slot) -> &wgpu::Buffer {
        &self.bound[slot as usize].as_ref().expect("the slot's buffer is allocated first").buf
    }
}

/// Make `kept` hold a buffer of at least `size` bytes; true when it had to
/// be (re)allocated.
fn ensure(dev: &wgpu::Device, kept: &mut Option<Kept>, label: &str, usage: wgpu::BufferUsages, size: u64) -> bool {
    let size = size.max(wgpu::COPY_BUFFER_ALIGNMENT).next_multiple_of(wgpu::COPY_BUFFER_ALIGNMENT);
    if kept.as_ref().is_some_and(|k| k.size >= size) {
        return false;
    }
    let buf = dev.create_buffer(&wgpu::BufferDescriptor { label: Some(label), size, usage, mapped_at_creation: false });
    *kept = Some(Kept { buf, size });
    true
}

fn bytes<T: Pod>(v: &[T]) -> &[u8] {
    bytemuck::cast_slice(v)
}

impl GpuContext {
    /// Find the best adapter (hardware first) and open it. With
    /// `allow_software` false, a CPU adapter such as llvmpipe is refused.
    pub fn new(allow_software: bool) -> Result<GpuContext, GpuError> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let mut adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        adapters.sort_by_key(|a| rank(&a.get_info()));
        let seen: Vec<String> =
            adapters.iter().map(|a| format!("{} ({:?})", a.get_info().name, a.get_info().backend)).collect();
        let adapter = adapters.into_iter().find(|a| allow_software || is_hardware(&a.get_info())).ok_or_else(|| {
            GpuError::NoAdapter(if seen.is_empty() {
                String::new()
            } else {
                format!(" among hardware adapters (software only: {})", seen.join(", "))
            })
        })?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("eha-sweep"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::Device(e.to_string()))?;
        Ok(GpuContext::from_device(device, queue, info, limits))
    }

    /// Build the pipeline on a device the caller opened.
    pub fn from_device(
        device: wgpu::Device,
        queue: wgpu::Queue,
        info: wgpu::AdapterInfo,
        limits: wgpu::Limits,
    ) -> GpuContext {
        let lost = Arc::new(Mutex::new(None));
        let lost2 = lost.clone();
        device.set_device_lost_callback(move |reason, msg| {
            if let Ok(mut l) = lost2.lock() {
                *l = Some(format!("device lost ({reason:?}): {msg}"));
            }
        });
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("integrate.wgsl"),
            source: wgpu::ShaderSource::Wgsl(shader_source().into()),
        });
        let entries: Vec<wgpu::BindGroupLayoutEntry> = BINDINGS
            .iter()
            .map(|b| wgpu::BindGroupLayoutEntry {
                binding: b.slot.index(),
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: b.access.binding_type(),
                    has_dynamic_offset: false,
                    min_binding_size: std::num::NonZeroU64::new(b.min_size),
                },
                count: None,
            })
            .collect();
        let layout = device
            .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some("integrate"), entries: &entries });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("integrate"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let wg = workgroup_size(&info, &limits);
        let make = |label: &str, entry: &str, oil: bool| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(label),
                layout: Some(&pl),
                module: &module,
                entry_point: Some(entry),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: &[("WG", wg as f64), ("OIL", if oil { 1.0 } else { 0.0 })],
                    ..Default::default()
                },
                cache: None,
            })
        };
        let pipeline = make("integrate", "integrate", false);
        let oil_pipeline = make("integrate (oil law)", "integrate", true);
        let affine_pipeline = make("affine", "affine", false);
        GpuContext {
            device,
            queue,
            pipeline,
            oil_pipeline,
            affine_pipeline,
            layout,
            info,
            limits,
            lost,
            wg,
            buffers: Mutex::new(Buffers::default()),
        }
    }

    /// The adapter in words.
    pub fn describe(&self) -> String {
        format!(
            "{} ({:?}, {:?}, {}, workgroup {})",
            self.info.name, self.info.backend, self.info.device_type, self.info.driver, self.wg
        )
    }

    pub fn info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// The largest number of variants one chunk may hold for `band_total`
    /// band samples and `entries` coefficient words per variant, from the
    /// storage-binding and buffer limits.
    pub fn max_chunk(&self, band_total: usize, entries: usize) -> usize {
        let bind = self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size) as usize;
        let per_band = (band_total * MAX_NODES * 4).max(4);
        let by_bands = bind / per_band;
        let by_state = bind / size_of::<VState>();
        let by_coef = bind / (entries.max(1) * 4);
        // A memory budget of 512 MiB of buffers per chunk.
        let budget = (512usize << 20) / (per_band + size_of::<VState>() + entries.max(1) * 4);
        by_bands.min(by_state).min(by_coef).min(budget).clamp(1, 1 << 20)
    }

    fn check_lost(&self) -> Result<(), String> {
        match self.lost.lock().ok().and_then(|l| l.clone()) {
            Some(m) => Err(m),
            None => Ok(()),
        }
    }

    /// The kept buffers; after a chunk that panicked holding them, none.
    fn buffers(&self) -> MutexGuard<'_, Buffers> {
        self.buffers.lock().unwrap_or_else(|poisoned| {
            let mut b = poisoned.into_inner();
            *b = Buffers::default();
            self.buffers.clear_poison();
            b
        })
    }

    /// A bind group of the kept buffers, with `coef` in the `Coef` slot.
    fn bind_group(&self, label: &str, b: &Buffers, coef: &wgpu::Buffer) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = BINDINGS
            .iter()
            .map(|x| wgpu::BindGroupEntry {
                binding: x.slot.index(),
                resource: if x.slot == Slot::Coef { coef } else { b.bound(x.slot) }.as_entire_binding(),
            })
            .collect();
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(label),
            layout: &self.layout,
            entries: &entries,
        })
    }

    /// Integrate one job on the device (the job must fit [`max_chunk`]).
    ///
    /// [`max_chunk`]: GpuContext::max_chunk
    pub fn run_job(&self, job: &ChunkJob) -> Result<Vec<VariantOutput>, String> {
        self.check_lost()?;
        if job.systems.is_empty() {
            return Ok(Vec::new());
        }
        if job.limits.len() > MAX_LIMITS {
            return Err(format!("more than {MAX_LIMITS} limits"));
        }
        // The CPU's share first, before the kept buffers are taken.
        let pack = Pack::new(job)?;
        let sigtab = signal_table(job);
        let mut kept = self.buffers();
        let out = self.run_packed(&mut kept, job, &pack, &sigtab);
        if out.is_err() {
            // Nothing half-made is kept: the next chunk (or the driver's
            // retry of this one) starts from fresh buffers.
            *kept = Buffers::default();
        }
        out
    }

    fn run_packed(
        &self,
        b: &mut Buffers,
        job: &ChunkJob,
        pack: &Pack,
        sigtab: &[f32],
    ) -> Result<Vec<VariantOutput>, String> {
        let nv = job.systems.len();
        let n = job.nodes();
        let steps = job.grid.steps();
        let band_total = job.band_steps.len();
        let dev = &self.device;
        let bsteps: Vec<u32> =
            if job.band_steps.is_empty() { vec![u32::MAX] } else { job.band_steps.iter().map(|&s| s as u32).collect() };
        let state_bytes = (nv * size_of::<VState>()) as u64;
        let band_bytes = (nv * band_total * MAX_NODES * size_of::<f32>()) as u64;
        // This chunk's buffers: kept ones where they fit, the data uploaded.
        let scope = dev.push_error_scope(wgpu::ErrorFilter::Validation);
        let mut replaced = [false; BINDINGS.len()];
        for x in &BINDINGS {
            let need = match x.slot {
                Slot::Dispatch => size_of::<DispatchUniform>() as u64,
                Slot::Pattern => size_of_val(pack.pattern.as_slice()) as u64,
                Slot::Coef => size_of_val(pack.coef.as_slice()) as u64,
                Slot::Sigtab => size_of_val(sigtab) as u64,
                Slot::BandSteps => size_of_val(bsteps.as_slice()) as u64,
                Slot::State => state_bytes,
                Slot::Bands => band_bytes,
                Slot::Oil => size_of_val(pack.oil.as_slice()) as u64,
            };
            let i = x.slot as usize;
            replaced[i] = ensure(dev, &mut b.bound[i], x.name, x.access.usage(), need.max(x.min_size));
        }
        let shared_replaced = BINDINGS.iter().any(|x| x.slot != Slot::Coef && replaced[x.slot as usize]);
        if shared_replaced || replaced[Slot::Coef as usize] {
            b.rk4_group = None;
        }
        if shared_replaced {
            b.affine_group = None;
        }
        for (slot, data) in [
            (Slot::Pattern, bytes(&pack.pattern)),
            (Slot::Coef, bytes(&pack.coef)),
            (Slot::Sigtab, bytes(sigtab)),
            (Slot::BandSteps, bytes(&bsteps)),
            (Slot::State, bytes(&pack.state)),
            (Slot::Oil, bytes(&pack.oil)),
        ] {
            if !data.is_empty() {
                self.queue.write_buffer(b.bound(slot), 0, data);
            }
        }
        if b.rk4_group.is_none() {
            let g = self.bind_group("integrate", b, b.bound(Slot::Coef));
            b.rk4_group = Some(g);
        }
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(format!("GPU validation error preparing the buffers: {e}"));
        }
        let groups = (nv as u32).div_ceil(self.wg);
        let max_x = self.limits.max_compute_workgroups_per_dimension.max(1);
        let gx = groups.min(max_x);
        let gy = groups.div_ceil(gx);
        let mut limit_node = [[0u32; 4]; LIMIT_VEC4S];
        for (j, &(k, _)) in job.limits.iter().enumerate() {
            limit_node[j / 4][j % 4] = k as u32;
        }
        let mut u = DispatchUniform {
            n_variants: nv as u32,
            n_nodes: n as u32,
            n_entries: pack.pattern.len() as u32,
            step_begin: 0,
            step_end: 0,
            band_total: band_total as u32,
            n_limits: job.limits.len() as u32,
            row_stride: gx * self.wg,
            seg_first: 0,
            pad: [0; 3],
            limit_node,
        };
        // Mesa's llvmpipe and lavapipe end a shader invocation's loops after
        // 65535 loop iterations in total (measured here: the reference case
        // stopped after 296 steps of about 221 iterations each). Software
        // adapters get fewer steps per dispatch: per step the RK4 kernel
        // runs 4 x (zeroing + entries) deriv iterations and 4 node loops,
        // the affine kernel a node-by-node product; both the bookkeeping
        // loops (peaks, limits, a band sample) and a margin.
        const MARGIN: usize = 8;
        let keep = 2 * MAX_NODES + job.limits.len() + MARGIN;
        let mut rk4_iters = 4 * (MAX_NODES + pack.pattern.len()) + 4 * MAX_NODES + keep;
        if pack.has_oil() {
            // The factors of every stage, one iteration per group.
            rk4_iters += 4 * MAX_GROUPS;
        }
        let affine_iters = MAX_NODES * MAX_NODES + MAX_NODES + keep;
        let cap = |iters: usize| if is_hardware(&self.info) { usize::MAX } else { (60_000 / iters).max(1) };
        // Long horizons go in several submissions, sized from the measured
        // rate so that each takes about TARGET_SUBMISSION_S.
        let first_guess = (2_000_000 / nv.max(1)).max(1);
        let mut per_submit = [first_guess.min(cap(rk4_iters)), first_guess.min(cap(affine_iters))];
        let mut step0 = 0usize;
        for seg in &job.grid.segments {
            // A state-dependent Jacobian (the oil law) has no step map.
            let affine = !pack.has_oil() && job.schedule.jacobian_constant_on(seg.sched_seg);
            if affine {
                // The stretch's step maps, in f64 on the shifted systems,
                // into the kept maps buffer.
                let maps = step_maps(&pack.shifted, job.schedule, seg);
                let scope = dev.push_error_scope(wgpu::ErrorFilter::Validation);
                let usage = BINDINGS[Slot::Coef as usize].access.usage();
                if ensure(dev, &mut b.maps, "maps", usage, size_of_val(maps.as_slice()) as u64) {
                    b.affine_group = None;
                }
                let maps_buf = &b.maps.as_ref().expect("allocated above").buf;
                self.queue.write_buffer(maps_buf, 0, bytes(&maps));
                if b.affine_group.is_none() {
                    let g = self.bind_group("affine", b, maps_buf);
                    b.affine_group = Some(g);
                }
                if let Some(e) = pollster::block_on(scope.pop()) {
                    return Err(format!("GPU validation error uploading the step maps: {e}"));
                }
            }
            let (kind, pipeline, group) = if affine {
                (1, &self.affine_pipeline, b.affine_group.as_ref())
            } else if pack.has_oil() {
                (0, &self.oil_pipeline, b.rk4_group.as_ref())
            } else {
                (0, &self.pipeline, b.rk4_group.as_ref())
            };
            let group = group.expect("the kernel's bind group is made above");
            let cap_k = cap(if affine { affine_iters } else { rk4_iters });
            let seg_end = step0 + seg.steps;
            let mut done = step0;
            while done < seg_end {
                let end = (done + per_submit[kind].clamp(1, seg.steps)).min(seg_end);
                u.step_begin = done as u32;
                u.step_end = end as u32;
                u.seg_first = step0 as u32;
                self.queue.write_buffer(b.bound(Slot::Dispatch), 0, bytemuck::bytes_of(&u));
                let scope = dev.push_error_scope(wgpu::ErrorFilter::Validation);
                let t = Instant::now();
                let mut enc = dev.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("integrate") });
                {
                    let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: Some("integrate"),
                        timestamp_writes: None,
                    });
                    pass.set_pipeline(pipeline);
                    pass.set_bind_group(0, group, &[]);
                    pass.dispatch_workgroups(gx, gy, 1);
                }
                self.queue.submit([enc.finish()]);
                if let Some(e) = pollster::block_on(scope.pop()) {
                    return Err(format!("GPU validation error: {e}"));
                }
                dev.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| format!("GPU poll failed: {e}"))?;
                self.check_lost()?;
                let dt = t.elapsed().as_secs_f64().max(1e-4);
                let rate = (end - done) as f64 / dt;
                per_submit[kind] = ((rate * TARGET_SUBMISSION_S) as usize).clamp(1, steps.max(1)).min(cap_k);
                done = end;
            }
            step0 = seg_end;
        }
        self.read_back(b, state_bytes, band_bytes, |state, bands| unpack(job, pack, state, bands))
    }

    /// Copy the state (and the bands, if `band_bytes` > 0) into the kept
    /// staging buffers in one submission, map them and hand them to `f`.
    fn read_back<R>(
        &self,
        b: &mut Buffers,
        state_bytes: u64,
        band_bytes: u64,
        f: impl FnOnce(&[VState], &[f32]) -> R,
    ) -> Result<R, String> {
        let dev = &self.device;
        let usage = wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST;
        let scope = dev.push_error_scope(wgpu::ErrorFilter::Validation);
        ensure(dev, &mut b.back_state, "read-back state", usage, state_bytes);
        if band_bytes > 0 {
            ensure(dev, &mut b.back_bands, "read-back bands", usage, band_bytes);
        }
        let back_state = &b.back_state.as_ref().expect("allocated above").buf;
        let back_bands = b.back_bands.as_ref().map(|k| &k.buf).filter(|_| band_bytes > 0);
        let mut enc = dev.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("read-back") });
        enc.copy_buffer_to_buffer(b.bound(Slot::State), 0, back_state, 0, state_bytes);
        if let Some(back) = back_bands {
            enc.copy_buffer_to_buffer(b.bound(Slot::Bands), 0, back, 0, band_bytes);
        }
        self.queue.submit([enc.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        let state_slice = back_state.slice(..state_bytes);
        let bands_slice = back_bands.map(|back| back.slice(..band_bytes));
        for slice in std::iter::once(&state_slice).chain(&bands_slice) {
            let tx = tx.clone();
            slice.map_async(wgpu::MapMode::Read, move |r| {
                let _ = tx.send(r);
            });
        }
        drop(tx);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(format!("GPU validation error reading back: {e}"));
        }
        dev.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| format!("GPU poll failed: {e}"))?;
        for _ in 0..1 + bands_slice.is_some() as usize {
            rx.recv()
                .map_err(|_| "the read-back was never answered".to_string())?
                .map_err(|e| format!("read-back failed: {e}"))?;
        }
        let out = {
            let failed = |e| format!("read-back failed: {e}");
            let state = state_slice.get_mapped_range().map_err(failed)?;
            let bands = bands_slice.as_ref().map(|s| s.get_mapped_range()).transpose().map_err(failed)?;
            f(bytemuck::cast_slice(&state[..]), bands.as_ref().map_or(&[][..], |v| bytemuck::cast_slice(&v[..])))
        };
        back_state.unmap();
        if let Some(back) = back_bands {
            back.unmap();
        }
        self.check_lost()?;
        Ok(out)
    }
}

/// A job packed for the shader.
struct Pack {
    /// The systems on the rise above each variant's reference (f64), for
    /// the step maps (none where the oil follows a law: no step maps).
    shifted: Vec<Affine>,
    pattern: Vec<u32>,
    coef: Vec<f32>,
    state: Vec<VState>,
    /// Each variant's reference temperature (K): u = T - t_ref.
    t_ref: Vec<f64>,
    /// Each variant's viscosity law; empty where the oil is constant.
    oil: Vec<OilLaw>,
}

/// One part of a system's coefficients (`Affine::coef`'s type).
type Coefs = [[[f64; COLS]; MAX_NODES]; NSIG];

/// The parts of `a` in pattern-group order: its base, then its part of
/// each of the job's `groups` (None where it has no such group).
fn parts<'a>(a: &'a Affine, groups: &[(usize, Scale)]) -> Vec<Option<&'a Coefs>> {
    let own = |&(node, scale): &(usize, Scale)| {
        a.oil.as_ref()?.groups.iter().find(|g| g.node == node && g.scale == scale).map(|g| &g.sys.coef)
    };
    std::iter::once(Some(&a.coef)).chain(groups.iter().map(own)).collect()
}

/// A pattern word: signal, row, column and group.
fn pattern_word(s: usize, row: usize, col: usize, group: usize) -> u32 {
    (s | row << PATTERN_BITS | col << (2 * PATTERN_BITS) | group << (3 * PATTERN_BITS)) as u32
}

/// The initial state of each variant: zero rise, the limits on the rise.
fn initial_state(job: &ChunkJob) -> Vec<VState> {
    job.t0
        .iter()
        .map(|&t0| {
            let mut st = VState::zeroed();
            for (j, &(_, lim)) in job.limits.iter().enumerate() {
                st.limit[j] = (lim - t0) as f32;
                // Above the limit from the start: crossed at step 0.
                st.cross_step[j] = if t0 > lim { 0 } else { NEVER };
            }
            st
        })
        .collect()
}

impl Pack {
    fn new(job: &ChunkJob) -> Result<Pack, String> {
        if job.systems[0].oil.is_some() {
            return Pack::with_oil(job);
        }
        if job.systems.iter().any(|a| a.oil.is_some()) {
            return Err("a job mixes systems with and without the oil law".into());
        }
        let nv = job.systems.len();
        let n = job.systems[0].n;
        use rayon::prelude::*;
        let shifted: Vec<Affine> = job.systems.par_iter().zip(job.t0.par_iter()).map(|(a, &t)| a.shifted(t)).collect();
        // Slots that are non-zero in any variant (the same for every variant
        // of a model, but taken from the data, not assumed).
        let mut slots = Vec::new();
        for s in 0..NSIG {
            for row in 0..n {
                for col in (0..n).chain(std::iter::once(MAX_NODES)) {
                    if shifted.iter().any(|a| a.coef[s][row][col] != 0.0) {
                        slots.push((s, row, col));
                    }
                }
            }
        }
        let pattern = slots.iter().map(|&(s, r, c)| pattern_word(s, r, c, 0)).collect();
        let mut coef = vec![0f32; slots.len() * nv];
        for (e, &(s, r, c)) in slots.iter().enumerate() {
            for (v, a) in shifted.iter().enumerate() {
                coef[e * nv + v] = a.coef[s][r][c] as f32;
            }
        }
        let state = initial_state(job);
        Ok(Pack { shifted, pattern, coef, state, t_ref: job.t0.to_vec(), oil: Vec::new() })
    }

    /// A job whose oil follows a viscosity law: the pattern of the base
    /// part (group 0), then of each group the job's variants have (groups
    /// 1..), and each variant's law. The shifted systems are made twice
    /// (once for the pattern, once for the coefficients) rather than kept:
    /// with their groups they are six times the size of a constant-oil one.
    fn with_oil(job: &ChunkJob) -> Result<Pack, String> {
        use rayon::prelude::*;
        let nv = job.systems.len();
        let n = job.systems[0].n;
        let mut groups: Vec<(usize, Scale)> = Vec::new();
        for a in job.systems {
            let oil = a.oil.as_ref().ok_or("a job mixes systems with and without the oil law")?;
            for g in &oil.groups {
                if !groups.contains(&(g.node, g.scale)) {
                    groups.push((g.node, g.scale));
                }
            }
        }
        // By node, so that the shader computes each node's ratio once.
        groups.sort_by_key(|&(node, scale)| (node, scale_code(scale)));
        if groups.len() > MAX_GROUPS {
            return Err(format!("{} oil groups: the shader holds {MAX_GROUPS}", groups.len()));
        }
        let cols = || (0..n).chain(std::iter::once(MAX_NODES));
        // The slots non-zero in any variant, per group.
        let per_group = NSIG * MAX_NODES * COLS;
        let index = |g: usize, s: usize, row: usize, col: usize| ((g * NSIG + s) * MAX_NODES + row) * COLS + col;
        let mask = job
            .systems
            .par_iter()
            .zip(job.t0.par_iter())
            .fold(
                || vec![false; (1 + groups.len()) * per_group],
                |mut m, (a, &t)| {
                    let sh = a.shifted(t);
                    for (g, part) in parts(&sh, &groups).into_iter().enumerate() {
                        let Some(c) = part else { continue };
                        for s in 0..NSIG {
                            for row in 0..n {
                                for col in cols() {
                                    m[index(g, s, row, col)] |= c[s][row][col] != 0.0;
                                }
                            }
                        }
                    }
                    m
                },
            )
            .reduce(
                || vec![false; (1 + groups.len()) * per_group],
                |mut a, b| {
                    a.iter_mut().zip(b).for_each(|(x, y)| *x |= y);
                    a
                },
            );
        let mut slots = Vec::new();
        for g in 0..=groups.len() {
            for s in 0..NSIG {
                for row in 0..n {
                    for col in cols() {
                        if mask[index(g, s, row, col)] {
                            slots.push((s, row, col, g));
                        }
                    }
                }
            }
        }
        let pattern = slots.iter().map(|&(s, r, c, g)| pattern_word(s, r, c, g)).collect();
        let mut node = [0u32; MAX_GROUPS];
        let mut scale = [0u32; MAX_GROUPS];
        for (g, &(k, sc)) in groups.iter().enumerate() {
            node[g] = k as u32;
            scale[g] = scale_code(sc);
        }
        // Each variant's coefficients (entry order) and law.
        let per_variant: Vec<(Vec<f32>, OilLaw)> = job
            .systems
            .par_iter()
            .zip(job.t0.par_iter())
            .map(|(a, &t)| {
                let sh = a.shifted(t);
                let p = parts(&sh, &groups);
                let words = slots.iter().map(|&(s, r, c, g)| p[g].map_or(0.0, |x| x[s][r][c]) as f32).collect();
                let o = a.oil.as_ref().expect("checked above");
                let law = OilLaw {
                    a: o.law.a as f32,
                    b: o.law.b as f32,
                    nu_ref: o.law.nu_ref as f32,
                    n_film: o.n_film as f32,
                    t_ref: t as f32,
                    runaway: (o.runaway_k - t) as f32,
                    outlet: o.outlet as u32,
                    n_groups: groups.len() as u32,
                    node,
                    scale,
                };
                (words, law)
            })
            .collect();
        let mut coef = vec![0f32; slots.len() * nv];
        coef.par_chunks_mut(nv).enumerate().for_each(|(e, out)| {
            for (x, (words, _)) in out.iter_mut().zip(&per_variant) {
                *x = words[e];
            }
        });
        let oil = per_variant.into_iter().map(|(_, law)| law).collect();
        Ok(Pack { shifted: Vec::new(), pattern, coef, state: initial_state(job), t_ref: job.t0.to_vec(), oil })
    }

    fn has_oil(&self) -> bool {
        !self.oil.is_empty()
    }
}

/// The affine kernel's coefficients of one stretch: every variant's RK4
/// step map ([`rk4_step_map`], f64 on the shifted systems, then cast) in
/// the layout of [`MAP_D`], [`MAP_C0`] and [`MAP_C1`], word-major.
fn step_maps(systems: &[Affine], schedule: &Schedule, seg: &Segment) -> Vec<f32> {
    use rayon::prelude::*;
    let nv = systems.len();
    // The maps in parallel (nine RK4 steps per variant: on a fast GPU this,
    // not the shader, would otherwise bound the rate), then transposed.
    let maps: Vec<StepMap> = systems.par_iter().map(|a| rk4_step_map(a, schedule, seg)).collect();
    let mut out = vec![0f32; MAP_WORDS * nv];
    out.par_chunks_mut(nv.max(1)).enumerate().for_each(|(w, words)| {
        for (x, map) in words.iter_mut().zip(&maps) {
            *x = map_word(map, w) as f32;
        }
    });
    out
}

/// Word `w` of a step map in the affine kernel's layout.
fn map_word(map: &StepMap, w: usize) -> f64 {
    if w < MAP_C0 {
        let (k, j) = ((w - MAP_D) / MAX_NODES, (w - MAP_D) % MAX_NODES);
        map.m[k][j] - if j == k { 1.0 } else { 0.0 }
    } else if w < MAP_C1 {
        map.c0[w - MAP_C0]
    } else {
        map.c1[w - MAP_C1]
    }
}

/// The stage signals of every step of the grid, with the step in the last
/// slot of stage 0 (f32, `steps x 3 x SIGW`).
pub fn signal_table(job: &ChunkJob) -> Vec<f32> {
    let mut out = Vec::with_capacity(job.grid.steps() * 3 * SIGW);
    for seg in &job.grid.segments {
        for i in 0..seg.steps {
            let t = seg.t0 + seg.h * i as f64;
            for (stage, ts) in [t, t + 0.5 * seg.h, t + seg.h].into_iter().enumerate() {
                let s = job.schedule.channels_on(seg.sched_seg, ts).signals();
                let mut row = [0f32; SIGW];
                for k in 0..NSIG {
                    row[k] = s[k] as f32;
                }
                if stage == 0 {
                    row[SIGW - 1] = seg.h as f32;
                }
                out.extend_from_slice(&row);
            }
        }
    }
    out
}

fn unpack(job: &ChunkJob, pack: &Pack, state: &[VState], bands: &[f32]) -> Vec<VariantOutput> {
    let clock = StepClock::new(job);
    let n = job.nodes();
    let bt = job.band_steps.len();
    state
        .iter()
        .enumerate()
        .map(|(v, st)| {
            let r = pack.t_ref[v];
            match st.status {
                STATUS_RUNNING => {}
                STATUS_RUNAWAY => {
                    return VariantOutput::failed(
                        job.limits.len(),
                        Failure::Runaway { at_s: clock.at(st.fail_step as u64) },
                    )
                }
                _ => return VariantOutput::failed(job.limits.len(), clock.failure_time(st.fail_step as u64)),
            }
            let mut peak = [0.0; MAX_NODES];
            let mut t_peak = [0.0; MAX_NODES];
            let mut last = [0.0; MAX_NODES];
            for k in 0..n {
                peak[k] = st.peak[k] as f64 + r;
                t_peak[k] = clock.at(st.peak_step[k] as u64);
                last[k] = st.y[k] as f64 + r;
            }
            let cross = (0..job.limits.len()).map(|j| clock.crossing(st.cross_step[j])).collect();
            let mut b = Vec::with_capacity((1 + bt) * n);
            b.extend(std::iter::repeat_n(r as f32, n));
            for s in 0..bt {
                let o = (v * bt + s) * MAX_NODES;
                b.extend(bands[o..o + n].iter().map(|&u| (u as f64 + r) as f32));
            }
            VariantOutput { peak, t_peak, last, cross, bands: b, failure: None }
        })
        .collect()
}

/// The GPU backend: a context and the chunking of jobs to its limits.
pub struct GpuBackend {
    pub ctx: GpuContext,
    /// A smaller chunk than the limits allow (tests of chunk boundaries).
    pub max_chunk: Option<usize>,
}

impl GpuBackend {
    pub fn new(ctx: GpuContext) -> GpuBackend {
        GpuBackend { ctx, max_chunk: None }
    }

    /// Variants per chunk for `entries` coefficient words per variant.
    fn chunk_limit(&self, band_total: usize, entries: usize) -> usize {
        let by_limits = self.ctx.max_chunk(band_total, entries);
        self.max_chunk.map_or(by_limits, |m| m.min(by_limits)).max(1)
    }
}

impl Backend for GpuBackend {
    fn name(&self) -> &'static str {
        "gpu"
    }

    fn adapter(&self) -> String {
        self.ctx.describe()
    }

    fn chunk_size(&self, band_total: usize) -> usize {
        // Large chunks fill a GPU; bounded by the binding limits and by the
        // f64 systems the CPU assembles for a chunk (4 KiB each).
        // The step maps are the larger coefficients per variant of a
        // constant-oil job (an oil-law job is chunked further in `run`).
        self.chunk_limit(band_total, MAP_WORDS).min(65_536)
    }

    fn supports(&self, grid: &crate::integrate::TimeGrid, limits: usize) -> Result<(), String> {
        if grid.segments.iter().any(|s| s.exact) {
            return Err("integrator = \"exact\" runs on the CPU backend only".into());
        }
        if limits > MAX_LIMITS {
            return Err(format!("{limits} limits: the GPU state holds {MAX_LIMITS}"));
        }
        Ok(())
    }

    fn run(&self, job: &ChunkJob) -> Result<Vec<VariantOutput>, BackendError> {
        let err = |message: String| BackendError { backend: "gpu".into(), message };
        self.supports(job.grid, job.limits.len()).map_err(err)?;
        // An oil-law job's pattern: at most every slot of the base part and
        // of each group (no step maps).
        let oil = job.systems.first().is_some_and(|a| !a.is_affine());
        let entries = if oil { N_FACTORS * NSIG * MAX_NODES * COLS } else { MAP_WORDS };
        let max = self.chunk_limit(job.band_steps.len(), entries);
        let mut out = Vec::with_capacity(job.systems.len());
        let mut lo = 0;
        while lo < job.systems.len() {
            let hi = (lo + max).min(job.systems.len());
            let sub = ChunkJob {
                systems: &job.systems[lo..hi],
                t0: &job.t0[lo..hi],
                schedule: job.schedule,
                grid: job.grid,
                band_steps: job.band_steps,
                limits: job.limits,
            };
            out.extend(self.ctx.run_job(&sub).map_err(err)?);
            lo = hi;
        }
        Ok(out)
    }
}
