//! The wgpu backend: every [`Backend`] op is one (or, for the multi-layer targets, a fixed
//! sequence of) WGSL compute dispatch(es) from `shaders/`, recorded into one command encoder and
//! submitted by [`Backend::flush`] (or when a download/upload needs it). All buffers live on the
//! device; nothing inside a gradient step waits for the GPU.
//!
//! # Recording
//!
//! * Scalars of a call (shapes, offsets, γ, Adam's scalars, seeds…) go into a 256-byte slot of a
//!   host-side staging area; at submit time the whole area is written into one uniform "arena"
//!   buffer (`queue.write_buffer`, ordered before the submitted commands) and each dispatch
//!   reads its slot through a dynamic offset. So one bind group per (layout, buffers) serves every
//!   call on the same buffers, whatever the scalars: bind groups are cached by buffer identity and
//!   dropped when one of their buffers is.
//! * When the arena is full, the recorded work is submitted (no wait) and recording continues.
//! * `upload` submits what is recorded first and then writes, so it lands after earlier ops and
//!   before later ones; `download` submits, copies to a staging buffer and waits.
//! * wgpu tracks the buffers of successive dispatches and inserts the barriers, so the ops have
//!   the trait's sequential semantics.
//!
//! # Kernels and determinism
//!
//! Dense layers use `dense.wgsl` (naive or tiled, a pure function of the shapes and of
//! [`WgpuOptions::dense`]); both sum k in index order, so they agree bitwise with each other.
//! Reductions (`reduce.wgsl`) run in one workgroup with a fixed tree, no float atomics: reruns
//! are bitwise reproducible; with [`WgpuOptions::reduce_wg`] = 1 they sum in index order like the
//! CPU. Randomness follows [`crate::backend::draws`] exactly (`rng_fill.wgsl`); minibatch indices
//! are bit-identical to the CPU's, normals agree to a few ulp.
//!
//! GPU failures (validation, device loss) cannot be returned through the trait: they panic with
//! the wgpu message.

use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use super::{Act, AdamStep, Backend, Layer, MlpLayout};
use crate::gpu::context::{GpuContext, test_context};
use crate::gpu::dense::{Activation, DenseKernel, DensePlan, Gemm, Tiling};
use crate::gpu::pipelines::Access;
use crate::gpu::shaders::SpecValue;
use crate::rng::streams;

/// Size of one uniform slot (≥ every params struct, a multiple of the offset alignment).
const SLOT: u64 = 256;
/// Slots in the uniform arena (1 MiB).
const SLOTS: u64 = 4096;

/// Which dense kernel the backend records.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DenseChoice {
    /// Tiled when both output dimensions are at least 32, naive otherwise.
    Auto,
    /// Always the naive reference kernel.
    Naive,
    /// Always the tiled kernel with this tiling.
    Tiled(Tiling),
}

/// Kernel choices (tests run the suite with the simple kernels too).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WgpuOptions {
    pub dense: DenseChoice,
    /// Workgroup size of the scalar reductions (a power of two; 1 = sequential, the CPU's order).
    pub reduce_wg: u32,
}

impl Default for WgpuOptions {
    fn default() -> Self {
        Self {
            dense: DenseChoice::Auto,
            reduce_wg: 256,
        }
    }
}

impl WgpuOptions {
    /// The simple reference kernels everywhere: naive dense, sequential reductions.
    pub fn simple() -> Self {
        Self {
            dense: DenseChoice::Naive,
            reduce_wg: 1,
        }
    }
}

/// A device buffer (identity + length); `GpuBuf`/`GpuIdx` wrap it with drop tracking.
#[derive(Clone, Debug)]
pub struct Raw {
    pub buffer: ::wgpu::Buffer,
    /// Length in 4-byte elements.
    pub len: usize,
    pub id: u64,
}

#[derive(Debug)]
struct DropGuard {
    id: u64,
    dropped: Arc<Mutex<Vec<u64>>>,
}

impl Drop for DropGuard {
    fn drop(&mut self) {
        if let Ok(mut d) = self.dropped.lock() {
            d.push(self.id);
        }
    }
}

/// A device buffer of `f32`.
#[derive(Debug)]
pub struct GpuBuf {
    pub raw: Raw,
    _guard: DropGuard,
}

/// A device buffer of `u32` indices.
#[derive(Debug)]
pub struct GpuIdx {
    pub raw: Raw,
    _guard: DropGuard,
}

enum Ctx {
    Owned(Arc<GpuContext>),
    Static(&'static GpuContext),
}

impl std::ops::Deref for Ctx {
    type Target = GpuContext;
    fn deref(&self) -> &GpuContext {
        match self {
            Ctx::Owned(c) => c,
            Ctx::Static(c) => c,
        }
    }
}

#[derive(Default)]
struct Recorder {
    encoder: Option<::wgpu::CommandEncoder>,
    pass: Option<::wgpu::ComputePass<'static>>,
    staged: Vec<u8>,
    dispatches: u64,
}

type BindKey = (Vec<(u32, Access)>, Vec<(u32, u64)>);

/// The wgpu backend.
pub struct WgpuBackend {
    ctx: Ctx,
    opts: WgpuOptions,
    arena: ::wgpu::Buffer,
    rec: RefCell<Recorder>,
    binds: RefCell<HashMap<BindKey, ::wgpu::BindGroup>>,
    dropped: Arc<Mutex<Vec<u64>>>,
    next_id: Cell<u64>,
    /// Scratch buffers of the multi-layer targets, grown on demand.
    scratch: RefCell<Vec<GpuBuf>>,
}

/// Panic with a GPU error (the trait has no error channel).
fn gpu_fail(what: &str, e: impl std::fmt::Display) -> ! {
    panic!("wgpu backend: {what}: {e}")
}

fn act_of(a: Act) -> Activation {
    match a {
        Act::Identity => Activation::Identity,
        Act::Relu => Activation::Relu,
    }
}

fn u32_of(n: usize, what: &str) -> u32 {
    u32::try_from(n).unwrap_or_else(|_| panic!("wgpu backend: {what} = {n} exceeds u32"))
}

/// Little-endian params block from words.
fn words(w: &[u32]) -> Vec<u8> {
    bytemuck::cast_slice(w).to_vec()
}

fn f(x: f32) -> u32 {
    x.to_bits()
}

impl WgpuBackend {
    /// A backend on an existing context.
    pub fn new(ctx: Arc<GpuContext>, opts: WgpuOptions) -> Self {
        Self::build(Ctx::Owned(ctx), opts)
    }

    /// Open a device as `gpu` says (`--adapter`, backends) and build a backend on it. Callers
    /// implementing `--backend auto` should check [`GpuContext::is_software`] on
    /// [`WgpuBackend::context`] and prefer the CPU backend on a software adapter.
    pub fn open(
        gpu: &crate::gpu::GpuOptions,
        opts: WgpuOptions,
    ) -> Result<Self, crate::gpu::GpuError> {
        Ok(Self::new(Arc::new(GpuContext::new(gpu)?), opts))
    }

    /// A backend on the shared test context, or `None` (after printing "SKIP: no wgpu adapter")
    /// when there is no adapter.
    pub fn for_tests(opts: WgpuOptions) -> Option<Self> {
        test_context().map(|c| Self::build(Ctx::Static(c), opts))
    }

    fn build(ctx: Ctx, opts: WgpuOptions) -> Self {
        assert!(
            opts.reduce_wg.is_power_of_two(),
            "reduce_wg must be a power of two"
        );
        assert!(
            SLOT.is_multiple_of(ctx.limits.min_uniform_buffer_offset_alignment as u64),
            "uniform offset alignment {} does not divide {SLOT}",
            ctx.limits.min_uniform_buffer_offset_alignment
        );
        let arena = ctx.device.create_buffer(&::wgpu::BufferDescriptor {
            label: Some("uniform arena"),
            size: SLOT * SLOTS,
            usage: ::wgpu::BufferUsages::UNIFORM | ::wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self {
            ctx,
            opts,
            arena,
            rec: RefCell::new(Recorder::default()),
            binds: RefCell::new(HashMap::new()),
            dropped: Arc::new(Mutex::new(Vec::new())),
            next_id: Cell::new(1),
            scratch: RefCell::new(Vec::new()),
        }
    }

    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    pub fn options(&self) -> WgpuOptions {
        self.opts
    }

    fn raw(&self, len: usize, label: &str) -> (Raw, DropGuard) {
        let id = self.next_id.get();
        self.next_id.set(id + 1);
        let buffer = self
            .ctx
            .storage_buffer(label, len as u64 * 4)
            .unwrap_or_else(|e| gpu_fail("allocating a buffer", e));
        (
            Raw { buffer, len, id },
            DropGuard {
                id,
                dropped: self.dropped.clone(),
            },
        )
    }

    fn new_buf(&self, len: usize) -> GpuBuf {
        let (raw, _guard) = self.raw(len, "f32 buffer");
        GpuBuf { raw, _guard }
    }

    /// Scratch buffer `i` with at least `len` elements (reallocated when too small).
    fn scratch(&self, i: usize, len: usize) -> Raw {
        let mut s = self.scratch.borrow_mut();
        while s.len() <= i {
            s.push(self.new_buf(0));
        }
        if s[i].raw.len < len {
            s[i] = self.new_buf(len.next_power_of_two());
        }
        s[i].raw.clone()
    }

    /// Submit what is recorded (no wait).
    fn submit(&self) {
        let mut rec = self.rec.borrow_mut();
        drop(rec.pass.take());
        if let Some(enc) = rec.encoder.take() {
            if !rec.staged.is_empty() {
                self.ctx.queue.write_buffer(&self.arena, 0, &rec.staged);
            }
            let cb = self
                .ctx
                .scoped("finishing the command buffer", || enc.finish());
            let cb = cb.unwrap_or_else(|e| gpu_fail("recorded work", e));
            self.ctx
                .scoped("submitting", || self.ctx.queue.submit([cb]))
                .unwrap_or_else(|e| gpu_fail("submit", e));
            rec.staged.clear();
            rec.dispatches = 0;
        }
        drop(rec);
        self.purge();
    }

    /// Forget bind groups that reference dropped buffers.
    fn purge(&self) {
        let dead: Vec<u64> =
            std::mem::take(&mut *self.dropped.lock().unwrap_or_else(|p| p.into_inner()));
        if dead.is_empty() {
            return;
        }
        let dead: std::collections::HashSet<u64> = dead.into_iter().collect();
        self.binds
            .borrow_mut()
            .retain(|(_, bufs), _| !bufs.iter().any(|(_, id)| dead.contains(id)));
    }

    /// Record one dispatch of `shader:entry` (specialised by `spec`) with `params` in its uniform
    /// slot (binding 0) and `bufs` at their bindings.
    #[allow(clippy::too_many_arguments)]
    fn dispatch(
        &self,
        shader: &'static str,
        entry: &'static str,
        spec: &[(&str, SpecValue)],
        params: &[u8],
        bufs: &[(u32, Access, &Raw)],
        groups: (u32, u32, u32),
    ) {
        if groups.0 == 0 || groups.1 == 0 || groups.2 == 0 {
            return;
        }
        assert!(
            params.len() as u64 <= SLOT,
            "params of {entry} exceed a uniform slot"
        );
        let mut sig: Vec<(u32, Access)> = vec![(0, Access::UniformDynamic)];
        sig.extend(bufs.iter().map(|&(b, a, _)| (b, a)));
        sig.sort();
        let pipeline = self
            .ctx
            .pipelines
            .get_explicit(&self.ctx, shader, entry, spec, &sig)
            .unwrap_or_else(|e| gpu_fail(&format!("pipeline {shader}:{entry}"), e));
        let mut ids: Vec<(u32, u64)> = bufs.iter().map(|&(b, _, r)| (b, r.id)).collect();
        ids.sort();
        let key: BindKey = (sig, ids);
        let bind = {
            let mut binds = self.binds.borrow_mut();
            match binds.get(&key) {
                Some(b) => b.clone(),
                None => {
                    let mut entries = vec![::wgpu::BindGroupEntry {
                        binding: 0,
                        resource: ::wgpu::BindingResource::Buffer(::wgpu::BufferBinding {
                            buffer: &self.arena,
                            offset: 0,
                            size: std::num::NonZeroU64::new(SLOT),
                        }),
                    }];
                    entries.extend(bufs.iter().map(|&(b, _, r)| ::wgpu::BindGroupEntry {
                        binding: b,
                        resource: r.buffer.as_entire_binding(),
                    }));
                    let bg = self
                        .ctx
                        .scoped(&format!("bind group for {shader}:{entry}"), || {
                            self.ctx
                                .device
                                .create_bind_group(&::wgpu::BindGroupDescriptor {
                                    label: Some(entry),
                                    layout: &pipeline.layout,
                                    entries: &entries,
                                })
                        })
                        .unwrap_or_else(|e| gpu_fail("bind group", e));
                    binds.insert(key, bg.clone());
                    bg
                }
            }
        };
        if self.rec.borrow().dispatches >= SLOTS {
            self.submit();
        }
        let mut rec = self.rec.borrow_mut();
        let offset = rec.dispatches * SLOT;
        rec.staged.resize(offset as usize, 0);
        rec.staged.extend_from_slice(params);
        rec.staged.resize((offset + SLOT) as usize, 0);
        rec.dispatches += 1;
        if rec.encoder.is_none() {
            rec.encoder = Some(self.ctx.device.create_command_encoder(
                &::wgpu::CommandEncoderDescriptor {
                    label: Some("wgpu backend"),
                },
            ));
        }
        if rec.pass.is_none() {
            let pass = rec
                .encoder
                .as_mut()
                .unwrap()
                .begin_compute_pass(&::wgpu::ComputePassDescriptor {
                    label: Some("ops"),
                    timestamp_writes: None,
                })
                .forget_lifetime();
            rec.pass = Some(pass);
        }
        let pass = rec.pass.as_mut().unwrap();
        pass.set_pipeline(&pipeline.pipeline);
        pass.set_bind_group(0, &bind, &[offset as u32]);
        pass.dispatch_workgroups(groups.0, groups.1, groups.2);
    }

    /// A 1-D grid of `ceil(n / wg)` workgroups (2-D past the per-dimension limit).
    fn grid(&self, n: usize, wg: u32) -> (u32, u32, u32) {
        if n == 0 {
            return (0, 0, 0);
        }
        let groups = u32_of(n.div_ceil(wg as usize), "workgroups");
        crate::gpu::grid_1d(groups, self.ctx.limits.max_compute_workgroups_per_dimension)
    }

    fn dense_kernel(&self, g: &Gemm) -> DenseKernel {
        match self.opts.dense {
            DenseChoice::Naive => DenseKernel::Naive,
            DenseChoice::Tiled(t) => DenseKernel::Tiled(t),
            DenseChoice::Auto => {
                if g.m >= 32 && g.n >= 32 {
                    DenseKernel::Tiled(Tiling::default())
                } else {
                    DenseKernel::Naive
                }
            }
        }
    }

    /// Record a dense product: `a`, `b` read; `bias`/`mask` read when the flags use them; `c`
    /// written.
    #[allow(clippy::too_many_arguments)]
    fn gemm(
        &self,
        g: Gemm,
        act: Activation,
        a: &Raw,
        b: &Raw,
        bias: Option<&Raw>,
        mask: Option<&Raw>,
        c: &Raw,
    ) {
        let len = |r: Option<&Raw>| r.map_or(0, |r| r.len as u64);
        crate::gpu::dense::check_extents(
            &g,
            a.len as u64,
            b.len as u64,
            c.len as u64,
            len(bias),
            len(mask),
        )
        .unwrap_or_else(|e| panic!("wgpu backend: {e}"));
        if g.m == 0 || g.n == 0 {
            return;
        }
        let plan = DensePlan::new(&self.ctx.limits, self.dense_kernel(&g), act, &g)
            .unwrap_or_else(|e| gpu_fail("dense plan", e));
        let bias = bias.unwrap_or(a);
        let mask = mask.unwrap_or(a);
        self.dispatch(
            "dense.wgsl",
            plan.entry,
            &plan.spec,
            bytemuck::bytes_of(&g),
            &[
                (1, Access::Read, a),
                (2, Access::Read, b),
                (3, Access::Read, bias),
                (4, Access::ReadWrite, c),
                (5, Access::Read, mask),
            ],
            plan.groups,
        );
    }

    fn ew(&self, entry: &'static str, n: usize, k: u32, fl: &[f32], bufs: &[(u32, Access, &Raw)]) {
        let mut w = vec![u32_of(n, "n"), k, 0, 0];
        let mut fs = [0u32; 8];
        for (i, x) in fl.iter().enumerate() {
            fs[i] = f(*x);
        }
        w.extend_from_slice(&fs);
        self.dispatch(
            "elementwise.wgsl",
            entry,
            &[("WG", 256u32.into())],
            &words(&w),
            bufs,
            self.grid(n, 256),
        );
    }

    fn reduce(
        &self,
        entry: &'static str,
        n: usize,
        slot: usize,
        f0: f32,
        bufs: &[(u32, Access, &Raw)],
    ) {
        let w = [u32_of(n, "n"), u32_of(slot, "slot"), 0, 0, f(f0), 0, 0, 0];
        self.dispatch(
            "reduce.wgsl",
            entry,
            &[("WG", self.opts.reduce_wg.into())],
            &words(&w),
            bufs,
            (1, 1, 1),
        );
    }

    #[allow(clippy::too_many_arguments)]
    fn copy_kernel(
        &self,
        entry: &'static str,
        n: usize,
        rows: usize,
        cols: usize,
        so: (usize, usize),
        dso: (usize, usize),
        bufs: &[(u32, Access, &Raw)],
    ) {
        let w = [
            u32_of(n, "n"),
            u32_of(rows, "rows"),
            u32_of(cols, "cols"),
            u32_of(so.0, "src_stride"),
            u32_of(so.1, "src_off"),
            u32_of(dso.0, "dst_stride"),
            u32_of(dso.1, "dst_off"),
            0,
        ];
        let count = if entry == "copy" { n } else { rows * cols };
        self.dispatch(
            "copy.wgsl",
            entry,
            &[("WG", 256u32.into())],
            &words(&w),
            bufs,
            self.grid(count, 256),
        );
    }

    #[allow(clippy::too_many_arguments)]
    fn rng(
        &self,
        entry: &'static str,
        seed: u64,
        stream: u64,
        step: u32,
        n: usize,
        below: u32,
        elem_offset: u32,
        out: &Raw,
    ) {
        let w = [
            seed as u32,
            (seed >> 32) as u32,
            stream as u32,
            (stream >> 32) as u32,
            0,
            0,
            u32_of(n, "n"),
            below,
            0,
            step,
            elem_offset,
            0,
        ];
        self.dispatch(
            "rng_fill.wgsl",
            entry,
            &[("WG", 64u32.into())],
            &words(&w),
            &[(1, Access::ReadWrite, out)],
            self.grid(n, 64),
        );
    }

    /// MLP forward of `net` with parameters `p` on `x` (`rows × in`) into `out`
    /// (`rows × out_dim`); the last layer adds into `out` when `accumulate` (`out += y`, exact:
    /// `(dot + b) + out`). Hidden activations in scratch slots `s0`, `s0 + 1`.
    #[allow(clippy::too_many_arguments)]
    fn mlp(
        &self,
        net: &MlpLayout,
        p: &Raw,
        x: &Raw,
        rows: usize,
        out: &Raw,
        accumulate: bool,
        s0: usize,
    ) {
        let nl = net.n_layers();
        let w = rows * net.max_width();
        let h = [self.scratch(s0, w), self.scratch(s0 + 1, w)];
        let mut cur: &Raw = x;
        for l in 0..nl {
            let layer = net.layer(l);
            let last = l + 1 == nl;
            let dst = if last { out } else { &h[l % 2] };
            let mut g = Gemm::forward(
                u32_of(rows, "rows"),
                u32_of(layer.in_dim, "in"),
                u32_of(layer.out_dim, "out"),
            )
            .offsets(0, u32_of(layer.offset, "offset"), 0)
            .bias(u32_of(layer.bias_offset(), "bias offset"));
            if last && accumulate {
                g = g.accumulate(1.0);
            }
            self.gemm(g, act_of(net.act(l)), cur, p, Some(p), None, dst);
            cur = dst;
        }
    }
}

impl Drop for WgpuBackend {
    fn drop(&mut self) {
        // Submit what is left so that recorded work is not silently lost.
        if !std::thread::panicking() {
            self.submit();
        }
    }
}

impl Backend for WgpuBackend {
    type Buf = GpuBuf;
    type Idx = GpuIdx;

    fn name(&self) -> String {
        format!("wgpu ({})", self.ctx.summary())
    }

    fn alloc(&self, len: usize) -> GpuBuf {
        self.new_buf(len)
    }

    fn alloc_idx(&self, len: usize) -> GpuIdx {
        let (raw, _guard) = self.raw(len, "index buffer");
        GpuIdx { raw, _guard }
    }

    fn buf_len(&self, buf: &GpuBuf) -> usize {
        buf.raw.len
    }

    fn upload(&self, dst: &mut GpuBuf, offset: usize, data: &[f32]) {
        assert!(
            offset + data.len() <= dst.raw.len,
            "upload of {} at {offset} into {}",
            data.len(),
            dst.raw.len
        );
        if data.is_empty() {
            return;
        }
        self.submit();
        self.ctx.queue.write_buffer(
            &dst.raw.buffer,
            offset as u64 * 4,
            bytemuck::cast_slice(data),
        );
    }

    fn download(&self, src: &GpuBuf) -> Vec<f32> {
        self.submit();
        let bytes = self
            .ctx
            .read_bytes(&src.raw.buffer, 0, src.raw.len as u64 * 4)
            .unwrap_or_else(|e| gpu_fail("download", e));
        bytemuck::pod_collect_to_vec(&bytes)
    }

    fn download_idx(&self, src: &GpuIdx) -> Vec<u32> {
        self.submit();
        let bytes = self
            .ctx
            .read_bytes(&src.raw.buffer, 0, src.raw.len as u64 * 4)
            .unwrap_or_else(|e| gpu_fail("download", e));
        bytemuck::pod_collect_to_vec(&bytes)
    }

    fn flush(&self) {
        self.submit();
    }

    fn copy(&self, src: &GpuBuf, dst: &mut GpuBuf) {
        let n = src.raw.len;
        assert!(dst.raw.len >= n, "copy: destination shorter than source");
        self.copy_kernel(
            "copy",
            n,
            0,
            0,
            (0, 0),
            (0, 0),
            &[
                (1, Access::Read, &src.raw),
                (3, Access::ReadWrite, &dst.raw),
            ],
        );
    }

    fn copy_cols(
        &self,
        rows: usize,
        cols: usize,
        src: &GpuBuf,
        src_stride: usize,
        src_off: usize,
        dst: &mut GpuBuf,
        dst_stride: usize,
        dst_off: usize,
    ) {
        if rows == 0 || cols == 0 {
            return;
        }
        assert!(
            (rows - 1) * src_stride + src_off + cols <= src.raw.len,
            "copy_cols: source out of bounds"
        );
        assert!(
            (rows - 1) * dst_stride + dst_off + cols <= dst.raw.len,
            "copy_cols: destination out of bounds"
        );
        self.copy_kernel(
            "copy_cols",
            0,
            rows,
            cols,
            (src_stride, src_off),
            (dst_stride, dst_off),
            &[
                (1, Access::Read, &src.raw),
                (3, Access::ReadWrite, &dst.raw),
            ],
        );
    }

    fn add_assign(&self, n: usize, dst: &mut GpuBuf, src: &GpuBuf) {
        assert!(
            n <= dst.raw.len && n <= src.raw.len,
            "add_assign: n out of bounds"
        );
        self.ew(
            "add_assign",
            n,
            0,
            &[],
            &[
                (1, Access::Read, &src.raw),
                (6, Access::ReadWrite, &dst.raw),
            ],
        );
    }

    fn exp(&self, n: usize, src: &GpuBuf, dst: &mut GpuBuf) {
        assert!(n <= dst.raw.len && n <= src.raw.len, "exp: n out of bounds");
        self.ew(
            "ew_exp",
            n,
            0,
            &[],
            &[
                (1, Access::Read, &src.raw),
                (6, Access::ReadWrite, &dst.raw),
            ],
        );
    }

    fn min(&self, n: usize, a: &GpuBuf, b: &GpuBuf, out: &mut GpuBuf) {
        assert!(
            n <= a.raw.len && n <= b.raw.len && n <= out.raw.len,
            "min: n out of bounds"
        );
        self.ew(
            "ew_min",
            n,
            0,
            &[],
            &[
                (1, Access::Read, &a.raw),
                (2, Access::Read, &b.raw),
                (6, Access::ReadWrite, &out.raw),
            ],
        );
    }

    fn mean(&self, n: usize, x: &GpuBuf, metrics: &mut GpuBuf, slot: usize) {
        assert!(
            n <= x.raw.len && slot < metrics.raw.len,
            "mean: out of bounds"
        );
        self.reduce(
            "mean",
            n,
            slot,
            0.0,
            &[
                (1, Access::Read, &x.raw),
                (5, Access::ReadWrite, &metrics.raw),
            ],
        );
    }

    fn sample_indices(&self, seed: u64, step: u32, bound: u32, n: usize, dst: &mut GpuIdx) {
        assert!(bound > 0, "sample_indices: empty range");
        assert!(n <= dst.raw.len, "sample_indices: n out of bounds");
        self.rng(
            "draw_indices",
            seed,
            streams::MINIBATCH,
            step,
            n,
            bound,
            0,
            &dst.raw,
        );
    }

    fn gather_rows(
        &self,
        src: &GpuBuf,
        cols: usize,
        idx: &GpuIdx,
        rows: usize,
        dst: &mut GpuBuf,
        dst_stride: usize,
        dst_off: usize,
    ) {
        if rows == 0 || cols == 0 {
            return;
        }
        assert!(rows <= idx.raw.len, "gather_rows: rows out of bounds");
        assert!(
            (rows - 1) * dst_stride + dst_off + cols <= dst.raw.len,
            "gather_rows: destination out of bounds"
        );
        self.copy_kernel(
            "gather_rows",
            0,
            rows,
            cols,
            (0, 0),
            (dst_stride, dst_off),
            &[
                (1, Access::Read, &src.raw),
                (2, Access::Read, &idx.raw),
                (3, Access::ReadWrite, &dst.raw),
            ],
        );
    }

    fn fill_normal(
        &self,
        seed: u64,
        stream: u64,
        step: u32,
        elem_offset: u32,
        n: usize,
        dst: &mut GpuBuf,
    ) {
        assert!(n <= dst.raw.len, "fill_normal: n out of bounds");
        self.rng(
            "draw_normal",
            seed,
            stream,
            step,
            n,
            0,
            elem_offset,
            &dst.raw,
        );
    }

    fn linear_forward(
        &self,
        layer: Layer,
        params: &GpuBuf,
        x: &GpuBuf,
        rows: usize,
        act: Act,
        y: &mut GpuBuf,
    ) {
        let g = Gemm::forward(
            u32_of(rows, "rows"),
            u32_of(layer.in_dim, "in"),
            u32_of(layer.out_dim, "out"),
        )
        .offsets(0, u32_of(layer.offset, "offset"), 0)
        .bias(u32_of(layer.bias_offset(), "bias offset"));
        self.gemm(
            g,
            act_of(act),
            &x.raw,
            &params.raw,
            Some(&params.raw),
            None,
            &y.raw,
        );
    }

    fn linear_backward_data(
        &self,
        layer: Layer,
        params: &GpuBuf,
        dy: &GpuBuf,
        rows: usize,
        relu_input: Option<&GpuBuf>,
        dx: &mut GpuBuf,
    ) {
        let mut g = Gemm::data_grad(
            u32_of(rows, "rows"),
            u32_of(layer.in_dim, "in"),
            u32_of(layer.out_dim, "out"),
        )
        .offsets(0, u32_of(layer.offset, "offset"), 0);
        if relu_input.is_some() {
            g = g.relu_mask(0);
        }
        self.gemm(
            g,
            Activation::Identity,
            &dy.raw,
            &params.raw,
            None,
            relu_input.map(|b| &b.raw),
            &dx.raw,
        );
    }

    fn linear_backward_params(
        &self,
        layer: Layer,
        x: &GpuBuf,
        dy: &GpuBuf,
        rows: usize,
        grads: &mut GpuBuf,
    ) {
        let g = Gemm::weight_grad(
            u32_of(rows, "rows"),
            u32_of(layer.in_dim, "in"),
            u32_of(layer.out_dim, "out"),
        )
        .offsets(0, 0, u32_of(layer.offset, "offset"));
        self.gemm(
            g,
            Activation::Identity,
            &dy.raw,
            &x.raw,
            None,
            None,
            &grads.raw,
        );
        assert!(
            rows * layer.out_dim <= dy.raw.len,
            "linear_backward_params: dy out of bounds"
        );
        let w = [
            u32_of(rows, "rows"),
            0,
            u32_of(layer.out_dim, "out"),
            u32_of(layer.bias_offset(), "bias offset"),
            0,
            0,
            0,
            0,
        ];
        self.dispatch(
            "reduce.wgsl",
            "col_sum",
            &[("WG", 64u32.into())],
            &words(&w),
            &[
                (1, Access::Read, &dy.raw),
                (5, Access::ReadWrite, &grads.raw),
            ],
            self.grid(layer.out_dim, 64),
        );
    }

    fn tanh_gaussian_sample(
        &self,
        rows: usize,
        act_dim: usize,
        head: &GpuBuf,
        eps: &GpuBuf,
        a: &mut GpuBuf,
        logp: &mut GpuBuf,
    ) {
        assert!(
            rows * 2 * act_dim <= head.raw.len
                && rows * act_dim <= eps.raw.len
                && rows * act_dim <= a.raw.len
                && rows <= logp.raw.len
        );
        let w = [u32_of(rows, "rows"), u32_of(act_dim, "act_dim"), 0, 0];
        self.dispatch(
            "policy.wgsl",
            "tanh_gaussian_sample",
            &[("WG", 64u32.into())],
            &words(&w),
            &[
                (1, Access::Read, &head.raw),
                (2, Access::Read, &eps.raw),
                (6, Access::ReadWrite, &a.raw),
                (7, Access::ReadWrite, &logp.raw),
            ],
            self.grid(rows, 64),
        );
    }

    fn tanh_gaussian_backward(
        &self,
        rows: usize,
        act_dim: usize,
        head: &GpuBuf,
        eps: &GpuBuf,
        a: &GpuBuf,
        g_a: &GpuBuf,
        g_logp: &GpuBuf,
        d_head: &mut GpuBuf,
    ) {
        assert!(rows * 2 * act_dim <= head.raw.len && rows * 2 * act_dim <= d_head.raw.len);
        let w = [u32_of(rows, "rows"), u32_of(act_dim, "act_dim"), 0, 0];
        self.dispatch(
            "policy.wgsl",
            "tanh_gaussian_backward",
            &[("WG", 64u32.into())],
            &words(&w),
            &[
                (1, Access::Read, &head.raw),
                (2, Access::Read, &eps.raw),
                (3, Access::Read, &a.raw),
                (4, Access::Read, &g_a.raw),
                (5, Access::Read, &g_logp.raw),
                (6, Access::ReadWrite, &d_head.raw),
            ],
            self.grid(rows * act_dim, 64),
        );
    }

    fn soft_value_target(
        &self,
        n: usize,
        q1: &GpuBuf,
        q2: &GpuBuf,
        logp: &GpuBuf,
        alpha: &GpuBuf,
        out: &mut GpuBuf,
    ) {
        self.ew(
            "soft_value_target",
            n,
            0,
            &[],
            &[
                (1, Access::Read, &q1.raw),
                (2, Access::Read, &q2.raw),
                (3, Access::Read, &logp.raw),
                (4, Access::Read, &alpha.raw),
                (6, Access::ReadWrite, &out.raw),
            ],
        );
    }

    fn half_mse_grad(
        &self,
        n: usize,
        pred: &GpuBuf,
        target: &GpuBuf,
        grad: &mut GpuBuf,
        metrics: &mut GpuBuf,
        slot: usize,
    ) {
        assert!(slot < metrics.raw.len);
        self.reduce(
            "half_mse_grad",
            n,
            slot,
            0.0,
            &[
                (1, Access::Read, &pred.raw),
                (2, Access::Read, &target.raw),
                (5, Access::ReadWrite, &grad.raw),
                (6, Access::ReadWrite, &metrics.raw),
            ],
        );
    }

    fn policy_loss_grad(
        &self,
        n: usize,
        q1: &GpuBuf,
        q2: &GpuBuf,
        logp: &GpuBuf,
        alpha: &GpuBuf,
        g_q1: &mut GpuBuf,
        g_q2: &mut GpuBuf,
        g_logp: &mut GpuBuf,
        metrics: &mut GpuBuf,
        slot: usize,
    ) {
        assert!(slot < metrics.raw.len);
        self.reduce(
            "policy_loss_grad",
            n,
            slot,
            0.0,
            &[
                (1, Access::Read, &q1.raw),
                (2, Access::Read, &q2.raw),
                (3, Access::Read, &logp.raw),
                (4, Access::Read, &alpha.raw),
                (5, Access::ReadWrite, &g_q1.raw),
                (6, Access::ReadWrite, &g_q2.raw),
                (7, Access::ReadWrite, &g_logp.raw),
                (8, Access::ReadWrite, &metrics.raw),
            ],
        );
    }

    fn alpha_loss_grad(
        &self,
        n: usize,
        logp: &GpuBuf,
        alpha: &GpuBuf,
        target_entropy: f32,
        g_log_alpha: &mut GpuBuf,
        metrics: &mut GpuBuf,
        slot: usize,
    ) {
        assert!(slot < metrics.raw.len);
        self.reduce(
            "alpha_loss_grad",
            n,
            slot,
            target_entropy,
            &[
                (1, Access::Read, &logp.raw),
                (2, Access::Read, &alpha.raw),
                (5, Access::ReadWrite, &g_log_alpha.raw),
                (6, Access::ReadWrite, &metrics.raw),
            ],
        );
    }

    fn averaged_value_target(
        &self,
        net: &MlpLayout,
        sets: &[&GpuBuf],
        s2: &GpuBuf,
        r: &GpuBuf,
        d: &GpuBuf,
        gamma: f32,
        rows: usize,
        y: &mut GpuBuf,
    ) {
        assert!(!sets.is_empty(), "averaged_value_target: no parameter sets");
        assert_eq!(net.out_dim(), 1, "a value network has one output");
        let acc = self.scratch(0, rows);
        for (k, p) in sets.iter().enumerate() {
            self.mlp(net, &p.raw, &s2.raw, rows, &acc, k > 0, 1);
        }
        self.ew(
            "value_target",
            rows,
            0,
            &[gamma, sets.len() as f32],
            &[
                (1, Access::Read, &r.raw),
                (2, Access::Read, &d.raw),
                (3, Access::Read, &acc),
                (6, Access::ReadWrite, &y.raw),
            ],
        );
    }

    fn averaged_twin_q_target(
        &self,
        net: &MlpLayout,
        sets: &[(&GpuBuf, &GpuBuf)],
        s2a2: &GpuBuf,
        logp2: &GpuBuf,
        alpha: &GpuBuf,
        r: &GpuBuf,
        d: &GpuBuf,
        gamma: f32,
        rows: usize,
        y: &mut GpuBuf,
    ) {
        assert!(
            !sets.is_empty(),
            "averaged_twin_q_target: no parameter sets"
        );
        assert_eq!(net.out_dim(), 1, "a Q network has one output");
        let acc = self.scratch(0, rows);
        let q1 = self.scratch(1, rows);
        let q2 = self.scratch(2, rows);
        for (k, (p1, p2)) in sets.iter().enumerate() {
            self.mlp(net, &p1.raw, &s2a2.raw, rows, &q1, false, 3);
            self.mlp(net, &p2.raw, &s2a2.raw, rows, &q2, false, 3);
            self.ew(
                "twin_min_acc",
                rows,
                k as u32,
                &[],
                &[
                    (1, Access::Read, &q1),
                    (2, Access::Read, &q2),
                    (6, Access::ReadWrite, &acc),
                ],
            );
        }
        self.ew(
            "twin_target",
            rows,
            0,
            &[gamma, sets.len() as f32],
            &[
                (1, Access::Read, &r.raw),
                (2, Access::Read, &d.raw),
                (3, Access::Read, &acc),
                (4, Access::Read, &logp2.raw),
                (5, Access::Read, &alpha.raw),
                (6, Access::ReadWrite, &y.raw),
            ],
        );
    }

    fn adam(&self, p: &mut GpuBuf, g: &GpuBuf, m: &mut GpuBuf, v: &mut GpuBuf, h: AdamStep) {
        let n = p.raw.len;
        assert!(
            g.raw.len >= n && m.raw.len >= n && v.raw.len >= n,
            "adam: buffer lengths"
        );
        self.ew(
            "adam",
            n,
            0,
            &[
                h.beta1,
                h.beta2,
                h.one_minus_beta1,
                h.one_minus_beta2,
                h.eps,
                h.step_size,
                h.bias_c2_sqrt,
            ],
            &[
                (1, Access::Read, &g.raw),
                (6, Access::ReadWrite, &p.raw),
                (7, Access::ReadWrite, &m.raw),
                (8, Access::ReadWrite, &v.raw),
            ],
        );
    }

    fn polyak(&self, target: &mut GpuBuf, online: &GpuBuf, tau: f32) {
        let n = target.raw.len.min(online.raw.len);
        self.ew(
            "polyak",
            n,
            0,
            &[tau, 1.0 - tau],
            &[
                (1, Access::Read, &online.raw),
                (6, Access::ReadWrite, &target.raw),
            ],
        );
    }
}
