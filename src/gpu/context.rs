//! The wgpu context: instance, adapter choice, device and queue, built once per process (or per
//! test) and shared by every kernel.
//!
//! * Adapter choice: `--adapter <substring>` (case-insensitive match on the adapter name) picks
//!   one by name; otherwise the best by device type, discrete > integrated > virtual > other >
//!   software (CPU), ties broken by backend (Vulkan, Metal, DX12, GL).
//! * The device is created with the adapter's real limits (not WebGPU's defaults: storage
//!   buffers of > 128 MiB and 1024-invocation workgroups are needed) and no optional features.
//! * Errors: wgpu reports validation and out-of-memory errors asynchronously. [`GpuContext::scoped`]
//!   wraps work in error scopes and turns them into [`GpuError`]s; anything escaping a scope is
//!   recorded by the uncaptured-error handler, and a device loss by the device-lost callback; both
//!   surface at the next [`GpuContext::check`] (called by every `submit_and_wait` / readback)
//!   instead of panicking inside wgpu.
//! * The device and queue are public fields and [`GpuContext::from_device`] builds a context
//!   around an existing pair, so tests can inject their own.

use std::sync::{Arc, Mutex};

use crate::gpu::pipelines::PipelineCache;

/// Errors of the GPU layer.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error(
        "no wgpu adapter found (backends {backends}); on Linux install a Vulkan driver, e.g. `apt-get install mesa-vulkan-drivers` for the lavapipe software adapter"
    )]
    NoAdapter { backends: String },
    #[error("no wgpu adapter matches --adapter '{wanted}'; available: {available}")]
    NoMatchingAdapter { wanted: String, available: String },
    #[error("requesting a device from adapter '{adapter}' failed: {source}")]
    RequestDevice {
        adapter: String,
        #[source]
        source: wgpu::RequestDeviceError,
    },
    #[error("GPU device lost ({reason}): {message}")]
    DeviceLost { reason: String, message: String },
    #[error("GPU out of memory during {what}")]
    OutOfMemory { what: String },
    #[error("GPU validation error during {what}: {message}")]
    Validation { what: String, message: String },
    #[error("GPU internal error during {what}: {message}")]
    Internal { what: String, message: String },
    #[error("waiting for the GPU failed: {0}")]
    Poll(String),
    #[error("mapping a GPU buffer for readback failed: {0}")]
    Map(String),
    #[error("shader composition failed: {0}")]
    Shader(#[from] crate::gpu::shaders::ShaderError),
    #[error("{0}")]
    Invalid(String),
}

pub type Result<T, E = GpuError> = std::result::Result<T, E>;

/// How to choose the adapter.
#[derive(Clone, Debug, Default)]
pub struct GpuOptions {
    /// Case-insensitive substring of the adapter name (`--adapter`).
    pub adapter: Option<String>,
    /// Backends to consider; `None`: `WGPU_BACKEND` from the environment, else the primary
    /// backends (Vulkan, Metal, DX12).
    pub backends: Option<wgpu::Backends>,
    /// Refuse software adapters (lavapipe/llvmpipe, SwiftShader, WARP).
    pub require_hardware: bool,
    /// Runtime checks compiled into the shaders (`ASAC_SHADER_CHECKS` overrides).
    pub shader_checks: ShaderChecks,
}

/// The runtime checks naga compiles into our shaders. `All` (the library default, and what the
/// test suite runs): wgpu's ordinary `create_shader_module` — bounds-checked accesses, a counter in
/// every loop against infinite loops, guarded integer division. `Bounds`: bounds checks only.
/// `Off`: none of them — for our own shaders, whose loops are bounded by uniform or specialised
/// sizes, whose divisors are nonzero constants or sizes the host asserts nonzero, and whose
/// indices the tests check under `All` (an out-of-bounds access would be clamped there and show
/// as a mismatch against the CPU backend). The CLI runs with `Off`: on an H100 the checks cost
/// ~40 % of a gradient step (benches/NOTES.md). Results of in-bounds code do not depend on it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ShaderChecks {
    #[default]
    All,
    Bounds,
    Off,
}

impl ShaderChecks {
    /// `ASAC_SHADER_CHECKS=all|bounds|off` if set, else `default`.
    pub fn from_env_or(default: Self) -> Result<Self> {
        Self::parse(std::env::var("ASAC_SHADER_CHECKS").ok().as_deref(), default)
    }

    /// The value of `ASAC_SHADER_CHECKS` (`None`: unset, `default`).
    pub fn parse(v: Option<&str>, default: Self) -> Result<Self> {
        match v {
            None => Ok(default),
            Some("all") => Ok(Self::All),
            Some("bounds") => Ok(Self::Bounds),
            Some("off") => Ok(Self::Off),
            Some(v) => Err(GpuError::Invalid(format!(
                "ASAC_SHADER_CHECKS={v:?} is not a setting: use all, bounds or off (or leave it unset)"
            ))),
        }
    }

    /// The wgpu setting; `None` for `All` (the ordinary, safe `create_shader_module`).
    pub fn runtime_checks(self) -> Option<wgpu::ShaderRuntimeChecks> {
        let mut c = wgpu::ShaderRuntimeChecks::checked();
        match self {
            Self::All => return None,
            Self::Bounds => {}
            Self::Off => c.bounds_checks = false,
        }
        c.force_loop_bounding = false;
        c.int_div_checks = false;
        Some(c)
    }
}

/// One adapter, for `asac-gpu info` and for choosing.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: wgpu::Backend,
    pub device_type: wgpu::DeviceType,
    pub driver: String,
    pub driver_info: String,
    pub vendor: u32,
    pub device: u32,
    pub software: bool,
    /// The device-local memory (on Vulkan) and the compute capabilities that bear on kernel
    /// speed (subgroups, cooperative matrices, storage bindings per stage, workgroup memory),
    /// when listed from an adapter.
    pub caps: Option<String>,
}

impl AdapterSummary {
    pub fn from_info(info: &wgpu::AdapterInfo) -> Self {
        Self {
            name: info.name.clone(),
            backend: info.backend,
            device_type: info.device_type,
            driver: info.driver.clone(),
            driver_info: info.driver_info.clone(),
            vendor: info.vendor,
            device: info.device,
            software: info_is_software(info),
            caps: None,
        }
    }

    /// The summary with the adapter's memory and speed-relevant capabilities (`caps`).
    pub fn from_adapter(adapter: &wgpu::Adapter) -> Self {
        let (f, l) = (adapter.features(), adapter.limits());
        let coop: Vec<String> = adapter
            .cooperative_matrix_properties()
            .iter()
            .map(|p| format!("{}x{}x{} {:?}->{:?}", p.m_size, p.n_size, p.k_size, p.ab_type, p.cr_type))
            .collect();
        let caps = format!(
            "device-local memory: {}; subgroups: {}; cooperative matrices (wgpu {}): {}; storage buffers \
             per stage: {}; workgroup memory: {} B",
            device_local_bytes(adapter).map_or("not reported".to_string(), crate::backend::gb),
            if f.contains(wgpu::Features::SUBGROUP) {
                let i = adapter.get_info();
                match (i.subgroup_min_size, i.subgroup_max_size) {
                    (lo, hi) if lo == hi => format!("yes, {lo} lanes"),
                    (lo, hi) => format!("yes, {lo}–{hi} lanes"),
                }
            } else {
                "no".to_string()
            },
            if f.contains(wgpu::Features::EXPERIMENTAL_COOPERATIVE_MATRIX) {
                "feature offered"
            } else {
                "feature not offered"
            },
            if coop.is_empty() { "none".to_string() } else { coop.join(", ") },
            l.max_storage_buffers_per_shader_stage,
            l.max_compute_workgroup_storage_size,
        );
        Self { caps: Some(caps), ..Self::from_info(&adapter.get_info()) }
    }
}

impl std::fmt::Display for AdapterSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} [{} {:?}{}] driver: {} {}",
            self.name,
            self.backend,
            self.device_type,
            if self.software { ", software" } else { "" },
            self.driver,
            self.driver_info
        )
    }
}

/// What `ASAC_PROFILE` asks of the wgpu backend: `1` a timestamp after every dispatch
/// ([`ProfileMode::Dispatch`]), `span` one at each end of a submission ([`ProfileMode::Span`]);
/// unset or `0`, no profiling; anything else is an error.
pub fn profile_mode() -> Result<Option<ProfileMode>> {
    parse_profile_mode(std::env::var("ASAC_PROFILE").ok().as_deref())
}

/// The value of `ASAC_PROFILE` (see [`profile_mode`]).
pub fn parse_profile_mode(v: Option<&str>) -> Result<Option<ProfileMode>> {
    match v {
        None | Some("0") => Ok(None),
        Some("1") => Ok(Some(ProfileMode::Dispatch)),
        Some("span") => Ok(Some(ProfileMode::Span)),
        Some(v) => Err(GpuError::Invalid(format!(
            "ASAC_PROFILE={v:?} is not a setting: use 1 (a timestamp per dispatch), span (two per submission) \
             or 0 (or leave it unset)"
        ))),
    }
}

/// See [`profile_mode`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProfileMode {
    /// Per-kernel times: a timestamp after every dispatch (each adds a stall).
    Dispatch,
    /// The device's busy span per submission, first dispatch to last: two timestamps, so the
    /// span is the device's own time for the chain with hardly any profiler cost — against the
    /// unprofiled wall time it tells whether the card or the host bounds a step.
    Span,
}

/// The device-local memory of a Vulkan adapter in bytes: its largest `DEVICE_LOCAL` heap (not
/// their sum: drivers may list a host-visible window into the same memory as a second heap).
/// `None` on the other backends, whose memory wgpu does not report.
pub fn device_local_bytes(adapter: &wgpu::Adapter) -> Option<u64> {
    // SAFETY: the raw adapter is used for one query that reads properties and changes nothing,
    // while `adapter` (and so its instance) is alive.
    let hal = unsafe { adapter.as_hal::<wgpu::hal::api::Vulkan>() }?;
    let props = unsafe {
        hal.shared_instance().raw_instance().get_physical_device_memory_properties(hal.raw_physical_device())
    };
    const DEVICE_LOCAL: u32 = 1; // VK_MEMORY_HEAP_DEVICE_LOCAL_BIT
    props.memory_heaps_as_slice().iter().filter(|h| h.flags.as_raw() & DEVICE_LOCAL != 0).map(|h| h.size).max()
}

/// Whether an adapter is a CPU implementation (lavapipe reports "llvmpipe (LLVM …)").
pub fn info_is_software(info: &wgpu::AdapterInfo) -> bool {
    let name = info.name.to_lowercase();
    info.device_type == wgpu::DeviceType::Cpu
        || ["llvmpipe", "lavapipe", "swiftshader", "softpipe", "microsoft basic render"]
            .iter()
            .any(|s| name.contains(s))
}

fn default_backends(opts: &GpuOptions) -> wgpu::Backends {
    opts.backends.or_else(wgpu::Backends::from_env).unwrap_or(wgpu::Backends::PRIMARY)
}

fn new_instance(backends: wgpu::Backends) -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = backends;
    desc.flags = wgpu::InstanceFlags::from_build_config().with_env();
    // `WGPU_BACKEND=noop WGPU_NOOP_BACKEND=1`: wgpu's no-op device (nothing executes, buffers
    // read back zeros), for measuring the host's recording cost alone (benches/NOTES.md).
    desc.backend_options = wgpu::BackendOptions::from_env_or_default();
    wgpu::Instance::new(desc)
}

fn rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let ty = match info.device_type {
        _ if info_is_software(info) => 0,
        wgpu::DeviceType::DiscreteGpu => 4,
        wgpu::DeviceType::IntegratedGpu => 3,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 1,
        wgpu::DeviceType::Cpu => 0,
    };
    let be = match info.backend {
        wgpu::Backend::Vulkan => 4,
        wgpu::Backend::Metal => 3,
        wgpu::Backend::Dx12 => 2,
        wgpu::Backend::Gl => 1,
        _ => 0,
    };
    (ty, be)
}

/// Every adapter of the given backends (`None`: as [`GpuOptions::backends`]), best first.
pub fn adapters(backends: Option<wgpu::Backends>) -> Vec<AdapterSummary> {
    let opts = GpuOptions { backends, ..Default::default() };
    let backends = default_backends(&opts);
    let instance = new_instance(backends);
    let mut list = pollster::block_on(instance.enumerate_adapters(backends));
    list.sort_by_key(|a| std::cmp::Reverse(rank(&a.get_info())));
    list.iter().map(AdapterSummary::from_adapter).collect()
}

#[derive(Default)]
struct ErrorSink {
    lost: Option<(String, String)>,
    uncaptured: Vec<String>,
}

/// The GPU context. Cheap to share by reference; `Send + Sync`.
pub struct GpuContext {
    /// `None` when built around an injected device.
    pub instance: Option<wgpu::Instance>,
    pub adapter: Option<wgpu::Adapter>,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
    /// Compiled pipelines of this device.
    pub pipelines: PipelineCache,
    /// The runtime checks its shaders are compiled with ([`ShaderChecks::All`] for an injected
    /// device).
    pub shader_checks: ShaderChecks,
    sink: Arc<Mutex<ErrorSink>>,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext").field("adapter", &AdapterSummary::from_info(&self.info)).finish()
    }
}

impl GpuContext {
    /// Choose an adapter as `opts` says and open a device on it.
    pub fn new(opts: &GpuOptions) -> Result<Self> {
        let backends = default_backends(opts);
        let instance = new_instance(backends);
        let mut found = pollster::block_on(instance.enumerate_adapters(backends));
        if found.is_empty() {
            return Err(GpuError::NoAdapter { backends: format!("{backends:?}") });
        }
        found.sort_by_key(|a| std::cmp::Reverse(rank(&a.get_info())));
        let describe = |list: &[wgpu::Adapter]| {
            list.iter().map(|a| AdapterSummary::from_info(&a.get_info()).to_string()).collect::<Vec<_>>().join("; ")
        };
        let available = describe(&found);
        if let Some(want) = &opts.adapter {
            let w = want.to_lowercase();
            found.retain(|a| a.get_info().name.to_lowercase().contains(&w));
            if found.is_empty() {
                return Err(GpuError::NoMatchingAdapter { wanted: want.clone(), available });
            }
        }
        if opts.require_hardware {
            found.retain(|a| !info_is_software(&a.get_info()));
            if found.is_empty() {
                return Err(GpuError::NoMatchingAdapter { wanted: "a hardware adapter".into(), available });
            }
        }
        let adapter = found.swap_remove(0);
        let info = adapter.get_info();
        let limits = adapter.limits();
        // `ASAC_PROFILE=1` / `=span`: timestamp queries inside passes, for the wgpu backend's
        // GPU timing (benchmarks only; nothing else asks for optional features).
        let ts = wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::TIMESTAMP_QUERY_INSIDE_PASSES;
        let profile = profile_mode()?.is_some() && adapter.features().contains(ts);
        // Subgroup operations where offered: the reductions' last tree levels use them
        // (`reduce.wgsl` `SG`, bitwise the plain tree).
        let sub = adapter.features() & wgpu::Features::SUBGROUP;
        let desc = wgpu::DeviceDescriptor {
            label: Some("asac-gpu"),
            required_features: if profile { ts | sub } else { sub },
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&desc))
            .map_err(|source| GpuError::RequestDevice { adapter: info.name.clone(), source })?;
        let mut ctx = Self::from_device(device, queue, info);
        ctx.shader_checks = ShaderChecks::from_env_or(opts.shader_checks)?;
        ctx.instance = Some(instance);
        ctx.adapter = Some(adapter);
        Ok(ctx)
    }

    /// The device-local memory of this context's adapter ([`device_local_bytes`]); `None` for an
    /// injected device or a backend other than Vulkan.
    pub fn device_memory(&self) -> Option<u64> {
        self.adapter.as_ref().and_then(device_local_bytes)
    }

    /// The one subgroup size of this device, where it has subgroup operations enabled and its
    /// subgroups are always that size (`subgroup_min_size == subgroup_max_size`: NVIDIA 32,
    /// lavapipe 8); `None` otherwise.
    pub fn subgroup_size(&self) -> Option<u32> {
        let (lo, hi) = (self.info.subgroup_min_size, self.info.subgroup_max_size);
        (self.device.features().contains(wgpu::Features::SUBGROUP) && lo == hi && lo.is_power_of_two()).then_some(lo)
    }

    /// Build a context around an existing device and queue (tests inject their own this way).
    /// Installs the uncaptured-error handler and the device-lost callback on `device`.
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue, info: wgpu::AdapterInfo) -> Self {
        let sink = Arc::new(Mutex::new(ErrorSink::default()));
        let s = sink.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let mut g = s.lock().unwrap_or_else(|p| p.into_inner());
            if g.uncaptured.len() < 16 {
                g.uncaptured.push(e.to_string());
            }
        }));
        let s = sink.clone();
        device.set_device_lost_callback(move |reason, message| {
            let mut g = s.lock().unwrap_or_else(|p| p.into_inner());
            g.lost.get_or_insert((format!("{reason:?}"), message));
        });
        let limits = device.limits();
        Self {
            instance: None,
            adapter: None,
            pipelines: PipelineCache::new(),
            shader_checks: ShaderChecks::All,
            device,
            queue,
            info,
            limits,
            sink,
        }
    }

    pub fn summary(&self) -> AdapterSummary {
        AdapterSummary::from_info(&self.info)
    }

    /// A software (CPU) adapter such as lavapipe: correct but slow, so `--backend auto` should
    /// prefer the CPU backend on it.
    pub fn is_software(&self) -> bool {
        info_is_software(&self.info)
    }

    /// Errors recorded outside any scope, and device loss, since the last call.
    pub fn check(&self) -> Result<()> {
        let mut g = self.sink.lock().unwrap_or_else(|p| p.into_inner());
        if let Some((reason, message)) = &g.lost {
            return Err(GpuError::DeviceLost { reason: reason.clone(), message: message.clone() });
        }
        if !g.uncaptured.is_empty() {
            let message = std::mem::take(&mut g.uncaptured).join("\n");
            return Err(GpuError::Validation { what: "earlier GPU work (uncaptured)".into(), message });
        }
        Ok(())
    }

    /// Run `f` inside validation, out-of-memory and internal error scopes; the first error any of
    /// them caught becomes the result.
    pub fn scoped<T>(&self, what: &str, f: impl FnOnce() -> T) -> Result<T> {
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let internal = self.device.push_error_scope(wgpu::ErrorFilter::Internal);
        let out = f();
        let e_internal = pollster::block_on(internal.pop());
        let e_oom = pollster::block_on(oom.pop());
        let e_validation = pollster::block_on(validation.pop());
        if let Some(e) = e_oom.or(e_validation).or(e_internal) {
            return Err(Self::convert(what, e));
        }
        self.check()?;
        Ok(out)
    }

    fn convert(what: &str, e: wgpu::Error) -> GpuError {
        let what = what.to_string();
        match e {
            wgpu::Error::OutOfMemory { .. } => GpuError::OutOfMemory { what },
            wgpu::Error::Validation { description, .. } => GpuError::Validation { what, message: description },
            wgpu::Error::Internal { description, .. } => GpuError::Internal { what, message: description },
        }
    }

    /// Submit command buffers and block until they have executed.
    pub fn submit_and_wait(&self, cmds: impl IntoIterator<Item = wgpu::CommandBuffer>) -> Result<()> {
        let idx = self.scoped("queue submit", || self.queue.submit(cmds))?;
        self.wait(Some(idx))
    }

    /// Block until the given submission (or all work) has executed.
    pub fn wait(&self, idx: Option<wgpu::SubmissionIndex>) -> Result<()> {
        self.device
            .poll(wgpu::PollType::Wait { submission_index: idx, timeout: None })
            .map_err(|e| GpuError::Poll(e.to_string()))?;
        self.check()
    }

    /// A storage buffer (STORAGE | COPY_SRC | COPY_DST) of `size` bytes, zero-initialised.
    pub fn storage_buffer(&self, label: &str, size: u64) -> Result<wgpu::Buffer> {
        let size = size.max(4).next_multiple_of(4);
        if size > self.limits.max_buffer_size {
            return Err(GpuError::Invalid(format!(
                "buffer '{label}' of {size} bytes exceeds the device's max_buffer_size {}",
                self.limits.max_buffer_size
            )));
        }
        self.scoped(&format!("creating buffer '{label}' ({size} bytes)"), || {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        })
    }

    /// A storage buffer holding `data`.
    pub fn storage_buffer_init<T: bytemuck::Pod>(&self, label: &str, data: &[T]) -> Result<wgpu::Buffer> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let buf = self.storage_buffer(label, bytes.len() as u64)?;
        if !bytes.is_empty() {
            self.queue.write_buffer(&buf, 0, bytes);
        }
        Ok(buf)
    }

    /// A uniform buffer (UNIFORM | COPY_DST) holding `value`.
    pub fn uniform_buffer<T: bytemuck::Pod>(&self, label: &str, value: &T) -> Result<wgpu::Buffer> {
        let bytes = bytemuck::bytes_of(value);
        let buf = self.scoped(&format!("creating uniform buffer '{label}'"), || {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: (bytes.len() as u64).next_multiple_of(16),
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        })?;
        self.queue.write_buffer(&buf, 0, bytes);
        Ok(buf)
    }

    /// Copy `size` bytes of `buf` from `offset` back to the host (blocks; never call inside a
    /// gradient step). `offset` and `size` must be multiples of 4.
    pub fn read_bytes(&self, buf: &wgpu::Buffer, offset: u64, size: u64) -> Result<Vec<u8>> {
        if size == 0 {
            return Ok(Vec::new());
        }
        if !offset.is_multiple_of(4) || !size.is_multiple_of(4) || offset + size > buf.size() {
            return Err(GpuError::Invalid(format!(
                "readback of {size} bytes at {offset} from a {}-byte buffer (multiples of 4 within it)",
                buf.size()
            )));
        }
        let staging = self.scoped("creating a readback buffer", || self.readback_buffer("readback", size))?;
        let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("readback") });
        enc.copy_buffer_to_buffer(buf, offset, &staging, 0, size);
        self.submit_and_wait([enc.finish()])?;
        self.read_mapped(&staging, size)
    }

    /// A buffer of `size` bytes that copies land in and the host maps to read (MAP_READ | COPY_DST).
    pub fn readback_buffer(&self, label: &str, size: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// The first `size` bytes of `staging` (a MAP_READ buffer), once the work submitted before
    /// has executed (blocking).
    pub fn read_mapped(&self, staging: &wgpu::Buffer, size: u64) -> Result<Vec<u8>> {
        let (tx, rx) = std::sync::mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, ..size, move |r| {
            let _ = tx.send(r);
        });
        self.wait(None)?;
        rx.recv()
            .map_err(|_| GpuError::Map("the map callback never ran".into()))?
            .map_err(|e| GpuError::Map(e.to_string()))?;
        let data = staging.get_mapped_range(..size).map_err(|e| GpuError::Map(e.to_string()))?.to_vec();
        staging.unmap();
        Ok(data)
    }

    /// Read a whole buffer as `T`s.
    pub fn read<T: bytemuck::Pod>(&self, buf: &wgpu::Buffer) -> Result<Vec<T>> {
        let size = buf.size() / std::mem::size_of::<T>() as u64 * std::mem::size_of::<T>() as u64;
        Ok(bytemuck::pod_collect_to_vec(&self.read_bytes(buf, 0, size)?))
    }
}

/// For GPU tests: a shared context on the best adapter, or `None` after printing
/// "SKIP: no wgpu adapter (…)". With `ASAC_REQUIRE_GPU=1` a missing adapter panics instead, so a
/// CI job that installed lavapipe cannot pass by skipping.
pub fn test_context() -> Option<&'static GpuContext> {
    static CTX: std::sync::OnceLock<Option<GpuContext>> = std::sync::OnceLock::new();
    let ctx = CTX.get_or_init(|| match GpuContext::new(&GpuOptions::default()) {
        Ok(c) => {
            eprintln!("gpu tests on: {}", c.summary());
            Some(c)
        }
        Err(e) => {
            if std::env::var("ASAC_REQUIRE_GPU").is_ok_and(|v| v == "1") {
                panic!("ASAC_REQUIRE_GPU=1 but no wgpu adapter: {e}");
            }
            None
        }
    });
    if ctx.is_none() {
        println!("SKIP: no wgpu adapter (install mesa-vulkan-drivers for lavapipe)");
    }
    ctx.as_ref()
}

#[cfg(test)]
mod tests {
    use super::ShaderChecks;

    #[test]
    fn shader_checks_setting() {
        assert_eq!(ShaderChecks::parse(None, ShaderChecks::Off).unwrap(), ShaderChecks::Off);
        assert_eq!(ShaderChecks::parse(Some("all"), ShaderChecks::Off).unwrap(), ShaderChecks::All);
        assert_eq!(ShaderChecks::parse(Some("bounds"), ShaderChecks::All).unwrap(), ShaderChecks::Bounds);
        assert_eq!(ShaderChecks::parse(Some("off"), ShaderChecks::All).unwrap(), ShaderChecks::Off);
        let e = ShaderChecks::parse(Some("none"), ShaderChecks::All).unwrap_err().to_string();
        assert!(e.contains("ASAC_SHADER_CHECKS=\"none\"") && e.contains("all, bounds or off"), "{e}");
        // All is wgpu's ordinary checked module; the others turn loop bounding and division
        // guards off, and Off also the bounds checks.
        assert!(ShaderChecks::All.runtime_checks().is_none());
        let b = ShaderChecks::Bounds.runtime_checks().unwrap();
        assert!(b.bounds_checks && !b.force_loop_bounding && !b.int_div_checks);
        let o = ShaderChecks::Off.runtime_checks().unwrap();
        assert!(!o.bounds_checks && !o.force_loop_bounding && !o.int_div_checks);
    }
}
