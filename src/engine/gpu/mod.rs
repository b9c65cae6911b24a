//! The wgpu backend: variants packed into storage buffers and integrated by
//! the WGSL compute shader `shaders/integrate.wgsl`, one variant per
//! invocation, in f32 on the rise above each variant's initial temperature.
//!
//! The shader gets no physics: the per-variant coefficients are
//! [`Affine::shifted`] (f64, then cast), the stage signals come from the
//! schedule, and the constants it shares with Rust are generated into a
//! prelude ([`prelude`]). [`GpuContext::new`] finds an adapter and builds the
//! pipeline once; [`GpuContext::from_device`] takes a device a test made.

use crate::engine::{Backend, BackendError, ChunkJob, StepClock, VariantOutput, MAX_LIMITS, NEVER};
use crate::model::schedule::NSIG;
use crate::model::{Affine, COLS, MAX_NODES};
use bytemuck::{Pod, Zeroable};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use wgpu::util::DeviceExt;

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

const _: () = assert!(NSIG < SIGW, "the last signal slot holds the step");
const _: () = assert!(MAX_NODES == 8, "the shader's arrays hold 8 nodes");

/// The shader's constants, generated from the Rust ones.
pub fn prelude() -> String {
    format!(
        "const MAX_NODES: u32 = {MAX_NODES}u;\nconst CONST_COL: u32 = {}u;\nconst SIGW: u32 = {SIGW}u;\nconst MAX_LIMITS: u32 = {MAX_LIMITS}u;\nconst NEVER: u32 = {NEVER}u;\n",
        COLS - 1
    )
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
    pub limit_node: [[u32; 4]; 2],
}

/// Per-variant state and results (WGSL `VState`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct VState {
    pub y: [f32; 8],
    pub comp: [f32; 8],
    pub peak: [f32; 8],
    pub peak_step: [u32; 8],
    pub limit: [f32; 8],
    pub cross_step: [u32; 8],
    pub next_band: u32,
    pub status: u32,
    pub fail_step: u32,
    pub pad: u32,
}

const _: () = assert!(std::mem::size_of::<DispatchUniform>() == 80);
const _: () = assert!(std::mem::size_of::<VState>() == 208);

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
    affine_pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    info: wgpu::AdapterInfo,
    limits: wgpu::Limits,
    lost: Arc<Mutex<Option<String>>>,
    /// Workgroup size the pipelines were built with.
    wg: u32,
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
        let storage = |binding: u32, read_only: bool, min: u64| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Storage { read_only },
                has_dynamic_offset: false,
                min_binding_size: std::num::NonZeroU64::new(min),
            },
            count: None,
        };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("integrate"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: std::num::NonZeroU64::new(std::mem::size_of::<DispatchUniform>() as u64),
                    },
                    count: None,
                },
                storage(1, true, 4),
                storage(2, true, 4),
                storage(3, true, 4),
                storage(4, true, 4),
                storage(5, false, std::mem::size_of::<VState>() as u64),
                storage(6, false, 4),
            ],
        });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("integrate"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let wg = workgroup_size(&info, &limits);
        let make = |entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&pl),
                module: &module,
                entry_point: Some(entry),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: &[("WG", wg as f64)],
                    ..Default::default()
                },
                cache: None,
            })
        };
        let pipeline = make("integrate");
        let affine_pipeline = make("affine");
        GpuContext { device, queue, pipeline, affine_pipeline, layout, info, limits, lost, wg }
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
    /// band samples, from the storage-binding and buffer limits.
    pub fn max_chunk(&self, band_total: usize, entries: usize) -> usize {
        let bind = self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size) as usize;
        let per_band = (band_total * MAX_NODES * 4).max(4);
        let by_bands = bind / per_band;
        let by_state = bind / std::mem::size_of::<VState>();
        let by_coef = bind / (entries.max(1) * 4);
        // A memory budget of 512 MiB of buffers per chunk.
        let budget = (512usize << 20) / (per_band + std::mem::size_of::<VState>() + entries.max(1) * 4);
        by_bands.min(by_state).min(by_coef).min(budget).clamp(1, 1 << 20)
    }

    fn check_lost(&self) -> Result<(), String> {
        match self.lost.lock().ok().and_then(|l| l.clone()) {
            Some(m) => Err(m),
            None => Ok(()),
        }
    }

    /// Integrate one job on the device (the job must fit [`max_chunk`]).
    ///
    /// [`max_chunk`]: GpuContext::max_chunk
    pub fn run_job(&self, job: &ChunkJob) -> Result<Vec<VariantOutput>, String> {
        self.check_lost()?;
        let nv = job.systems.len();
        if nv == 0 {
            return Ok(Vec::new());
        }
        if job.limits.len() > MAX_LIMITS {
            return Err(format!("more than {MAX_LIMITS} limits"));
        }
        let n = job.systems[0].n;
        let pack = Pack::new(job);
        let steps = job.grid.steps();
        let band_total = job.band_steps.len();
        let dev = &self.device;
        let buf_init = |label: &str, bytes: &[u8], usage: wgpu::BufferUsages| {
            dev.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents: bytes, usage })
        };
        let ro = wgpu::BufferUsages::STORAGE;
        let pattern = buf_init("pattern", bytemuck::cast_slice(&pack.pattern), ro);
        let coef = buf_init("coef", bytemuck::cast_slice(&pack.coef), ro);
        let sigtab = buf_init("sigtab", bytemuck::cast_slice(&signal_table(job)), ro);
        let bsteps: Vec<u32> =
            if job.band_steps.is_empty() { vec![u32::MAX] } else { job.band_steps.iter().map(|&s| s as u32).collect() };
        let band_steps = buf_init("band_steps", bytemuck::cast_slice(&bsteps), ro);
        let state = buf_init("state", bytemuck::cast_slice(&pack.state), ro | wgpu::BufferUsages::COPY_SRC);
        let band_bytes = (nv * band_total.max(1) * MAX_NODES * 4) as u64;
        let bands = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("bands"),
            size: band_bytes,
            usage: ro | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let uniform = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dispatch"),
            size: std::mem::size_of::<DispatchUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        // One layout, two coefficient buffers: the sparse RK4 coefficients,
        // or a stretch's step maps for the affine kernel.
        let bind_with = |coef: &wgpu::Buffer, label: &str| {
            dev.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(label),
                layout: &self.layout,
                entries: &[
                    wgpu::BindGroupEntry { binding: 0, resource: uniform.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 1, resource: pattern.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 2, resource: coef.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 3, resource: sigtab.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 4, resource: band_steps.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 5, resource: state.as_entire_binding() },
                    wgpu::BindGroupEntry { binding: 6, resource: bands.as_entire_binding() },
                ],
            })
        };
        let bind = bind_with(&coef, "integrate");
        let groups = (nv as u32).div_ceil(self.wg);
        let max_x = self.limits.max_compute_workgroups_per_dimension.max(1);
        let gx = groups.min(max_x);
        let gy = groups.div_ceil(gx);
        let mut limit_node = [[0u32; 4]; 2];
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
        // the affine kernel an 8 x 8 product; both the bookkeeping loops.
        let keep = 2 * MAX_NODES + job.limits.len() + 8;
        let rk4_iters = 4 * (MAX_NODES + pack.pattern.len()) + 4 * MAX_NODES + keep;
        let affine_iters = MAX_NODES * MAX_NODES + MAX_NODES + keep;
        let cap = |iters: usize| if is_hardware(&self.info) { usize::MAX } else { (60_000 / iters).max(1) };
        // Long horizons go in several submissions, sized from the measured
        // rate so that each takes about TARGET_SUBMISSION_S.
        let first_guess = (2_000_000 / nv.max(1)).max(1);
        let mut per_submit = [first_guess.min(cap(rk4_iters)), first_guess.min(cap(affine_iters))];
        let mut step0 = 0usize;
        for seg in &job.grid.segments {
            let (kind, pipeline, group) = if job.schedule.jacobian_constant_on(seg.sched_seg) {
                // The stretch's step maps, in f64 on the shifted systems.
                let maps = step_maps(&pack.shifted, job.schedule, seg);
                let buf = buf_init("maps", bytemuck::cast_slice(&maps), ro);
                let g = bind_with(&buf, "affine");
                (1, &self.affine_pipeline, Some(g))
            } else {
                (0, &self.pipeline, None)
            };
            let group = group.as_ref().unwrap_or(&bind);
            let cap_k = cap(if kind == 1 { affine_iters } else { rk4_iters });
            let seg_end = step0 + seg.steps;
            let mut done = step0;
            while done < seg_end {
                let end = (done + per_submit[kind].clamp(1, seg.steps)).min(seg_end);
                u.step_begin = done as u32;
                u.step_end = end as u32;
                u.seg_first = step0 as u32;
                self.queue.write_buffer(&uniform, 0, bytemuck::bytes_of(&u));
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
        let state_out: Vec<VState> = self.read_back(&state, (nv * std::mem::size_of::<VState>()) as u64)?;
        let bands_out: Vec<f32> = if band_total > 0 { self.read_back(&bands, band_bytes)? } else { Vec::new() };
        Ok(unpack(job, &pack, &state_out, &bands_out))
    }

    fn read_back<T: Pod>(&self, src: &wgpu::Buffer, size: u64) -> Result<Vec<T>, String> {
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("read-back"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("copy") });
        enc.copy_buffer_to_buffer(src, 0, &staging, 0, size);
        self.queue.submit([enc.finish()]);
        let slice = staging.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| format!("GPU poll failed: {e}"))?;
        rx.recv()
            .map_err(|_| "the read-back was never answered".to_string())?
            .map_err(|e| format!("read-back failed: {e}"))?;
        let out = {
            let view = slice.get_mapped_range().map_err(|e| format!("read-back failed: {e}"))?;
            bytemuck::cast_slice::<u8, T>(&view).to_vec()
        };
        staging.unmap();
        self.check_lost()?;
        Ok(out)
    }
}

/// A job packed for the shader.
struct Pack {
    /// The systems on the rise above each variant's reference (f64).
    shifted: Vec<Affine>,
    pattern: Vec<u32>,
    coef: Vec<f32>,
    state: Vec<VState>,
    /// Each variant's reference temperature (K): u = T - t_ref.
    t_ref: Vec<f64>,
}

impl Pack {
    fn new(job: &ChunkJob) -> Pack {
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
        let pattern = slots.iter().map(|&(s, r, c)| (s | r << 8 | c << 16) as u32).collect();
        let mut coef = vec![0f32; slots.len() * nv];
        for (e, &(s, r, c)) in slots.iter().enumerate() {
            for (v, a) in shifted.iter().enumerate() {
                coef[e * nv + v] = a.coef[s][r][c] as f32;
            }
        }
        let state = job
            .t0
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
            .collect();
        Pack { shifted, pattern, coef, state, t_ref: job.t0.to_vec() }
    }
}

/// The affine kernel's coefficients of one stretch, entry-major: the 64
/// entries of `D = M - I`, then `c0`, then `c1` of every variant, from the
/// RK4 step map of [`crate::integrate::rk4_step_map`] (f64, then cast).
fn step_maps(
    systems: &[Affine],
    schedule: &crate::model::schedule::Schedule,
    seg: &crate::integrate::Segment,
) -> Vec<f32> {
    use rayon::prelude::*;
    let nv = systems.len();
    let per = MAX_NODES * MAX_NODES + 2 * MAX_NODES;
    // The maps in parallel (nine RK4 steps per variant: on a fast GPU this,
    // not the shader, would otherwise bound the rate), then transposed.
    let maps: Vec<crate::integrate::StepMap> =
        systems.par_iter().map(|a| crate::integrate::rk4_step_map(a, schedule, seg)).collect();
    let mut out = vec![0f32; per * nv];
    for (v, map) in maps.iter().enumerate() {
        for k in 0..MAX_NODES {
            for j in 0..MAX_NODES {
                let d = map.m[k][j] - if j == k { 1.0 } else { 0.0 };
                out[(k * MAX_NODES + j) * nv + v] = d as f32;
            }
            out[(MAX_NODES * MAX_NODES + k) * nv + v] = map.c0[k] as f32;
            out[(MAX_NODES * MAX_NODES + MAX_NODES + k) * nv + v] = map.c1[k] as f32;
        }
    }
    out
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
            if st.status != 0 {
                return VariantOutput::failed(job.limits.len(), clock.failure_time(st.fail_step as u64));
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

    fn chunk_limit(&self, band_total: usize) -> usize {
        let by_limits = self.ctx.max_chunk(band_total, 80);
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
        self.chunk_limit(band_total).min(65_536)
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
        let max = self.chunk_limit(job.band_steps.len());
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
