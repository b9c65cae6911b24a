//! The device, its pipelines (built once per network shape) and the buffers
//! kept from one chunk to the next, and the run of one packed job.

use super::abi::DispatchUniform;
use super::abi::{shader_source, Shape, Slot, BINDINGS, LIMIT_VEC4S, WORKGROUP};
use super::error::{validation, GpuError};
use super::pack::{signal_table, step_maps, unpack, Pack};
use crate::engine::{ChunkJob, VariantOutput, MAX_LIMITS};
use bytemuck::Pod;
use std::collections::HashMap;
use std::mem::{size_of, size_of_val};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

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

/// The three pipelines of one network shape.
struct Pipelines {
    rk4: wgpu::ComputePipeline,
    /// The RK4 kernel with `OIL`: the factors of the oil law's groups.
    oil: wgpu::ComputePipeline,
    affine: wgpu::ComputePipeline,
}

/// Device, queue and pipelines, built once and reused for every chunk.
pub struct GpuContext {
    device: wgpu::Device,
    queue: wgpu::Queue,
    layout: wgpu::BindGroupLayout,
    pipeline_layout: wgpu::PipelineLayout,
    info: wgpu::AdapterInfo,
    limits: wgpu::Limits,
    lost: Arc<Mutex<Option<String>>>,
    /// Workgroup size the pipelines are built with.
    wg: u32,
    /// The pipelines of each network shape met so far, by shader source.
    pipelines: Mutex<HashMap<String, Arc<Pipelines>>>,
    /// The buffers and bind groups kept between chunks (one chunk at a
    /// time uses them: [`crate::engine::Backend::run`] takes `&self`).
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
    /// A stretch's step maps, which the affine group binds in the `Coef` slot.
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

    /// A context on a device the caller opened (the pipelines are built
    /// for each network shape when a job first needs them).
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
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("integrate"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let wg = workgroup_size(&info, &limits);
        GpuContext {
            device,
            queue,
            layout,
            pipeline_layout,
            info,
            limits,
            lost,
            wg,
            pipelines: Mutex::new(HashMap::new()),
            buffers: Mutex::new(Buffers::default()),
        }
    }

    /// The pipelines of `shape`, built on first use.
    fn pipelines(&self, shape: &Shape) -> Result<Arc<Pipelines>, GpuError> {
        let source = shader_source(shape);
        let mut cache = self.pipelines.lock().map_err(|_| GpuError::Poisoned)?;
        if let Some(p) = cache.get(&source) {
            return Ok(p.clone());
        }
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = self.device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("integrate.wgsl"),
            source: wgpu::ShaderSource::Wgsl(source.clone().into()),
        });
        let make = |label: &str, entry: &str, oil: bool| {
            self.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(label),
                layout: Some(&self.pipeline_layout),
                module: &module,
                entry_point: Some(entry),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants: &[("WG", self.wg as f64), ("OIL", if oil { 1.0 } else { 0.0 })],
                    ..Default::default()
                },
                cache: None,
            })
        };
        let p = Arc::new(Pipelines {
            rk4: make("integrate", "integrate", false),
            oil: make("integrate (oil law)", "integrate", true),
            affine: make("affine", "affine", false),
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(validation(format!("building the pipelines of a {}-node network", shape.n), e));
        }
        cache.insert(source, p.clone());
        Ok(p)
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
    /// band samples of `n` nodes, `entries` coefficient words and
    /// `state_bytes` of state per variant, from the storage-binding and
    /// buffer limits.
    pub fn max_chunk(&self, band_total: usize, n: usize, entries: usize, state_bytes: usize) -> usize {
        let bind = self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size) as usize;
        let per_band = (band_total * n * 4).max(4);
        let by_bands = bind / per_band;
        let by_state = bind / state_bytes.max(4);
        let by_coef = bind / (entries.max(1) * 4);
        // A memory budget of 512 MiB of buffers per chunk.
        let budget = (512usize << 20) / (per_band + state_bytes + entries.max(1) * 4);
        by_bands.min(by_state).min(by_coef).min(budget).clamp(1, 1 << 20)
    }

    fn check_lost(&self) -> Result<(), GpuError> {
        match self.lost.lock().ok().and_then(|l| l.clone()) {
            Some(m) => Err(GpuError::Lost(m)),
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
    pub fn run_job(&self, job: &ChunkJob) -> Result<Vec<VariantOutput>, GpuError> {
        self.check_lost()?;
        if job.systems.is_empty() {
            return Ok(Vec::new());
        }
        if job.limits.len() > MAX_LIMITS {
            return Err(GpuError::Job(format!("more than {MAX_LIMITS} limits")));
        }
        // The CPU's share first, before the kept buffers are taken.
        let pack = Pack::new(job)?;
        let pipelines = self.pipelines(&pack.shape)?;
        let sigtab = signal_table(job, &pack.shape);
        let mut kept = self.buffers();
        let out = self.run_packed(&mut kept, &pipelines, job, &pack, &sigtab);
        if out.is_err() {
            // Nothing half-made is kept: the next chunk (or the driver's
            // retry of this one) starts from fresh buffers.
            *kept = Buffers::default();
        }
        out
    }

    /// Long: one GPU submission in wgpu's order (buffers, bind group, dispatches per step map, copy, map,
    /// read back), with each stage's error named.
    fn run_packed(
        &self,
        b: &mut Buffers,
        pipes: &Pipelines,
        job: &ChunkJob,
        pack: &Pack,
        sigtab: &[f32],
    ) -> Result<Vec<VariantOutput>, GpuError> {
        let nv = job.systems.len();
        let n = job.nodes();
        let steps = job.grid.steps();
        let band_total = job.band_steps.len();
        let dev = &self.device;
        let bsteps: Vec<u32> =
            if job.band_steps.is_empty() { vec![u32::MAX] } else { job.band_steps.iter().map(|&s| s as u32).collect() };
        let state_bytes = size_of_val(pack.state.as_slice()) as u64;
        let band_bytes = (nv * band_total * n * size_of::<f32>()) as u64;
        // This chunk's buffers: kept ones where they fit, the data uploaded.
        let scope = dev.push_error_scope(wgpu::ErrorFilter::Validation);
        let mut replaced = [false; BINDINGS.len()];
        for x in &BINDINGS {
            let need = match x.slot {
                Slot::Dispatch => size_of::<DispatchUniform>() as u64,
                Slot::Pattern => size_of_val(pack.pattern.as_slice()) as u64,
                // The largest stretch's coefficients, uploaded stretch by stretch.
                Slot::Coef => (pack.max_words() * nv * size_of::<f32>()) as u64,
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
            return Err(validation("preparing the buffers", e));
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
            n_entries: 0,
            step_begin: 0,
            step_end: 0,
            band_total: band_total as u32,
            n_limits: job.limits.len() as u32,
            row_stride: gx * self.wg,
            seg_first: 0,
            pattern_base: 0,
            n_folded: 0,
            pad: 0,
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
        let keep = 2 * n + job.limits.len() + MARGIN;
        let rk4_iters = |words: usize| 4 * (n + words) + 4 * n + keep;
        let affine_iters = n * n + n + keep;
        let cap = |iters: usize| if is_hardware(&self.info) { usize::MAX } else { (60_000 / iters).max(1) };
        // Long horizons go in several submissions, sized from the measured
        // rate so that each takes about TARGET_SUBMISSION_S.
        let first_guess = (2_000_000 / nv.max(1)).max(1);
        let mut per_submit = [first_guess, first_guess];
        let mut step0 = 0usize;
        for (seg, stretch) in job.grid.segments.iter().zip(&pack.of_segment) {
            // A state-dependent Jacobian (the oil law) has no step map.
            let affine = stretch.is_none();
            if let Some(x) = stretch.map(|i| &pack.stretches[i]) {
                // The stretch's coefficients, its still signals folded in.
                let coef = x.coef(job.systems, &pack.t_ref, job.schedule, seg);
                let scope = dev.push_error_scope(wgpu::ErrorFilter::Validation);
                self.queue.write_buffer(b.bound(Slot::Coef), 0, bytes(&coef));
                if let Some(e) = pollster::block_on(scope.pop()) {
                    return Err(validation("uploading a stretch's coefficients", e));
                }
                (u.pattern_base, u.n_entries, u.n_folded) = (x.base as u32, x.words as u32, x.folded as u32);
            } else {
                // The stretch's step maps, in f64, moved to the rise, into
                // the kept maps buffer.
                let maps = step_maps(job.systems, &pack.t_ref, job.schedule, seg, &pack.shape);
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
                    return Err(validation("uploading the step maps", e));
                }
            }
            let (kind, pipeline, group) = if affine {
                (1, &pipes.affine, b.affine_group.as_ref())
            } else if pack.has_oil() {
                (0, &pipes.oil, b.rk4_group.as_ref())
            } else {
                (0, &pipes.rk4, b.rk4_group.as_ref())
            };
            let group = group.expect("the kernel's bind group is made above");
            let cap_k = cap(stretch.map_or(affine_iters, |i| rk4_iters(pack.stretches[i].words)));
            let seg_end = step0 + seg.steps;
            let mut done = step0;
            while done < seg_end {
                let end = (done + per_submit[kind].min(cap_k).clamp(1, seg.steps)).min(seg_end);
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
                    return Err(validation("integrating", e));
                }
                dev.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| GpuError::Poll(e.to_string()))?;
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
        f: impl FnOnce(&[u32], &[f32]) -> R,
    ) -> Result<R, GpuError> {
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
            return Err(validation("reading back", e));
        }
        dev.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| GpuError::Poll(e.to_string()))?;
        for _ in 0..1 + bands_slice.is_some() as usize {
            rx.recv()
                .map_err(|_| GpuError::ReadBack("never answered".to_string()))?
                .map_err(|e| GpuError::ReadBack(e.to_string()))?;
        }
        let out = {
            let failed = |e: wgpu::MapRangeError| GpuError::ReadBack(e.to_string());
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
