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
//!   before later ones; `download` submits the recorded work with a copy into the backend's one
//!   readback buffer at its end, and waits.
//! * wgpu tracks the buffers of successive dispatches and inserts the barriers, so the ops have
//!   the trait's sequential semantics.
//!
//! # Fused kernels
//!
//! With [`WgpuOptions::fuse`] (the default) the multi-op trait methods record fused kernels: the
//! K-set targets and the tape forwards run `mlp.wgsl` (every layer of an MLP in one dispatch, a
//! row tile resident in workgroup memory, all K parameter sets of the averaged target in one
//! grid; independent forwards recorded one after another share one dispatch, see `mlp.rs`; the
//! K values' combine into y is formed by the critics' loss that reads y, see `target.rs`); the
//! twin critics run as paired dispatches (`dense.wgsl` `PAIR`); a hidden layer's weight
//! and data gradient are one dispatch (`DUAL`), the bias gradient a ones column of the weight
//! gradient; Adam for every network with the Polyak update is `adam.wgsl`; the minibatch is
//! `gather.wgsl` (`minibatch.wgsl`, which also runs beside the previous step's Adam, see
//! `held.rs`); the policy sample draws its noise inline. Each keeps the summation order of the
//! chain of simple dispatches it replaces, which `fuse: false` records instead (tests compare
//! the two bitwise). [`Backend::dispatch_count`] counts what was recorded; `ASAC_PROFILE=1`
//! times every dispatch with timestamp queries ([`Backend::profile_report`]), `ASAC_PROFILE=span`
//! only each submission's device span.
//!
//! # Kernels and determinism
//!
//! Dense layers use `dense.wgsl` (naive or tiled, a pure function of the shapes and of
//! [`WgpuOptions::dense`]); both sum k in index order, so they agree bitwise with each other.
//! Reductions (`reduce.wgsl`) run in one workgroup with a fixed tree, no float atomics: reruns
//! are bitwise reproducible; with [`WgpuOptions::reduce_wg`] = 1 they sum in index order like the
//! CPU. Where the device has one subgroup size the tree's last levels go through subgroup
//! shuffles instead of workgroup memory ([`WgpuOptions::subgroups`]), pairing the same numbers:
//! the same bits. Randomness follows [`crate::backend::draws`] exactly (`rng_fill.wgsl`);
//! minibatch indices are bit-identical to the CPU's, normals agree to a few ulp.
//!
//! GPU failures (validation, device loss) cannot be returned through the trait: they panic with
//! the wgpu message.

use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use super::{Act, AdamSet, AdamStep, Backend, Capacity, GatherInto, Layer, MlpLayout, NoiseAt};
use crate::gpu::context::{GpuContext, test_context};
use crate::gpu::dense::{
    AUTO_TILES, Activation, DenseKernel, DensePlan, Gemm, KGROUP_TILE, KGROUP_WIDE_TILES, KR, Layouts, SplitPlan,
    THIN_KGROUP_TILE, THIN_MIN_K, THIN_TILE, Tiling, auto_split, auto_tiling,
};
use crate::gpu::pipelines::Access;
use crate::gpu::shaders::SpecValue;
use crate::rng::streams;

mod held;
mod mlp;
mod target;
use held::{HeadBackward, HeldDispatch, HiddenBackward, Join, SAMPLE_WG, Sample, SoftLosses, TanhBackward};
use mlp::{HeldBack, MLP_TAPE_LAYERS, MlpJob, MlpOut};
pub use mlp::{MLP_BKS, MLP_ROWS};
use target::HeldTarget;

/// Size of one uniform slot (≥ every params struct, a multiple of the offset alignment).
const SLOT: u64 = 512;
/// Slots in the uniform arena (128 KiB): recorded work is submitted (without waiting) whenever
/// they are used up, so that the GPU starts on the first gradient steps of an update while the
/// host still records the later ones (one submit per `update` — the arena had 4096 slots —
/// left the GPU idle for the whole recording: ~18 % of a training vector step with 64 envs).
/// Nothing is read back: there is still no host sync inside an update.
const SLOTS: u64 = 256;
/// After a download (the GPU has drained) the first automatic submit comes after this many
/// dispatches (about one gradient step), and each later one after twice as many as the one
/// before, up to [`SLOTS`]: the GPU starts on an update's first step at once instead of idling
/// while the host records the first [`SLOTS`] dispatches (~16 gradient steps, ~1.2 ms on the
/// H100's host, of a ~21 ms training vector step with 64 envs). `ASAC_FIRST_SUBMIT=256` restores
/// the fixed chunk. Submission boundaries change no value.
const FIRST_SUBMIT: u64 = 16;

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
    /// Record the fused kernels (bias gradient inside the weight-gradient product, the one-pass
    /// K-set target, the paired / multi-buffer ops); `false` records every op as the chain of
    /// simple single-purpose dispatches it replaces (the reference the fused kernels are tested
    /// against).
    pub fuse: bool,
    /// The fused MLP kernel's `(rows per workgroup, staged k depth)`; `None` chooses by shape
    /// and device (tests run every tiling: all sum k in the same order).
    pub mlp_tile: Option<(u32, u32)>,
    /// Let independent fused MLP forwards recorded one after another share one dispatch (the
    /// K target sets, the critics and the policy and value networks of a step; see `mlp.rs`).
    pub merge: bool,
    /// The fused MLP kernel reads its activation tile four k at a time, one vec4 per row
    /// (`mlp.wgsl` `HV`); `false` (the default: +0.7 % at K = 10, batch 256, on an H200)
    /// reads one element per k. The same values either way.
    pub mlp_quad: bool,
    /// The fused MLP's activation rows padded by four floats (`mlp.wgsl` `HPAD`), so that the
    /// thin head's per-row reads do not all fall in one bank. The same values either way.
    pub mlp_pad: bool,
    /// The fused MLP's warps span 8 column groups × 4 row groups (`mlp.wgsl` `WT`) instead of
    /// 32 × 1: fewer shared-memory cycles per k. The same values either way.
    pub mlp_warp_tile: bool,
    /// The fused MLP stages four adjacent outputs' weights per vec4 store (`mlp.wgsl` `WV`)
    /// instead of four scalar transposing stores. The same values either way.
    pub mlp_vec_stage: bool,
    /// The fused MLP's thin head (a last layer of at most `MLP_THIN` outputs, one invocation
    /// per row and output) stages output j's weights at j·(k + 1) instead of j·k (`mlp.wgsl`
    /// `HSK`), where they fit: a warp's invocations, consecutive outputs of a row, then read
    /// different banks instead of one. The same values either way.
    pub mlp_head_skew: bool,
    /// The fused MLP's hidden-layer tiles of a dispatch that binds several parameter buffers
    /// load their weights under one branch on the binding per tile (`mlp.wgsl` `SW`, `share`)
    /// instead of one per four loads, and its thin head stages its weights four per branch
    /// instead of one: a branch's loads must land before the next branch's start (+4–6 % per
    /// step on an H100, benches/NOTES.md session 27). The same values either way.
    pub mlp_tile_switch: bool,
    /// The shared-memory layouts of the tiled dense products (`dense.wgsl` AV, BV, DW, TPAD),
    /// each where the tiling allows it (default [`Layouts::DEFAULT`]). The same values with any
    /// of them.
    pub dense_layouts: Layouts,
    /// The reductions' last tree levels combine through subgroup shuffles where the device has
    /// one subgroup size (`reduce.wgsl` `SG`, [`GpuContext::subgroup_size`]) instead of through
    /// workgroup memory and a barrier each. The same bits either way.
    pub subgroups: bool,
    /// The shortest k at which a weight gradient (with `fuse`) is split into k ranges summed by
    /// separate workgroups and then added in range order ([`auto_split`]: the weight gradients
    /// from this batch size on); `u32::MAX` never splits. The one option that changes values:
    /// a split product sums its k in a different order (fixed by the shapes). Default
    /// [`SPLIT_MIN_K`](crate::gpu::dense::SPLIT_MIN_K) = 1 024, timed on an H200 in session 21
    /// (benches/NOTES.md: +20 % at batch 1 024, +84 % at 4 096); `ASAC_SPLIT_K=0` turns it off.
    pub split_min_k: u32,
    /// The critics' rank-one heads' backward joins the hidden layer's below (`dense.wgsl`
    /// `HEAD`, `held.rs`): one dispatch fewer per step, but each tile of the hidden layer's data
    /// gradient forms the head's data gradient again. Off by default: on an H200 (session 21) the
    /// join was ≈ 1.7 % slower at batch 256, where the card, not the dispatch count, is the bound.
    /// The same values either way. `ASAC_HEAD_JOIN=1` turns it on.
    pub head_join: bool,
    /// Which backward products (data and weight gradients) sum k in [`KR`] ranges, the range
    /// sums added in order ([`Gemm::ranged`], `dense.wgsl`'s ranged order), so that their tilings
    /// can run in k-group forms ([`WgpuBackend::grouped`]): one group of invocations per range,
    /// all at once ([`KGroups`]). Changes values (a different fixed order, the same from every
    /// kernel); the forwards keep k order, so the fused MLP stays bitwise the chain of layer
    /// forwards. [`KGroups::Thin`] by default since session 23 (an H200, batch 256, K = 10:
    /// +4.9 % over `Off`; benches/NOTES.md); `ASAC_KGROUPS=0|1|2` (off, all, thin).
    pub kgroups: KGroups,
    /// With [`KGroups::All`], the 16 × 64 and 32 × 64 tilings too run in their k-group forms
    /// ([`KGROUP_WIDE_TILES`]; the hidden layers' backward at batch 256), not only the 16 × 32 and
    /// the thin one. Off by default: on an H100 (session 23) they made those dispatches ≈ 15 µs
    /// slower each. The same values either way. `ASAC_KGROUP_WIDE=1` turns it on.
    pub kgroup_wide: bool,
    /// With k groups, a `DUAL` dispatch whose jobs sum [`KR`] ranges or one runs in the k-group
    /// form too (the heads' backward: the weight gradient's 256-deep chain in 8 ranges beside
    /// data gradients of k = the head's outputs), the groups of a one-range job each summing a row
    /// tile of their own ([`Tiling::job_rows`]). The same values either way.
    /// `ASAC_KGROUP_SPREAD=0` turns it off.
    pub kgroup_spread: bool,
}

/// Which backward products sum k in the ranged order and run in k-group forms
/// ([`WgpuOptions::kgroups`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KGroups {
    /// None: every product sums k in order (`ASAC_KGROUPS=0`).
    Off,
    /// Every backward product (`=1`, session 22). On an H100 (session 23) the thin products'
    /// k-group forms gained ≈ 9 µs per step at batch 256, and the ranged order cost the ungrouped
    /// hidden layers as much: no faster than `Off`.
    All,
    /// The thin ones (`=2`, the default): fewer than 16 rows or columns (a ones column not
    /// counted), the products `THIN_TILE` runs — the heads' weight gradients and the input
    /// layers' — which then run [`THIN_KGROUP_TILE`]; the others keep k order. Which products sum
    /// in ranges depends on their shapes alone, so the fused and unfused recordings agree bitwise.
    Thin,
}

impl KGroups {
    /// The value of `ASAC_KGROUPS` (0, 1 or 2: `knob_values`).
    fn of_knob(v: u32) -> Self {
        match v {
            0 => KGroups::Off,
            1 => KGroups::All,
            _ => KGroups::Thin,
        }
    }

    /// Whether backward product `g` sums in the ranged order.
    pub fn ranges(self, g: &Gemm) -> bool {
        match self {
            KGroups::Off => false,
            KGroups::All => true,
            KGroups::Thin => crate::gpu::dense::is_thin(g.m, g.n - u32::from(g.has_ones())),
        }
    }
}

impl Default for WgpuOptions {
    fn default() -> Self {
        Self {
            dense: DenseChoice::Auto,
            reduce_wg: 256,
            fuse: true,
            mlp_tile: None,
            merge: true,
            mlp_quad: false,
            mlp_pad: true,
            mlp_warp_tile: true,
            mlp_vec_stage: true,
            mlp_head_skew: true,
            mlp_tile_switch: true,
            dense_layouts: Layouts::DEFAULT,
            subgroups: true,
            split_min_k: crate::gpu::dense::SPLIT_MIN_K,
            head_join: false,
            kgroups: KGroups::Thin,
            kgroup_wide: false,
            kgroup_spread: true,
        }
    }
}

impl WgpuOptions {
    /// The simple reference kernels everywhere: naive dense, sequential reductions, no fusion.
    pub fn simple() -> Self {
        Self {
            dense: DenseChoice::Naive,
            reduce_wg: 1,
            fuse: false,
            mlp_tile: None,
            merge: false,
            mlp_quad: false,
            mlp_pad: false,
            mlp_warp_tile: false,
            mlp_vec_stage: false,
            mlp_head_skew: false,
            mlp_tile_switch: false,
            dense_layouts: Layouts::NONE,
            subgroups: false,
            split_min_k: u32::MAX,
            head_join: false,
            kgroups: KGroups::Off,
            kgroup_wide: false,
            kgroup_spread: false,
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

/// The third job of a `BESIDE` dispatch ([`WgpuBackend::backward_dual`]), per member.
struct Beside<'a> {
    x: [&'a Raw; 2],
    dy: [&'a Raw; 2],
    dx: [&'a Raw; 2],
}

/// A recorded dispatch's pipeline and bind group, cached under everything that selects them:
/// shader, entry point, specialisation and every binding's (slot, access, buffer id), in the
/// caller's order. The lookup hashes those in place (no allocation); a hit is checked against
/// the stored copy, so a hash collision only costs a rebuild.
struct Bound {
    shader: &'static str,
    entry: &'static str,
    spec: Vec<(String, (u8, u32))>,
    bufs: Vec<(u32, Access, u64)>,
    pipeline: Arc<crate::gpu::pipelines::Pipeline>,
    bind: ::wgpu::BindGroup,
}

impl Bound {
    fn hash(shader: &str, entry: &str, spec: &[(&str, SpecValue)], bufs: &[(u32, Access, &Raw)]) -> u64 {
        use std::hash::{BuildHasher, Hash, Hasher};
        let mut h = foldhash::fast::FixedState::with_seed(0x5ac).build_hasher();
        // The shader and entry by address (static strings), the specialisation by value and name
        // length: hashing the names' text was ≈ 40 % of `dispatch`'s own time, and `matches`
        // compares the text anyway (a collision costs a rebuild, which the steady-step test of
        // `learner_gpu` would catch).
        (shader.as_ptr() as usize, entry.as_ptr() as usize).hash(&mut h);
        for (n, v) in spec {
            (n.len(), v.key()).hash(&mut h);
        }
        for &(b, a, r) in bufs {
            (b, a, r.id).hash(&mut h);
        }
        h.finish()
    }

    fn matches(&self, shader: &str, entry: &str, spec: &[(&str, SpecValue)], bufs: &[(u32, Access, &Raw)]) -> bool {
        self.shader == shader
            && self.entry == entry
            && self.spec.len() == spec.len()
            && self.spec.iter().zip(spec).all(|((n, k), (m, v))| n == m && *k == v.key())
            && self.bufs.len() == bufs.len()
            && self.bufs.iter().zip(bufs).all(|(&(b, a, id), &(c, d, r))| b == c && a == d && id == r.id)
    }
}

/// The wgpu backend.
pub struct WgpuBackend {
    ctx: Ctx,
    opts: WgpuOptions,
    arena: ::wgpu::Buffer,
    rec: RefCell<Recorder>,
    bound: RefCell<HashMap<u64, Bound>>,
    dropped: Arc<Mutex<Vec<u64>>>,
    next_id: Cell<u64>,
    /// Dispatches recorded since the backend was built ([`Backend::dispatch_count`]).
    total_dispatches: Cell<u64>,
    tune: Tune,
    /// The reductions' subgroup tail, 0 for none (`reduce.wgsl` `SG`, see `reduce_spec`).
    reduce_sg: u32,
    /// The knobs set in the environment (`tune_summary`), for [`Backend::name`].
    tuned_by: String,
    prof: Option<RefCell<Profiler>>,
    /// Scratch buffers of the multi-layer targets, grown on demand.
    scratch: RefCell<Vec<GpuBuf>>,
    /// One-element buffers bound to the unused read-write slots of multi-buffer kernels (each
    /// slot its own buffer, so no buffer is bound writable twice).
    dummies: RefCell<Vec<GpuBuf>>,
    /// Fused MLP forwards held back so that the next independent one can join their dispatch.
    pending: RefCell<Option<HeldBack>>,
    /// An averaged target's combine held back so that the critics' loss can form it (`target.rs`).
    held_target: RefCell<Option<HeldTarget>>,
    /// A dispatch held back so that the next op can join it (`held.rs`).
    held_op: RefCell<Option<HeldDispatch>>,
    /// Dispatches after which the next automatic submit happens (see [`FIRST_SUBMIT`]).
    submit_at: Cell<u64>,
    /// Submissions so far (tests).
    submits: Cell<u64>,
    /// The notes [`WgpuBackend::knob_note`] has printed (each once).
    knob_notes: RefCell<Vec<String>>,
    /// Device objects made so far: (buffers, bind groups) — [`WgpuBackend::objects_made`].
    made: Cell<(u64, u64)>,
    /// The downloads' readback buffer (MAP_READ), grown to a power of two as needed.
    readback: RefCell<Option<::wgpu::Buffer>>,
    /// Host µs spent ending passes and finishing the command buffers, and submitting them,
    /// since `profile_reset` ([`Backend::submit_times`]).
    submit_us: Cell<[f64; 2]>,
}

/// The first of the two scratch buffers (one per pair member) of the k-split products.
const SPLIT_SCRATCH: usize = 8;

/// Tuning knobs read from the environment once per backend (benchmarking on a device; the
/// defaults are the automatic choices; none but `ASAC_SPLIT_K` changes a value). Dense products:
/// `ASAC_DENSE_TILE=64|32|16`, `ASAC_DENSE_BK=16|32|64` (the staged k depth of those tiles),
/// `ASAC_THIN_BK=16|32|64|128|256` (the staged k depth of the thin tile, `THIN_TILE`: the heads'
/// and input layers' weight gradients, the action gradient; 32 by default),
/// The layouts, each `=0` (off) or `=1` (on; unset: the default): `ASAC_DENSE_AV` (the tiles'
/// register rows adjacent, one load each, `Tiling::adjacent_rows`; off by default, see
/// `Layouts::DEFAULT`), `ASAC_DENSE_BV` (register columns adjacent, `Tiling::adjacent_cols`), `ASAC_DENSE_DW`
/// (warps of 8 × 4 invocations, `Tiling::warp_tiles`), `ASAC_DENSE_PAD` (the staged tiles' rows
/// padded, `TILE_PAD`).
/// The fused MLP: `ASAC_MLP_ROWS=4|8|16|32`, `ASAC_MLP_BK=8|16|32`, `ASAC_MLP_WIDE_AT=N` (with
/// neither knob, a larger row tile, at a shallower stage where it needs one, where it still
/// gives ≥ N workgroups; 128 by default, `0`: never; `mlp.rs` `choose_tile`), and the layouts
/// `ASAC_MLP_QUAD` (its activations read four k at a time; off by default), `ASAC_MLP_PAD` (its
/// activation rows padded), `ASAC_MLP_WT` (its warps four row groups wide), `ASAC_MLP_WV` (its
/// weights staged by vec4 stores), `ASAC_MLP_HSK` (its thin head's staged weights one float apart
/// per output), `ASAC_MLP_SW` (a hidden tile's loads under one branch on the parameter binding),
/// each `=0|1`; `ASAC_FUSED_MLP=0` (record the per-layer chain
/// instead), `ASAC_MLP_MERGE=0` (one dispatch per fused forward, none shared). The step:
/// `ASAC_TARGET_JOIN=0` (the averaged target's combine as its own dispatch, see `target.rs`),
/// `ASAC_LOSS_SOFT=0` (the critics' loss as its own dispatch, not beside the soft losses),
/// `ASAC_FORWARD_SAMPLE=0` (the policy sample in its own dispatch, not in the forward of its head,
/// see `mlp.rs`),
/// `ASAC_TANH_JOIN=0` (the tanh-Gaussian backward as its own dispatch, not in the epilogue of the
/// summed action gradient), `ASAC_SAMPLE_PAIR=0` (two policy samples in two dispatches),
/// `ASAC_ALPHA_JOIN=0` (the temperature's loss in its own dispatch, not beside the soft losses),
/// `ASAC_EXP_JOIN=0` (α = exp(log α) in its own dispatch, not in Adam's), `ASAC_GATHER_JOIN=0` (the
/// minibatch in its own dispatch, not beside the previous step's Adam), `ASAC_HEAD_JOIN=0|1` (the
/// critics' heads' backward in the hidden layer's dispatch, off by default, [`WgpuOptions::head_join`];
/// all seven see `held.rs`),
/// `ASAC_FIRST_SUBMIT=N` (1 to 256: the first automatic submit after a download, see [`FIRST_SUBMIT`]).
/// Reductions: `ASAC_SUBGROUPS=0|1` (`0`: every tree level in workgroup memory,
/// [`WgpuOptions::subgroups`]).
/// The knobs that change values (summation order): `ASAC_SPLIT_K=N`, the shortest k a
/// weight gradient is split at ([`WgpuOptions::split_min_k`]; default 1 024, `0`: never), and
/// `ASAC_KGROUPS=0|1|2`, the backward products' ranged order and k-group tiling
/// ([`WgpuOptions::kgroups`], [`KGroups`]: off, all, the thin ones; `ASAC_KGROUP_WIDE=0|1`, its wider tilings' forms, and
/// `ASAC_KGROUP_SPREAD=0|1`, its dual dispatches with one-range jobs, change no value).
/// Those set are named in [`Backend::name`], so a benchmark's log says what it ran.
const TUNE_KNOBS: [&str; 33] = [
    "ASAC_DENSE_TILE",
    "ASAC_DENSE_BK",
    "ASAC_THIN_BK",
    "ASAC_DENSE_AV",
    "ASAC_DENSE_BV",
    "ASAC_DENSE_DW",
    "ASAC_DENSE_PAD",
    "ASAC_MLP_ROWS",
    "ASAC_MLP_BK",
    "ASAC_MLP_WIDE_AT",
    "ASAC_MLP_QUAD",
    "ASAC_MLP_PAD",
    "ASAC_MLP_WT",
    "ASAC_MLP_WV",
    "ASAC_MLP_HSK",
    "ASAC_MLP_SW",
    "ASAC_FUSED_MLP",
    "ASAC_MLP_MERGE",
    "ASAC_TARGET_JOIN",
    "ASAC_LOSS_SOFT",
    "ASAC_FORWARD_SAMPLE",
    "ASAC_TANH_JOIN",
    "ASAC_SAMPLE_PAIR",
    "ASAC_ALPHA_JOIN",
    "ASAC_EXP_JOIN",
    "ASAC_GATHER_JOIN",
    "ASAC_HEAD_JOIN",
    "ASAC_FIRST_SUBMIT",
    "ASAC_SUBGROUPS",
    "ASAC_SPLIT_K",
    "ASAC_KGROUPS",
    "ASAC_KGROUP_WIDE",
    "ASAC_KGROUP_SPREAD",
];

/// The values a knob takes.
#[derive(Clone, Debug)]
enum KnobValues {
    /// One of these.
    OneOf(Vec<u32>),
    /// A whole number in this range.
    Within(u32, u32),
    /// Any whole number.
    Any,
}

/// The values knob `k` of [`TUNE_KNOBS`] takes (those its reader would not pass over in silence).
fn knob_values(k: &str) -> KnobValues {
    match k {
        // The row counts `auto_tile` finds in AUTO_TILES (the first tile of each: 16 is 16 × 64).
        "ASAC_DENSE_TILE" => {
            let mut rows: Vec<u32> = AUTO_TILES.iter().map(|t| t.bm).collect();
            rows.dedup();
            KnobValues::OneOf(rows)
        }
        "ASAC_DENSE_BK" => KnobValues::OneOf(vec![16, 32, 64]),
        "ASAC_THIN_BK" => KnobValues::OneOf(vec![16, 32, 64, 128, 256]),
        "ASAC_MLP_ROWS" => KnobValues::OneOf(mlp::MLP_ROWS.to_vec()),
        "ASAC_MLP_BK" => KnobValues::OneOf(mlp::MLP_BKS.to_vec()),
        "ASAC_FIRST_SUBMIT" => KnobValues::Within(1, SLOTS as u32),
        "ASAC_SPLIT_K" | "ASAC_MLP_WIDE_AT" => KnobValues::Any,
        "ASAC_KGROUPS" => KnobValues::OneOf(vec![0, 1, 2]),
        _ => KnobValues::OneOf(vec![0, 1]),
    }
}

/// That every knob `var` has a value for is one it takes ([`knob_values`]): [`Tune::from_env`]
/// and the planners would pass over any other value and run the default, unnoticed, in a
/// benchmark meant to A/B it.
fn check_knobs(var: impl Fn(&str) -> Option<String>) -> Result<(), String> {
    if let Some((k, why)) = RETIRED_KNOBS.iter().find(|(k, _)| var(k).is_some()) {
        return Err(format!("{k} is no longer a knob ({why}; benches/NOTES.md): unset it"));
    }
    TUNE_KNOBS.iter().try_for_each(|k| knob(&var, k).map(drop))
}

/// Knobs that were taken out once a card had timed them, and what became of each: set, one
/// would otherwise be passed over in silence and an A/B of it measure the default twice.
const RETIRED_KNOBS: [(&str, &str); 6] = [
    (
        "ASAC_LOSS_SAMPLE",
        "the critics' loss runs beside the soft losses since session 19; ASAC_LOSS_SOFT=0 keeps it apart",
    ),
    ("ASAC_MLP_AHEAD", "two staged tiles in flight did not move the fused forward on an H100, session 24"),
    ("ASAC_MLP_UNROLL", "the unrolled tile multiply did not move the fused forward on an H100, session 24"),
    ("ASAC_MLP_DEEP", "the deepest-stage rule was slower in the step on an H100, session 27"),
    ("ASAC_MLP_WIDE", "the wide rule is the default since session 27; ASAC_MLP_WIDE_AT=0 turns it off"),
    ("ASAC_THIN_DUAL", "the heads' data gradients apart were slower on an H100, session 27"),
];

/// Knob `k`'s value (`None`: unset), or why it cannot be used.
fn knob(var: &impl Fn(&str) -> Option<String>, k: &str) -> Result<Option<u32>, String> {
    const WHERE: &str = "(the knobs are listed at `Tune` in src/backend/wgpu/mod.rs) or unset it";
    let Some(v) = var(k) else { return Ok(None) };
    let n = v.parse::<u32>().map_err(|_| format!("{k}={v:?} is not a whole number: give one {WHERE}"))?;
    let wanted = match knob_values(k) {
        KnobValues::OneOf(ok) if !ok.contains(&n) => Some(ok.iter().map(u32::to_string).collect::<Vec<_>>().join(", ")),
        KnobValues::Within(lo, hi) if !(lo..=hi).contains(&n) => Some(format!("{lo} to {hi}")),
        _ => None,
    };
    match wanted {
        Some(w) => Err(format!("{k}={v:?} is not a value it takes: give one of {w} {WHERE}")),
        None => Ok(Some(n)),
    }
}

/// `NAME=value` of every knob `var` has a value for, in [`TUNE_KNOBS`] order.
fn tune_summary(var: impl Fn(&str) -> Option<String>) -> String {
    TUNE_KNOBS.iter().filter_map(|k| var(k).map(|v| format!("{k}={v}"))).collect::<Vec<_>>().join(" ")
}

#[derive(Clone, Copy, Debug, Default)]
struct Tune {
    dense_tile: Option<u32>,
    dense_bk: Option<u32>,
    thin_bk: Option<u32>,
    dense_av: Option<bool>,
    dense_bv: Option<bool>,
    dense_dw: Option<bool>,
    dense_pad: Option<bool>,
    mlp_rows: Option<u32>,
    mlp_bk: Option<u32>,
    mlp_wide_at: Option<u32>,
    mlp_quad: Option<bool>,
    mlp_pad: Option<bool>,
    mlp_wt: Option<bool>,
    mlp_wv: Option<bool>,
    mlp_hsk: Option<bool>,
    mlp_sw: Option<bool>,
    no_fused_mlp: bool,
    no_mlp_merge: bool,
    no_target_join: bool,
    no_loss_soft: bool,
    no_forward_sample: bool,
    no_tanh_join: bool,
    no_sample_pair: bool,
    no_alpha_join: bool,
    no_exp_join: bool,
    no_gather_join: bool,
    head_join: Option<bool>,
    first_submit: Option<u32>,
    subgroups: Option<bool>,
    split_min_k: Option<u32>,
    kgroups: Option<KGroups>,
    kgroup_wide: Option<bool>,
    kgroup_spread: Option<bool>,
}

impl Tune {
    /// `opts` with the layouts and the subgroup tail that the knobs set (`=0` off, `=1` on).
    fn apply(&self, opts: WgpuOptions) -> WgpuOptions {
        let l = opts.dense_layouts;
        WgpuOptions {
            mlp_quad: self.mlp_quad.unwrap_or(opts.mlp_quad),
            mlp_pad: self.mlp_pad.unwrap_or(opts.mlp_pad),
            mlp_warp_tile: self.mlp_wt.unwrap_or(opts.mlp_warp_tile),
            mlp_vec_stage: self.mlp_wv.unwrap_or(opts.mlp_vec_stage),
            mlp_head_skew: self.mlp_hsk.unwrap_or(opts.mlp_head_skew),
            mlp_tile_switch: self.mlp_sw.unwrap_or(opts.mlp_tile_switch),
            dense_layouts: Layouts {
                adjacent_rows: self.dense_av.unwrap_or(l.adjacent_rows),
                adjacent_cols: self.dense_bv.unwrap_or(l.adjacent_cols),
                warp_tiles: self.dense_dw.unwrap_or(l.warp_tiles),
                pad: self.dense_pad.unwrap_or(l.pad),
            },
            subgroups: self.subgroups.unwrap_or(opts.subgroups),
            head_join: self.head_join.unwrap_or(opts.head_join),
            kgroups: self.kgroups.unwrap_or(opts.kgroups),
            kgroup_wide: self.kgroup_wide.unwrap_or(opts.kgroup_wide),
            kgroup_spread: self.kgroup_spread.unwrap_or(opts.kgroup_spread),
            split_min_k: self.split_min_k.map_or(opts.split_min_k, |k| if k == 0 { u32::MAX } else { k }),
            ..opts
        }
    }

    /// Dispatches before the first automatic submit after a download.
    fn first_submit(&self) -> u64 {
        self.first_submit.map_or(FIRST_SUBMIT, u64::from) // within 1..=SLOTS: `knob_values`
    }

    fn from_env() -> Self {
        // (An unreadable value was reported by `check_knobs` when the backend was opened.)
        let env = |k: &str| std::env::var(k).ok();
        let num = |k: &str| knob(&env, k).ok().flatten();
        Self {
            dense_tile: num("ASAC_DENSE_TILE"),
            dense_bk: num("ASAC_DENSE_BK"),
            thin_bk: num("ASAC_THIN_BK"),
            dense_av: num("ASAC_DENSE_AV").map(|v| v != 0),
            dense_bv: num("ASAC_DENSE_BV").map(|v| v != 0),
            dense_dw: num("ASAC_DENSE_DW").map(|v| v != 0),
            dense_pad: num("ASAC_DENSE_PAD").map(|v| v != 0),
            mlp_rows: num("ASAC_MLP_ROWS"),
            mlp_bk: num("ASAC_MLP_BK"),
            mlp_wide_at: num("ASAC_MLP_WIDE_AT"),
            mlp_quad: num("ASAC_MLP_QUAD").map(|v| v != 0),
            mlp_pad: num("ASAC_MLP_PAD").map(|v| v != 0),
            mlp_wt: num("ASAC_MLP_WT").map(|v| v != 0),
            mlp_wv: num("ASAC_MLP_WV").map(|v| v != 0),
            mlp_hsk: num("ASAC_MLP_HSK").map(|v| v != 0),
            mlp_sw: num("ASAC_MLP_SW").map(|v| v != 0),
            no_fused_mlp: num("ASAC_FUSED_MLP") == Some(0),
            no_mlp_merge: num("ASAC_MLP_MERGE") == Some(0),
            no_target_join: num("ASAC_TARGET_JOIN") == Some(0),
            no_loss_soft: num("ASAC_LOSS_SOFT") == Some(0),
            no_forward_sample: num("ASAC_FORWARD_SAMPLE") == Some(0),
            no_tanh_join: num("ASAC_TANH_JOIN") == Some(0),
            no_sample_pair: num("ASAC_SAMPLE_PAIR") == Some(0),
            no_alpha_join: num("ASAC_ALPHA_JOIN") == Some(0),
            no_exp_join: num("ASAC_EXP_JOIN") == Some(0),
            no_gather_join: num("ASAC_GATHER_JOIN") == Some(0),
            head_join: num("ASAC_HEAD_JOIN").map(|v| v != 0),
            first_submit: num("ASAC_FIRST_SUBMIT"),
            subgroups: num("ASAC_SUBGROUPS").map(|v| v != 0),
            split_min_k: num("ASAC_SPLIT_K"),
            kgroups: num("ASAC_KGROUPS").map(KGroups::of_knob),
            kgroup_wide: num("ASAC_KGROUP_WIDE").map(|v| v != 0),
            kgroup_spread: num("ASAC_KGROUP_SPREAD").map(|v| v != 0),
        }
    }
}

/// Timestamp profiling (`ASAC_PROFILE=1` or `=span` and a device with timestamp queries inside
/// passes), read back at each submit (blocking). With `1`, a timestamp after every dispatch,
/// accumulated per kernel label: a timestamp is written when all earlier work has finished, so
/// the time charged to a dispatch is the step from the previous timestamp to its own — its
/// execution plus the barrier and launch gap in front of it; the sum over all dispatches is the
/// GPU span. With `span`, only the submission's first and last timestamps: one entry, the
/// device's span without the per-dispatch stalls.
struct Profiler {
    span: bool,
    queries: ::wgpu::QuerySet,
    resolve: ::wgpu::Buffer,
    readback: ::wgpu::Buffer,
    period_ns: f64,
    /// Labels of the dispatches recorded since the last submit (query i+1 follows dispatch i;
    /// query 0 opens the submission); empty with `span` (query 1 closes the submission).
    labels: Vec<String>,
    stats: HashMap<String, (u64, f64)>,
}

/// Queries per submission when profiling (one opening timestamp + one per dispatch).
const PROFILE_QUERIES: u32 = 4096;

/// Member `m`'s bindings of a `DUAL` dispatch (`dense.wgsl`): `(dY, X, W)` read (X also as the
/// ReLU mask), `(weight gradient, data gradient)` written, and with `job2` the `BESIDE` job's
/// `(A, mask, output)`.
fn dual_bindings<'a>(
    m: usize,
    (dy, x, w): (&'a Raw, &'a Raw, &'a Raw),
    (grads, dx): (&'a Raw, &'a Raw),
    job2: Option<(&'a Raw, &'a Raw, &'a Raw)>,
) -> Vec<(u32, Access, &'a Raw)> {
    let (b, c2, b2) = if m == 0 { (1, 11, 13) } else { (6, 12, 16) };
    let mut v = Vec::with_capacity(9);
    v.extend([
        (b, Access::Read, dy),
        (b + 1, Access::Read, x),
        (b + 2, Access::Read, w),
        (b + 3, Access::ReadWrite, grads),
        (b + 4, Access::Read, x),
        (c2, Access::ReadWrite, dx),
    ]);
    if let Some((a2, mask2, c3)) = job2 {
        v.extend([(b2, Access::Read, a2), (b2 + 1, Access::Read, mask2), (b2 + 2, Access::ReadWrite, c3)]);
    }
    v
}

/// The rows of job `g`'s output tile in a `DUAL` dispatch on `kernel` of `bm`-row tiles
/// ([`Tiling::job_rows`]: more with k groups for a job of one range).
fn job_rows(kernel: DenseKernel, bm: u32, g: &Gemm) -> u32 {
    match kernel {
        DenseKernel::Tiled(t) => t.job_rows(g),
        _ => bm,
    }
}

/// `RANGED` in a `DUAL` dispatch's specialisation: set where any of its jobs is ranged (each
/// job's flag bit 6 then says whether it is; `dense.wgsl` `k_ranges`), replacing the plan's.
fn set_ranged(spec: &mut Vec<(&'static str, SpecValue)>, ranged: bool) {
    spec.retain(|(n, _)| *n != "RANGED");
    spec.push(("RANGED", u32::from(ranged).into()));
}

/// The A/B load orders of a `DUAL` job as its runtime flags (bits 4 and 5, `A_KC = B_KC = 2`).
fn load_orders_as_flags(g: &mut Gemm) {
    if g.a_sk == 1 || g.a_sm != 1 {
        g.flags |= 16;
    }
    if g.b_sk == 1 || g.b_sn != 1 {
        g.flags |= 32;
    }
}

/// Tiling `t` with the staged depth knob `knob` (`ASAC_DENSE_BK`, `ASAC_THIN_BK`) asks for (`bk`),
/// where the kernel can run that on a device of `limits`; else `t` as it is, and a note saying why.
fn with_depth(t: Tiling, (knob, bk): (&str, Option<u32>), limits: &::wgpu::Limits) -> (Tiling, Option<String>) {
    let Some(bk) = bk.filter(|&bk| bk != t.bk) else { return (t, None) };
    let deep = Tiling { bk, ..t };
    let Err(e) = deep.check(limits) else { return (deep, None) };
    let (bytes, has) = (deep.workgroup_bytes(), limits.max_compute_workgroup_storage_size);
    let why =
        if bytes > has { format!("{bytes} bytes of workgroup memory, the device has {has}") } else { e.to_string() };
    let (bm, bn, own) = (t.bm, t.bn, t.bk);
    (t, Some(format!("{knob}={bk} does not fit the {bm}×{bn} tiling ({why}): it keeps its own depth, {own}")))
}

/// A scratch buffer's length for `len` elements: the next power of two, capped at `max` (the
/// device's largest buffer, in elements) but never below `len` itself.
fn scratch_len(len: usize, max: usize) -> usize {
    len.checked_next_power_of_two().unwrap_or(len).min(max).max(len)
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
fn words(w: &[u32]) -> &[u8] {
    bytemuck::cast_slice(w)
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
    pub fn open(gpu: &crate::gpu::GpuOptions, opts: WgpuOptions) -> Result<Self, crate::gpu::GpuError> {
        check_knobs(|k| std::env::var(k).ok()).map_err(crate::gpu::GpuError::Invalid)?;
        Ok(Self::new(Arc::new(GpuContext::new(gpu)?), opts))
    }

    /// A backend on the shared test context, or `None` (after printing "SKIP: no wgpu adapter")
    /// when there is no adapter.
    pub fn for_tests(opts: WgpuOptions) -> Option<Self> {
        test_context().map(|c| Self::build(Ctx::Static(c), opts))
    }

    fn build(ctx: Ctx, opts: WgpuOptions) -> Self {
        assert!(opts.reduce_wg.is_power_of_two(), "reduce_wg must be a power of two");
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
        let ts = ::wgpu::Features::TIMESTAMP_QUERY | ::wgpu::Features::TIMESTAMP_QUERY_INSIDE_PASSES;
        // (An invalid ASAC_PROFILE is reported when the context is opened.)
        let mode = crate::gpu::context::profile_mode().ok().flatten();
        let prof = mode.filter(|_| ctx.device.features().contains(ts)).map(|mode| {
            let bytes = PROFILE_QUERIES as u64 * 8;
            RefCell::new(Profiler {
                span: mode == crate::gpu::context::ProfileMode::Span,
                queries: ctx.device.create_query_set(&::wgpu::QuerySetDescriptor {
                    label: Some("profile"),
                    ty: ::wgpu::QueryType::Timestamp,
                    count: PROFILE_QUERIES,
                }),
                resolve: ctx.device.create_buffer(&::wgpu::BufferDescriptor {
                    label: Some("profile resolve"),
                    size: bytes,
                    usage: ::wgpu::BufferUsages::QUERY_RESOLVE | ::wgpu::BufferUsages::COPY_SRC,
                    mapped_at_creation: false,
                }),
                readback: ctx.readback_buffer("profile readback", bytes),
                period_ns: ctx.queue.get_timestamp_period() as f64,
                labels: vec![],
                stats: HashMap::new(),
            })
        });
        let tune = Tune::from_env();
        let opts = tune.apply(opts);
        // The device's subgroup size where `subgroups` is on and the reduction's workgroup holds
        // at least one whole subgroup.
        let reduce_sg = ctx.subgroup_size().filter(|&s| opts.subgroups && s >= 2 && s <= opts.reduce_wg).unwrap_or(0);
        Self {
            prof,
            reduce_sg,
            ctx,
            opts,
            arena,
            rec: RefCell::new(Recorder::default()),
            bound: RefCell::new(HashMap::new()),
            dropped: Arc::new(Mutex::new(Vec::new())),
            next_id: Cell::new(1),
            total_dispatches: Cell::new(0),
            tune,
            tuned_by: tune_summary(|k| std::env::var(k).ok()),
            scratch: RefCell::new(Vec::new()),
            dummies: RefCell::new(Vec::new()),
            pending: RefCell::new(None),
            held_target: RefCell::new(None),
            held_op: RefCell::new(None),
            submit_at: Cell::new(tune.first_submit()),
            submits: Cell::new(0),
            knob_notes: RefCell::new(Vec::new()),
            made: Cell::new((0, 0)),
            readback: RefCell::new(None),
            submit_us: Cell::new([0.0; 2]),
        }
    }

    pub fn context(&self) -> &GpuContext {
        &self.ctx
    }

    /// The options as given, less what the `=0` tuning knobs turned off.
    pub fn options(&self) -> WgpuOptions {
        self.opts
    }

    /// Count `buffers` buffers and `binds` bind groups made ([`Self::objects_made`]).
    fn count_made(&self, buffers: u64, binds: u64) {
        let (b, g) = self.made.get();
        self.made.set((b + buffers, g + binds));
    }

    fn raw(&self, len: usize, label: &str) -> (Raw, DropGuard) {
        self.count_made(1, 0);
        let id = self.next_id.get();
        self.next_id.set(id + 1);
        let buffer =
            self.ctx.storage_buffer(label, len as u64 * 4).unwrap_or_else(|e| gpu_fail("allocating a buffer", e));
        (Raw { buffer, len, id }, DropGuard { id, dropped: self.dropped.clone() })
    }

    fn new_buf(&self, len: usize) -> GpuBuf {
        let (raw, _guard) = self.raw(len, "f32 buffer");
        GpuBuf { raw, _guard }
    }

    /// The elements of the largest buffer this device can also bind whole as storage, and the
    /// limit that sets it.
    fn max_buffer(&self) -> (usize, &'static str) {
        let l = &self.ctx.limits;
        let binding = l.max_storage_buffer_binding_size;
        let (bytes, which) = if binding < l.max_buffer_size {
            (binding, "max_storage_buffer_binding_size")
        } else {
            (l.max_buffer_size, "max_buffer_size")
        };
        ((bytes / 4) as usize, which)
    }

    /// Scratch buffer `i` with at least `len` elements (reallocated when too small), grown to a
    /// power of two but never past the device's largest buffer: a scratch the size of a tape
    /// that fits must fit too, where that limit is not itself a power of two.
    fn scratch(&self, i: usize, len: usize) -> Raw {
        let mut s = self.scratch.borrow_mut();
        while s.len() <= i {
            s.push(self.new_buf(0));
        }
        if s[i].raw.len < len {
            s[i] = self.new_buf(scratch_len(len, self.max_buffer().0));
        }
        s[i].raw.clone()
    }

    /// Record the held-back work, if any — a single dispatch (`held.rs`; what is held after it
    /// was recorded after it), the fused forwards (`mlp.rs`), then the averaged target's
    /// combine (`target.rs`) that reads them — before any other op and every submit. All are
    /// taken out first, so their own dispatches find nothing held back.
    fn flush_held(&self) {
        let op = self.held_op.borrow_mut().take();
        let group = self.pending.borrow_mut().take();
        let combine = self.held_target.borrow_mut().take();
        if let Some(h) = op {
            self.record_held(&h);
        }
        if let Some(g) = group {
            self.record_group(g);
        }
        if let Some(t) = combine {
            self.record_combine(&t);
        }
    }

    /// Submit what is recorded and read `src` back (blocking: the GPU has drained after it).
    fn read_back(&self, src: &Raw) -> Vec<u8> {
        let size = src.len as u64 * 4;
        if size == 0 {
            self.submit();
            return Vec::new();
        }
        // One readback buffer, kept and grown to a power of two, and the copy into it at the end
        // of the submission of the work before it: a download (every vector step's actions)
        // makes no buffer and costs one submit, not two.
        let mut rb = self.readback.borrow_mut();
        if rb.as_ref().is_none_or(|b| b.size() < size) {
            *rb = Some(self.ctx.readback_buffer("readback", size.next_power_of_two()));
            self.count_made(1, 0);
        }
        let staging = rb.as_ref().unwrap();
        self.submit_then_copy(Some((&src.buffer, staging, size)));
        let bytes = self.ctx.read_mapped(staging, size).unwrap_or_else(|e| gpu_fail("download", e));
        self.submit_at.set(self.tune.first_submit());
        bytes
    }

    fn encoder(&self) -> ::wgpu::CommandEncoder {
        self.ctx.device.create_command_encoder(&::wgpu::CommandEncoderDescriptor { label: Some("wgpu backend") })
    }

    /// Submissions recorded since the backend was built (automatic ones, flushes, reads).
    pub fn submit_count(&self) -> u64 {
        self.submits.get()
    }

    /// Submit what is recorded (no wait).
    fn submit(&self) {
        self.submit_then_copy(None);
    }

    /// Submit what is recorded (no wait), with `copy` = (source, destination, bytes) after it in
    /// the same submission (recorded even when nothing else is).
    fn submit_then_copy(&self, copy: Option<(&::wgpu::Buffer, &::wgpu::Buffer, u64)>) {
        self.flush_held();
        let mut rec = self.rec.borrow_mut();
        let recorded = rec.dispatches as usize;
        if let (Some(prof), Some(pass)) = (&self.prof, rec.pass.as_mut())
            && prof.borrow().span
        {
            pass.write_timestamp(&prof.borrow().queries, 1);
        }
        let t0 = Instant::now(); // ending the pass and finishing: wgpu encodes the commands here
        drop(rec.pass.take());
        let mut profiled = 0;
        if let (Some(prof), Some(enc)) = (&self.prof, rec.encoder.as_mut()) {
            let p = prof.borrow();
            profiled = if p.span { recorded } else { p.labels.len() };
            if profiled > 0 {
                let n = if p.span { 2 } else { profiled as u32 + 1 };
                enc.resolve_query_set(&p.queries, 0..n, &p.resolve, 0);
                enc.copy_buffer_to_buffer(&p.resolve, 0, &p.readback, 0, n as u64 * 8);
            }
        }
        if let Some((src, dst, bytes)) = copy {
            let enc = rec.encoder.get_or_insert_with(|| self.encoder());
            enc.copy_buffer_to_buffer(src, 0, dst, 0, bytes);
        }
        if let Some(enc) = rec.encoder.take() {
            if !rec.staged.is_empty() {
                self.ctx.queue.write_buffer(&self.arena, 0, &rec.staged);
            }
            let cb = self.ctx.scoped("finishing the command buffer", || enc.finish());
            let cb = cb.unwrap_or_else(|e| gpu_fail("recorded work", e));
            let t2 = Instant::now();
            self.ctx.scoped("submitting", || self.ctx.queue.submit([cb])).unwrap_or_else(|e| gpu_fail("submit", e));
            let [f, q] = self.submit_us.get();
            let us = |d: std::time::Duration| d.as_secs_f64() * 1e6;
            self.submit_us.set([f + us(t2 - t0), q + us(t2.elapsed())]);
            self.submits.set(self.submits.get() + 1);
            rec.staged.clear();
            rec.dispatches = 0;
        }
        drop(rec);
        if profiled > 0 {
            self.collect_profile(profiled);
        }
        self.purge();
    }

    /// Read the timestamps of the last submission back (blocking) into the per-label sums.
    fn collect_profile(&self, n: usize) {
        let Some(prof) = &self.prof else { return };
        let mut p = prof.borrow_mut();
        let (tx, rx) = std::sync::mpsc::channel();
        p.readback.map_async(::wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        self.ctx.wait(None).unwrap_or_else(|e| gpu_fail("profile readback", e));
        if rx.recv().map(|r| r.is_ok()).unwrap_or(false) {
            let queries = if p.span { 2 } else { n as u64 + 1 };
            let ticks: Vec<u64> = {
                let view = p.readback.get_mapped_range(..queries * 8).unwrap_or_else(|e| gpu_fail("profile map", e));
                bytemuck::pod_collect_to_vec(&view)
            };
            p.readback.unmap();
            let labels = std::mem::take(&mut p.labels);
            let period = p.period_ns;
            if p.span {
                let e =
                    p.stats.entry("device span of the submissions (first to last dispatch)".into()).or_insert((0, 0.0));
                e.0 += n as u64;
                e.1 += ticks[1].saturating_sub(ticks[0]) as f64 * period / 1e3;
                return;
            }
            for (i, label) in labels.into_iter().enumerate() {
                let dt = ticks[i + 1].saturating_sub(ticks[i]) as f64 * period / 1e3;
                let e = p.stats.entry(label).or_insert((0, 0.0));
                e.0 += 1;
                e.1 += dt;
            }
        } else {
            p.labels.clear();
        }
    }

    /// Forget bind groups that reference dropped buffers.
    fn purge(&self) {
        let dead: Vec<u64> = std::mem::take(&mut *self.dropped.lock().unwrap_or_else(|p| p.into_inner()));
        if dead.is_empty() {
            return;
        }
        let dead: std::collections::HashSet<u64> = dead.into_iter().collect();
        self.bound.borrow_mut().retain(|_, b| !b.bufs.iter().any(|(_, _, id)| dead.contains(id)));
    }

    /// Build (or fetch from the pipeline cache) the pipeline of a dispatch and its bind group.
    fn bind(
        &self,
        shader: &'static str,
        entry: &'static str,
        spec: &[(&str, SpecValue)],
        bufs: &[(u32, Access, &Raw)],
    ) -> Bound {
        self.count_made(0, 1);
        let mut sig: Vec<(u32, Access)> = vec![(0, Access::UniformDynamic)];
        sig.extend(bufs.iter().map(|&(b, a, _)| (b, a)));
        sig.sort();
        let pipeline = self
            .ctx
            .pipelines
            .get_explicit(&self.ctx, shader, entry, spec, &sig)
            .unwrap_or_else(|e| gpu_fail(&format!("pipeline {shader}:{entry}"), e));
        let mut entries = vec![::wgpu::BindGroupEntry {
            binding: 0,
            resource: ::wgpu::BindingResource::Buffer(::wgpu::BufferBinding {
                buffer: &self.arena,
                offset: 0,
                size: std::num::NonZeroU64::new(SLOT),
            }),
        }];
        entries.extend(
            bufs.iter().map(|&(b, _, r)| ::wgpu::BindGroupEntry { binding: b, resource: r.buffer.as_entire_binding() }),
        );
        let bind = self
            .ctx
            .scoped(&format!("bind group for {shader}:{entry}"), || {
                self.ctx.device.create_bind_group(&::wgpu::BindGroupDescriptor {
                    label: Some(entry),
                    layout: &pipeline.layout,
                    entries: &entries,
                })
            })
            .unwrap_or_else(|e| gpu_fail("bind group", e));
        Bound {
            shader,
            entry,
            spec: spec.iter().map(|(n, v)| (n.to_string(), v.key())).collect(),
            bufs: bufs.iter().map(|&(b, a, r)| (b, a, r.id)).collect(),
            pipeline,
            bind,
        }
    }

    /// Record one dispatch of `shader:entry` (specialised by `spec`) with `params` in its uniform
    /// slot (binding 0) and `bufs` at their bindings, after the held-back work.
    fn dispatch(
        &self,
        shader: &'static str,
        entry: &'static str,
        spec: &[(&str, SpecValue)],
        params: &[u8],
        bufs: &[(u32, Access, &Raw)],
        groups: (u32, u32, u32),
    ) {
        self.flush_held();
        if groups.0 == 0 || groups.1 == 0 || groups.2 == 0 {
            return;
        }
        assert!(params.len() as u64 <= SLOT, "params of {entry} exceed a uniform slot");
        let key = Bound::hash(shader, entry, spec, bufs);
        let hit = self
            .bound
            .borrow()
            .get(&key)
            .filter(|b| b.matches(shader, entry, spec, bufs))
            .map(|b| (b.pipeline.clone(), b.bind.clone()));
        let (pipeline, bind) = match hit {
            Some(pb) => pb,
            None => {
                let bound = self.bind(shader, entry, spec, bufs);
                let pb = (bound.pipeline.clone(), bound.bind.clone());
                self.bound.borrow_mut().insert(key, bound);
                pb
            }
        };
        let full = match &self.prof {
            Some(p) => !p.borrow().span && p.borrow().labels.len() + 1 >= PROFILE_QUERIES as usize,
            None => false,
        };
        if self.rec.borrow().dispatches >= self.submit_at.get() || full {
            self.submit();
            self.submit_at.set((2 * self.submit_at.get()).min(SLOTS));
        }
        let mut rec = self.rec.borrow_mut();
        let offset = rec.dispatches * SLOT;
        rec.staged.resize(offset as usize, 0);
        rec.staged.extend_from_slice(params);
        rec.staged.resize((offset + SLOT) as usize, 0);
        rec.dispatches += 1;
        self.total_dispatches.set(self.total_dispatches.get() + 1);
        if rec.encoder.is_none() {
            rec.encoder = Some(self.encoder());
        }
        if rec.pass.is_none() {
            let pass = rec
                .encoder
                .as_mut()
                .unwrap()
                .begin_compute_pass(&::wgpu::ComputePassDescriptor { label: Some("ops"), timestamp_writes: None })
                .forget_lifetime();
            rec.pass = Some(pass);
        }
        let first = rec.dispatches == 1; // the first since the last submit
        let pass = rec.pass.as_mut().unwrap();
        pass.set_pipeline(&pipeline.pipeline);
        pass.set_bind_group(0, &bind, &[offset as u32]);
        if let Some(prof) = &self.prof {
            let mut p = prof.borrow_mut();
            if first {
                pass.write_timestamp(&p.queries, 0);
            }
            pass.dispatch_workgroups(groups.0, groups.1, groups.2);
            if p.span {
                return;
            }
            let i = p.labels.len() as u32 + 1;
            pass.write_timestamp(&p.queries, i);
            let spec: Vec<String> = spec
                .iter()
                .filter(|(n, _)| ["R", "BM", "PAIR", "SUM", "ACT"].contains(n))
                .map(|(n, v)| format!("{n}={:?}", v.key().1))
                .collect();
            p.labels.push(format!("{entry}[{}] {}x{}x{}", spec.join(","), groups.0, groups.1, groups.2));
            return;
        }
        pass.dispatch_workgroups(groups.0, groups.1, groups.2);
    }

    /// Say once, on stderr, that a tuning knob could not be followed for some dispatch (the
    /// automatic choice ran there instead), so that an A/B of it cannot silently measure the
    /// default twice. `check_knobs` refused the values no dispatch could take; these are the
    /// ones that only some shapes or devices cannot.
    fn knob_note(&self, note: String) {
        let mut said = self.knob_notes.borrow_mut();
        if !said.contains(&note) {
            eprintln!("note: {note}");
            said.push(note);
        }
    }

    /// Buffers (storage, and the readback buffer) and bind groups (each with its cached
    /// pipeline) this backend has made.
    /// A steady-state gradient step makes none: every dispatch finds its bind group in the
    /// cache, and scratch is kept (`learner_gpu::a_steady_step_makes_no_device_objects`), so the
    /// host's recording stays the cost of recording alone.
    pub fn objects_made(&self) -> (u64, u64) {
        self.made.get()
    }

    /// A 1-D grid of `ceil(n / wg)` workgroups (2-D past the per-dimension limit).
    fn grid(&self, n: usize, wg: u32) -> (u32, u32, u32) {
        if n == 0 {
            return (0, 0, 0);
        }
        let groups = u32_of(n.div_ceil(wg as usize), "workgroups");
        crate::gpu::grid_1d(groups, self.ctx.limits.max_compute_workgroups_per_dimension)
    }

    /// The automatic tiling of a dispatch whose grid has `workgroups(t)` workgroups at tiling
    /// `t` ([`auto_tiling`]), or the one `ASAC_DENSE_TILE` forces; with the `ASAC_DENSE_BK`
    /// depth, if set and the tiling can take it on this device (else its own, with a note).
    fn auto_tile(&self, workgroups: impl Fn(&Tiling) -> u32) -> Tiling {
        let forced = self.tune.dense_tile.and_then(|b| AUTO_TILES.iter().find(|t| t.bm == b));
        let t = forced.copied().unwrap_or_else(|| auto_tiling(workgroups));
        let (t, note) = with_depth(t, ("ASAC_DENSE_BK", self.tune.dense_bk), &self.ctx.limits);
        if let Some(n) = note {
            self.knob_note(n);
        }
        t
    }

    /// [`THIN_TILE`], with the `ASAC_THIN_BK` depth if set and the device can take it (else its
    /// own, with a note). The depth never changes a value: k is still summed in index order.
    fn thin_tile(&self) -> Tiling {
        let (t, note) = with_depth(THIN_TILE, ("ASAC_THIN_BK", self.tune.thin_bk), &self.ctx.limits);
        if let Some(n) = note {
            self.knob_note(n);
        }
        t
    }

    /// The dense kernel of a product with `members` grid layers (2 for a paired dispatch).
    /// `Auto`: naive when either output dimension is below 16; else [`auto_tiling`] of the grid
    /// (the largest of [`AUTO_TILES`] that still fills a large GPU). Every tiling sums k in index
    /// order, so the choice never changes a result. `ASAC_DENSE_TILE=64|32|16` forces one (for
    /// tuning on a device).
    /// A ranged product ([`WgpuOptions::kgroups`]) runs in the k-group form of its tiling where
    /// there is one ([`WgpuBackend::grouped`]).
    fn dense_kernel(&self, g: &Gemm, members: u32) -> DenseKernel {
        match self.plain_kernel(g, members) {
            DenseKernel::Tiled(t) => DenseKernel::Tiled(self.grouped(t, &[g], false)),
            k => k,
        }
    }

    /// [`WgpuBackend::dense_kernel`] before the k-group form.
    fn plain_kernel(&self, g: &Gemm, members: u32) -> DenseKernel {
        match self.opts.dense {
            DenseChoice::Naive => DenseKernel::Naive,
            DenseChoice::Tiled(t) => DenseKernel::Tiled(t),
            DenseChoice::Auto => {
                if crate::gpu::dense::is_thin(g.m, g.n) {
                    return if g.k < THIN_MIN_K { DenseKernel::Naive } else { DenseKernel::Tiled(self.thin_tile()) };
                }
                DenseKernel::Tiled(self.auto_tile(|t| g.m.div_ceil(t.bm) * g.n.div_ceil(t.bn) * members))
            }
        }
    }

    /// A backward product `g` in the order the options give it: ranged where
    /// [`WgpuOptions::kgroups`] says ([`KGroups::ranges`], [`Gemm::ranged`]), else k order.
    fn order(&self, g: Gemm) -> Gemm {
        if self.opts.kgroups.ranges(&g) { g.ranged() } else { g }
    }

    /// Tiling `t` of the ranged products `gs` (the jobs of one dispatch) in its k-group form,
    /// one group of invocations per range, where every one of them sums [`KR`] ranges — or, in a
    /// `DUAL` dispatch (`dual`) with [`WgpuOptions::kgroup_spread`], one at least does and the
    /// others sum one, their groups each a row tile of their own ([`Tiling::job_rows`]; a lone
    /// one-range job would leave all groups but one idle) —, `t` has a k-group form — the smallest
    /// automatic tiling ([`KGROUP_TILE`]), the thin one ([`THIN_KGROUP_TILE`]), with
    /// [`WgpuOptions::kgroup_wide`] the two middle ones ([`KGROUP_WIDE_TILES`]) — and the device
    /// can run it; else `t`. (64 × 64 has none: eight groups' staged tiles would not fit.)
    fn grouped(&self, t: Tiling, gs: &[&Gemm], dual: bool) -> Tiling {
        let ranged = |g: &&Gemm| crate::gpu::dense::k_range_count(g.k, g.is_ranged()) == KR;
        let spread = dual && self.opts.kgroup_spread;
        if !(gs.iter().all(ranged) || spread && gs.iter().any(ranged)) {
            return t; // (no allocation or device check on the recording path of a plain product)
        }
        let form = match AUTO_TILES.iter().position(|&a| a == t) {
            Some(3) => KGROUP_TILE,
            Some(i @ (1 | 2)) if self.opts.kgroup_wide => KGROUP_WIDE_TILES[2 - i],
            _ if t == THIN_TILE => THIN_KGROUP_TILE,
            _ => return t,
        };
        if form.check(&self.ctx.limits).is_ok() { form } else { t }
    }

    /// Record a dense product: `a`, `b` read; `bias`/`mask` read when the flags use them; `c`
    /// written.
    #[allow(clippy::too_many_arguments)]
    fn gemm(&self, g: Gemm, act: Activation, a: &Raw, b: &Raw, bias: Option<&Raw>, mask: Option<&Raw>, c: &Raw) {
        let len = |r: Option<&Raw>| r.map_or(0, |r| r.len as u64);
        crate::gpu::dense::check_extents(&g, a.len as u64, b.len as u64, c.len as u64, len(bias), len(mask))
            .unwrap_or_else(|e| panic!("wgpu backend: {e}"));
        if g.m == 0 || g.n == 0 {
            return;
        }
        let plan = self.dense_plan(self.dense_kernel(&g, 1), act, &g);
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

    /// Whether a weight gradient `g` (k = the batch) is split into k ranges, and how
    /// ([`auto_split`] from [`WgpuOptions::split_min_k`], with `fuse`). Only the weight
    /// gradients: every other product's k is a layer width, and the fused MLP forwards must stay
    /// bitwise the chain of layer products.
    /// `None` (no allocation) unless the split is on; a grid too wide for the device (outputs
    /// beyond 64 × its workgroups per dimension) stays one dispatch.
    fn split_of(&self, g: &Gemm) -> Option<SplitPlan> {
        if !self.opts.fuse || self.opts.dense != DenseChoice::Auto {
            return None;
        }
        let (t, ranges) = auto_split(g.m, g.n, g.k, self.opts.split_min_k)?;
        SplitPlan::new(&self.ctx.limits, t, ranges, self.opts.dense_layouts, Activation::Identity, g).ok()
    }

    /// Record the k-split product `sp` of `g` for one or two members (`ops[m]` = A, B, bias,
    /// mask, C; the unused bias / mask as A), after checking each member's extents: the ranges'
    /// sums into the member's scratch buffer ([`SPLIT_SCRATCH`] + m), then their sum with the
    /// epilogue into C.
    fn gemm_split(&self, sp: SplitPlan, g: &Gemm, ops: &[[&Raw; 5]]) {
        for (m, &[a, b, bias, mask, c]) in ops.iter().enumerate() {
            let len = |r: &Raw, used: bool| if used { r.len as u64 } else { 0 };
            crate::gpu::dense::check_extents(
                g,
                a.len as u64,
                b.len as u64,
                c.len as u64,
                len(bias, g.has_bias()),
                len(mask, g.has_mask()),
            )
            .unwrap_or_else(|e| panic!("wgpu backend (k-split member {m}): {e}"));
        }
        let pair = ops.len() == 2;
        let scratch: Vec<Raw> = (0..ops.len()).map(|m| self.scratch(SPLIT_SCRATCH + m, sp.scratch as usize)).collect();
        let mut spec = sp.partial.spec.clone();
        let mut sum_spec = sp.sum.spec.clone();
        if pair {
            spec.push(("PAIR", 1u32.into()));
            sum_spec.push(("PAIR", 1u32.into()));
        }
        let members = ops.len() as u32;
        let mut bufs = Vec::with_capacity(10);
        let mut sum_bufs = Vec::with_capacity(8);
        for (m, &[a, b, bias, mask, c]) in ops.iter().enumerate() {
            let at = 5 * m as u32;
            let sc = &scratch[m];
            bufs.extend([
                (at + 1, Access::Read, a),
                (at + 2, Access::Read, b),
                (at + 3, Access::Read, bias),
                (at + 4, Access::ReadWrite, sc),
                (at + 5, Access::Read, mask),
            ]);
            // (dense_ksum reads no B; an unused bias or mask stays bound to A, read-only.)
            sum_bufs.extend([
                (at + 1, Access::Read, sc),
                (at + 3, Access::Read, bias),
                (at + 4, Access::ReadWrite, c),
                (at + 5, Access::Read, mask),
            ]);
        }
        let passes = [(&sp.partial, &spec, &sp.partial_gemm, &bufs), (&sp.sum, &sum_spec, &sp.sum_gemm, &sum_bufs)];
        for (plan, spec, g, bufs) in passes {
            let (gx, gy, _) = plan.groups;
            self.dispatch("dense.wgsl", plan.entry, spec, bytemuck::bytes_of(g), bufs, (gx, gy, members));
        }
    }

    /// Whether the paired kernels (dense `PAIR`, 10 storage bindings) are recorded.
    fn pairs(&self) -> bool {
        self.opts.fuse && self.ctx.limits.max_storage_buffers_per_shader_stage >= 10
    }

    /// Record a paired dense product (`dense.wgsl` with `PAIR`): member m reads `a[m]`, `b[m]`,
    /// `bias[m]`, `mask[m]` and writes `c[m]`, one dispatch for both. With `sum`, the naive
    /// kernel stores `product₀ + product₁` into `c[0]` (`c[1]` unused).
    #[allow(clippy::too_many_arguments)]
    fn gemm_pair(
        &self,
        g: Gemm,
        act: Activation,
        a: [&Raw; 2],
        b: [&Raw; 2],
        bias: Option<[&Raw; 2]>,
        mask: Option<[&Raw; 2]>,
        c: [&Raw; 2],
        sum: bool,
    ) {
        for m in 0..2 {
            let cl = if sum && m == 1 { u64::MAX } else { c[m].len as u64 };
            crate::gpu::dense::check_extents(
                &g,
                a[m].len as u64,
                b[m].len as u64,
                cl,
                bias.map_or(0, |x| x[m].len as u64),
                mask.map_or(0, |x| x[m].len as u64),
            )
            .unwrap_or_else(|e| panic!("wgpu backend (pair member {m}): {e}"));
        }
        if sum {
            // (Bit 6, the ranged order, is no epilogue.)
            assert!(g.flags & !64 == 0 && g.alpha == 1.0, "summed pair products take no epilogue");
        }
        if g.m == 0 || g.n == 0 {
            return;
        }
        // The summed pair (the action gradient, thin) runs on the thin tiling (or its k-group
        // form) when it would, else naive: the tiled kernel sums members only with one output
        // per invocation.
        let kernel = match (sum, self.dense_kernel(&g, 2)) {
            (true, DenseKernel::Tiled(t)) if t.tm == 1 && t.tn == 1 => DenseKernel::Tiled(t),
            (true, _) => DenseKernel::Naive,
            (false, k) => k,
        };
        let plan = self.dense_plan(kernel, act, &g);
        let mut spec = plan.spec.clone();
        spec.push(("PAIR", 1u32.into()));
        if sum {
            spec.push(("SUM", 1u32.into()));
        }
        let dummy = self.dummy(0);
        let c1 = if sum { &dummy } else { c[1] };
        self.dispatch(
            "dense.wgsl",
            plan.entry,
            &spec,
            bytemuck::bytes_of(&g),
            &[
                (1, Access::Read, a[0]),
                (2, Access::Read, b[0]),
                (3, Access::Read, bias.map_or(a[0], |x| x[0])),
                (4, Access::ReadWrite, c[0]),
                (5, Access::Read, mask.map_or(a[0], |x| x[0])),
                (6, Access::Read, a[1]),
                (7, Access::Read, b[1]),
                (8, Access::Read, bias.map_or(a[1], |x| x[1])),
                (9, Access::ReadWrite, c1),
                (10, Access::Read, mask.map_or(a[1], |x| x[1])),
            ],
            (plan.groups.0, plan.groups.1, if sum { 1 } else { 2 }),
        );
    }

    /// Record a layer's weight and data gradient as ONE dispatch (`dense.wgsl` `DUAL`) for
    /// `members` = 1 or 2 networks (`layers[m]` each; two different layers — π's and V's heads —
    /// take `TWO`): job 0 `grads[m] (+)= dYᵀ·X` with the bias as a ones column, job 1
    /// `dx[m] = (dY·W) ⊙ [x > 0]`; with `beside`, a third job (`BESIDE`, same layers only), the
    /// job-1 product of a second batch: `dx2[m] = (dY2·W) ⊙ [x2 > 0]`. Returns `false`
    /// (recording nothing) where the jobs would want different kernels or the grid would be too
    /// wide; the caller then records them separately.
    #[allow(clippy::too_many_arguments)]
    fn backward_dual(
        &self,
        layers: &[Layer],
        params: &[&Raw],
        x: &[&Raw],
        dy: &[&Raw],
        rows: usize,
        grads: &[&Raw],
        dx: &[&Raw],
        beside: Option<Beside>,
    ) -> bool {
        let members = params.len();
        let two = members == 2 && layers[0] != layers[1];
        assert!(!(two && beside.is_some()), "backward_dual: BESIDE needs the same layer for both members");
        let per_member = if beside.is_some() { 9 } else { 6 };
        let need = per_member * members as u32 + 1;
        if !self.opts.fuse || self.ctx.limits.max_storage_buffers_per_shader_stage < need {
            return false;
        }
        let r = u32_of(rows, "rows");
        // (weight-gradient job, data-gradient job) of each member.
        let mut jobs: Vec<(Gemm, Gemm)> = layers[..members]
            .iter()
            .map(|layer| {
                let (ni, no) = (u32_of(layer.in_dim, "in"), u32_of(layer.out_dim, "out"));
                let off = u32_of(layer.offset, "offset");
                let g0 = Gemm::weight_grad(r, ni, no)
                    .offsets(0, 0, off)
                    .ones_column(u32_of(layer.bias_offset(), "bias offset"));
                (self.order(g0), self.order(Gemm::data_grad(r, ni, no).offsets(0, off, 0).relu_mask(0)))
            })
            .collect();
        for (m, (g0, g1)) in jobs.iter().enumerate() {
            crate::gpu::dense::check_extents(g0, dy[m].len as u64, x[m].len as u64, grads[m].len as u64, 0, 0)
                .and_then(|_| {
                    crate::gpu::dense::check_extents(
                        g1,
                        dy[m].len as u64,
                        params[m].len as u64,
                        dx[m].len as u64,
                        0,
                        x[m].len as u64,
                    )
                })
                .unwrap_or_else(|e| panic!("wgpu backend (backward member {m}): {e}"));
            if let Some(bs) = &beside {
                crate::gpu::dense::check_extents(
                    g1,
                    bs.dy[m].len as u64,
                    params[m].len as u64,
                    bs.dx[m].len as u64,
                    0,
                    bs.x[m].len as u64,
                )
                .unwrap_or_else(|e| panic!("wgpu backend (backward beside, member {m}): {e}"));
            }
        }
        if rows == 0 {
            return true;
        }
        let jobs1 = if beside.is_some() { 2 } else { 1 }; // data-gradient jobs
        // One kernel for every job (both members'); the load orders become runtime flags.
        if jobs.iter().any(|(g0, _)| self.split_of(g0).is_some()) {
            return false; // a k-split weight gradient is two dispatches of its own
        }
        let Some((bm, bn, kernel)) = self.dual_kernel(&jobs[0].0, &jobs[0].1, members as u32, jobs1) else {
            return false;
        };
        if two && self.dual_kernel(&jobs[1].0, &jobs[1].1, members as u32, jobs1) != Some((bm, bn, kernel)) {
            return false;
        }
        for (g0, g1) in jobs.iter_mut() {
            load_orders_as_flags(g0);
            load_orders_as_flags(g1);
        }
        // Per member: (tiles of job 0, tiles per row of job 0, tiles per row of job 1, tiles of
        // jobs 0 and 1), and the grid width over both members.
        let split = |(g0, g1): &(Gemm, Gemm)| {
            let (gx0, gx1) = (g0.n.div_ceil(bn), g1.n.div_ceil(bn));
            let t0 = gx0 * g0.m.div_ceil(job_rows(kernel, bm, g0));
            [t0, gx0, gx1, t0 + gx1 * g1.m.div_ceil(job_rows(kernel, bm, g1))]
        };
        let splits: Vec<[u32; 4]> = jobs.iter().map(split).collect();
        let width = splits.iter().map(|s| s[0] + jobs1 * (s[3] - s[0])).max().unwrap();
        if width > self.ctx.limits.max_compute_workgroups_per_dimension {
            return false;
        }
        let on = [("PAIR", members == 2), ("BESIDE", beside.is_some()), ("TWO", two)];
        let ranged = jobs.iter().any(|(g0, g1)| g0.is_ranged() || g1.is_ranged());
        let (entry, spec) = self.dual_spec(kernel, &jobs[0].0, ranged, &on);
        // DualParams: j0, j1, split, j2 (BESIDE: job 1's product on other buffers), then
        // member 1's j0, j1, split (TWO).
        let mut uni: Vec<u8> = Vec::with_capacity(256);
        uni.extend_from_slice(bytemuck::bytes_of(&jobs[0].0));
        uni.extend_from_slice(bytemuck::bytes_of(&jobs[0].1));
        uni.extend_from_slice(words(&splits[0]));
        uni.extend_from_slice(bytemuck::bytes_of(&jobs[0].1));
        if two {
            uni.extend_from_slice(bytemuck::bytes_of(&jobs[1].0));
            uni.extend_from_slice(bytemuck::bytes_of(&jobs[1].1));
            uni.extend_from_slice(words(&splits[1]));
        }
        let mut bufs = Vec::with_capacity(9 * members);
        for m in 0..members {
            let job2 = beside.as_ref().map(|bs| (bs.dy[m], bs.x[m], bs.dx[m]));
            bufs.extend(dual_bindings(m, (dy[m], x[m], params[m]), (grads[m], dx[m]), job2));
        }
        if let Some(bs) = beside.as_ref().filter(|_| members == 2) {
            // The twin critics' backward (HEAD never meets TWO: the same layer for both members).
            let two_ids = |r: &[&Raw]| [r[0].id, r[1].id];
            // The join's read and write lists only where a head is held (a step's other BESIDE
            // backwards would build them for nothing).
            if self.holds_head() {
                let hidden = HiddenBackward {
                    layer: layers[0],
                    rows,
                    tile: (bm, bn),
                    kernel,
                    entry,
                    spec: &spec,
                    uni: &uni,
                    bufs: &bufs,
                    width,
                    dy: two_ids(dy),
                    bdy: two_ids(&bs.dy),
                    reads: [x, params, &bs.x[..]].concat(),
                    writes: [dx, &bs.dx[..]].concat(),
                    params: two_ids(params),
                    grads: two_ids(grads),
                };
                if self.hidden_below_head(&hidden) {
                    return true;
                }
            }
            if self.opts.head_join && layers[0].out_dim == 1 {
                // A rank-one head: held back for the hidden layer below to form its data gradient.
                let r2 = |r: &[&Raw]| [r[0].clone(), r[1].clone()];
                let head = HeadBackward {
                    rows,
                    layer: layers[0],
                    jobs: jobs[0],
                    pad: HeadBackward::pads(kernel, &jobs[0].1),
                    params: two_ids(params),
                    grads: two_ids(grads),
                    dy: r2(dy),
                    x: r2(x),
                    dx: r2(dx),
                    bdy: r2(&bs.dy),
                    bx: r2(&bs.x),
                    bdx: r2(&bs.dx),
                };
                let bufs = bufs.into_iter().map(|(b, a, r)| (b, a, r.clone())).collect();
                let groups = (width, 1, 2);
                let join = Join::Head(Box::new(head));
                self.hold(HeldDispatch { shader: "dense.wgsl", entry, spec, params: uni, bufs, groups, join });
                return true;
            }
        }
        self.dispatch("dense.wgsl", entry, &spec, &uni, &bufs, (width, 1, members as u32));
        true
    }

    /// The input layer of the critics' two backward passes as ONE dispatch (`dense.wgsl` `DUAL`,
    /// `BESIDE` and `SUM`, job 1 empty): job 0 the pair's weight gradients `grads[m] (+)= dYᵀ·X`,
    /// the bias as a ones column; job 2 the summed data gradient of the second batch restricted to
    /// `cols` columns from `col_off`, `out = Σ_m (dY2_m·W_m)[:, col_off..]` — exactly
    /// `linear_backward_params_pair` and `linear_backward_data_pair_sum`. `false` (recording
    /// nothing) where the two would want different kernels or the sum a multi-column register
    /// tile.
    #[allow(clippy::too_many_arguments)]
    fn params_pair_beside_sum(
        &self,
        layer: Layer,
        params: [&Raw; 2],
        x: [&Raw; 2],
        dy: [&Raw; 2],
        rows: usize,
        grads: [&Raw; 2],
        (dy2, col_off, cols, out): ([&Raw; 2], usize, usize, &Raw),
    ) -> bool {
        if !self.pairs() || !self.opts.fuse || self.ctx.limits.max_storage_buffers_per_shader_stage < 19 {
            return false;
        }
        let (r, ni, no) = (u32_of(rows, "rows"), u32_of(layer.in_dim, "in"), u32_of(layer.out_dim, "out"));
        let mut g0 = self.order(
            Gemm::weight_grad(r, ni, no)
                .offsets(0, 0, u32_of(layer.offset, "offset"))
                .ones_column(u32_of(layer.bias_offset(), "bias offset")),
        );
        let c = u32_of(cols, "cols");
        let mut g2 = self.order(Gemm::plain(r, c, no, (no, 1), (1, ni), (c, 1)).offsets(
            0,
            u32_of(layer.offset + col_off, "offset"),
            0,
        ));
        for m in 0..2 {
            crate::gpu::dense::check_extents(&g0, dy[m].len as u64, x[m].len as u64, grads[m].len as u64, 0, 0)
                .and_then(|_| {
                    crate::gpu::dense::check_extents(&g2, dy2[m].len as u64, params[m].len as u64, out.len as u64, 0, 0)
                })
                .unwrap_or_else(|e| panic!("wgpu backend (input-layer backward, member {m}): {e}"));
        }
        if rows == 0 || cols == 0 {
            return false; // nothing to sum; the separate ops handle the empty cases
        }
        if self.split_of(&g0).is_some() {
            return false; // a k-split weight gradient is two dispatches of its own
        }
        let Some((bm, bn, kernel)) = self.dual_kernel(&g0, &g2, 2, 1) else {
            return false;
        };
        if matches!(kernel, DenseKernel::Tiled(t) if t.tm != 1 || t.tn != 1) {
            return false; // the tiled kernel sums members only with one output per invocation
        }
        load_orders_as_flags(&mut g0);
        load_orders_as_flags(&mut g2);
        let (gx0, gx2) = (g0.n.div_ceil(bn), g2.n.div_ceil(bn));
        let t0 = gx0 * g0.m.div_ceil(job_rows(kernel, bm, &g0));
        let t2 = gx2 * g2.m.div_ceil(job_rows(kernel, bm, &g2));
        if t0 + t2 > self.ctx.limits.max_compute_workgroups_per_dimension {
            return false;
        }
        let ranged = g0.is_ranged() || g2.is_ranged();
        let (entry, spec) = self.dual_spec(kernel, &g0, ranged, &[("PAIR", true), ("BESIDE", true), ("SUM", true)]);
        // DualParams: j0, j1 (no tiles), split (job 2 right after job 0), j2.
        let mut uni: Vec<u8> = bytemuck::bytes_of(&g0).to_vec();
        uni.extend_from_slice(bytemuck::bytes_of(&g0));
        uni.extend_from_slice(words(&[t0, gx0, gx2, t0]));
        uni.extend_from_slice(bytemuck::bytes_of(&g2));
        let (d0, d1, d2) = (self.dummy(1), self.dummy(2), self.dummy(3));
        // Job 1's output (no tiles), and member 1's job-2 output (its workgroups leave) are unused.
        let mut bufs = Vec::with_capacity(18);
        bufs.extend(dual_bindings(0, (dy[0], x[0], params[0]), (grads[0], &d0), Some((dy2[0], dy2[0], out))));
        bufs.extend(dual_bindings(1, (dy[1], x[1], params[1]), (grads[1], &d1), Some((dy2[1], dy2[1], &d2))));
        self.hold(HeldDispatch {
            shader: "dense.wgsl",
            entry,
            spec,
            params: uni,
            bufs: bufs.into_iter().map(|(b, a, r)| (b, a, r.clone())).collect(),
            groups: (t0 + t2, 1, 2),
            join: Join::TanhBackward { out: out.id, rows, cols },
        });
        true
    }

    /// [`WgpuBackend::backward_dual`] of a pair (paired kernels available): `ins` = (params, x, dy).
    fn backward_dual_pair(
        &self,
        layers: [Layer; 2],
        ins: [[&GpuBuf; 2]; 3],
        rows: usize,
        grads: [&GpuBuf; 2],
        dx: [&GpuBuf; 2],
        beside: Option<Beside>,
    ) -> bool {
        fn raw(b: [&GpuBuf; 2]) -> [&Raw; 2] {
            [&b[0].raw, &b[1].raw]
        }
        let [params, x, dy] = ins.map(raw);
        self.pairs() && self.backward_dual(&layers, &params, &x, &dy, rows, &raw(grads), &raw(dx), beside)
    }

    /// The product's plan on this device, with the options' layouts.
    fn dense_plan(&self, kernel: DenseKernel, act: Activation, g: &Gemm) -> DensePlan {
        DensePlan::with_layouts(&self.ctx.limits, kernel, self.opts.dense_layouts, act, g)
            .unwrap_or_else(|e| gpu_fail("dense plan", e))
    }

    /// Entry point and specialisation of a `DUAL` dispatch on `kernel` (shapes from `g0`): the
    /// load orders as runtime flags, `RANGED` where any job is (`ranged`; each job's flag bit 6
    /// then says whether it is), and each of `on`'s flags that is set.
    fn dual_spec(
        &self,
        kernel: DenseKernel,
        g0: &Gemm,
        ranged: bool,
        on: &[(&'static str, bool)],
    ) -> (&'static str, Vec<(&'static str, SpecValue)>) {
        let plan = self.dense_plan(kernel, Activation::Identity, g0);
        let mut spec: Vec<(&'static str, SpecValue)> =
            plan.spec.into_iter().filter(|(n, _)| *n != "A_KC" && *n != "B_KC").collect();
        set_ranged(&mut spec, ranged);
        if matches!(kernel, DenseKernel::Tiled(_)) {
            spec.push(("A_KC", 2u32.into()));
            spec.push(("B_KC", 2u32.into()));
        }
        spec.push(("DUAL", 1u32.into()));
        spec.extend(on.iter().filter(|(_, set)| *set).map(|&(name, _)| (name, 1u32.into())));
        (plan.entry, spec)
    }

    /// The tile (bm, bn) and kernel of a `DUAL` dispatch whose jobs are `g0` (weight gradient)
    /// and `jobs1` data-gradient jobs like `g1`, for `members` networks; `None` where the two
    /// kinds of job want different kernels.
    fn dual_kernel(&self, g0: &Gemm, g1: &Gemm, members: u32, jobs1: u32) -> Option<(u32, u32, DenseKernel)> {
        let (k0, k1) = (self.plain_kernel(g0, 0), self.plain_kernel(g1, 0));
        // Naive for both when one job is too small to tile and the other has a short k (the last
        // layer: its weight gradient has one row per output, its data gradient k = out).
        let short = |g: &Gemm| g.k <= 64;
        let thin = self.thin_tile();
        Some(match (k0, k1) {
            (DenseKernel::Naive, DenseKernel::Naive) => (16, 16, DenseKernel::Naive),
            (DenseKernel::Naive, DenseKernel::Tiled(_)) if short(g1) => (16, 16, DenseKernel::Naive),
            (DenseKernel::Tiled(_), DenseKernel::Naive) if short(g0) => (16, 16, DenseKernel::Naive),
            // A thin job (the head's weight gradient) sets the tiling of both.
            (DenseKernel::Tiled(t), DenseKernel::Tiled(u)) if t == thin || u == thin => {
                let t = self.grouped(thin, &[g0, g1], true);
                (t.bm, t.bn, DenseKernel::Tiled(t))
            }
            (DenseKernel::Tiled(_), DenseKernel::Tiled(_)) => {
                let wg = |t: &Tiling| {
                    (g0.m.div_ceil(t.bm) * g0.n.div_ceil(t.bn) + jobs1 * g1.m.div_ceil(t.bm) * g1.n.div_ceil(t.bn))
                        * members
                };
                let t = self.grouped(self.auto_tile(wg), &[g0, g1], true);
                (t.bm, t.bn, DenseKernel::Tiled(t))
            }
            _ => return None,
        })
    }

    /// `reduce.wgsl` `soft_losses_grad` specialised to the value loss (`value`: prediction,
    /// target and gradient out, metrics slot), the policy loss (`policy`: the gradients w.r.t.
    /// q1, q2 and logp, metrics slot) or both, of `soft` = (q1, q2, logp, α); beside the held-back
    /// critics' loss where that is independent of it (`held.rs`).
    fn soft_losses(
        &self,
        n: usize,
        (q1, q2, logp, alpha): (&GpuBuf, &GpuBuf, &GpuBuf, &GpuBuf),
        value: Option<(&GpuBuf, &GpuBuf, &GpuBuf, usize)>,
        policy: Option<(&GpuBuf, &GpuBuf, &GpuBuf, usize)>,
        metrics: &GpuBuf,
    ) {
        // reduce.wgsl's sl_* bindings: 20.. read, 25.. written (27 the metrics).
        let (r, w) = (Access::Read, Access::ReadWrite);
        let mut bufs =
            vec![(21, r, &q1.raw), (22, r, &q2.raw), (23, r, &logp.raw), (24, r, &alpha.raw), (27, w, &metrics.raw)];
        let mut lens = vec![q1.raw.len, q2.raw.len, logp.raw.len];
        let (mut slots, mut flags) = ([0u32; 2], [0u32; 2]);
        if let Some((pred, target, grad, slot)) = value {
            bufs.extend([(20, r, &pred.raw), (25, w, &target.raw), (26, w, &grad.raw)]);
            lens.extend([pred.raw.len, target.raw.len, grad.raw.len]);
            assert!(slot < metrics.raw.len, "soft losses: metrics slot out of bounds");
            (slots[0], flags[0]) = (u32_of(slot, "slot"), 1);
        }
        if let Some((g_q1, g_q2, g_logp, slot)) = policy {
            bufs.extend([(28, w, &g_q1.raw), (29, w, &g_q2.raw), (30, w, &g_logp.raw)]);
            lens.extend([g_q1.raw.len, g_q2.raw.len, g_logp.raw.len]);
            assert!(slot < metrics.raw.len, "soft losses: metrics slot out of bounds");
            (slots[1], flags[1]) = (u32_of(slot, "slot"), 1);
        }
        assert!(lens.iter().all(|&l| n <= l), "soft losses: n out of bounds");
        let op = SoftLosses {
            n,
            words: [u32_of(n, "n"), slots[0], slots[1], 0, 0, 0, 0, 0],
            spec: [("VALUE", flags[0].into()), ("POLICY", flags[1].into())],
            bufs: bufs.into_iter().map(|(b, a, x)| (b, a, x.clone())).collect(),
            logp: logp.raw.id,
            alpha: alpha.raw.id,
            metrics: metrics.raw.id,
            used: [value.map(|v| v.3), policy.map(|p| p.3)].into_iter().flatten().collect(),
        };
        // Held back: the temperature's loss on the same log π and α may join it (`held.rs`).
        let h = self.soft_losses_dispatch(op);
        self.hold(h);
    }

    fn ew(&self, entry: &'static str, n: usize, k: u32, fl: &[f32], bufs: &[(u32, Access, &Raw)]) {
        let mut w = vec![u32_of(n, "n"), k, 0, 0];
        let mut fs = [0u32; 8];
        for (i, x) in fl.iter().enumerate() {
            fs[i] = f(*x);
        }
        w.extend_from_slice(&fs);
        self.dispatch("elementwise.wgsl", entry, &[("WG", 256u32.into())], words(&w), bufs, self.grid(n, 256));
    }

    fn reduce(&self, entry: &'static str, n: usize, slot: usize, f0: f32, bufs: &[(u32, Access, &Raw)]) {
        let w = [u32_of(n, "n"), u32_of(slot, "slot"), 0, 0, f(f0), 0, 0, 0];
        self.dispatch("reduce.wgsl", entry, &self.reduce_spec(), words(&w), bufs, (1, 1, 1));
    }

    /// The scalar reductions' workgroup size and subgroup tail (`reduce.wgsl` `WG`, `SG`; SG 0 is
    /// the plain tree).
    fn reduce_spec(&self) -> [(&'static str, SpecValue); 2] {
        [("WG", self.opts.reduce_wg.into()), ("SG", self.reduce_sg.into())]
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
        self.dispatch("copy.wgsl", entry, &[("WG", 256u32.into())], words(&w), bufs, self.grid(count, 256));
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
            words(&w),
            &[(1, Access::ReadWrite, out)],
            self.grid(n, 64),
        );
    }

    /// Dummy buffer `i` (one element) for an unused read-write binding.
    fn dummy(&self, i: usize) -> Raw {
        let mut d = self.dummies.borrow_mut();
        while d.len() <= i {
            d.push(self.new_buf(1));
        }
        d[i].raw.clone()
    }

    /// MLP forward of `net` with the parameters at `p[p_off..]` on `x` (`rows × in`) into `out`
    /// (`rows × out_dim`); the last layer adds into `out` when `accumulate` (`out += y`, exact:
    /// `(dot + b) + out`). Hidden activations in scratch slots `s0`, `s0 + 1`.
    #[allow(clippy::too_many_arguments)]
    fn mlp(
        &self,
        net: &MlpLayout,
        (p, p_off): (&Raw, usize),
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
            let mut g = Gemm::forward(u32_of(rows, "rows"), u32_of(layer.in_dim, "in"), u32_of(layer.out_dim, "out"))
                .offsets(0, u32_of(p_off + layer.offset, "offset"), 0)
                .bias(u32_of(p_off + layer.bias_offset(), "bias offset"));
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
        let mut notes = vec![];
        if self.ctx.shader_checks != crate::gpu::ShaderChecks::All {
            notes.push(format!("shader checks {:?}", self.ctx.shader_checks));
        }
        if !self.tuned_by.is_empty() {
            notes.push(format!("tuned by {}", self.tuned_by));
        }
        let notes: String = notes.iter().map(|n| format!("; {n}")).collect();
        format!("wgpu ({}{notes})", self.ctx.summary())
    }

    /// The device's largest buffer that can also be bound whole as storage (every buffer of the
    /// learner is), and on Vulkan its device-local memory (wgpu reports no total elsewhere).
    fn capacity(&self) -> Capacity {
        let (floats, which) = self.max_buffer();
        Capacity {
            max_buffer: (floats, format!("the device's {which}")),
            total_bytes: self
                .ctx
                .device_memory()
                .map(|b| (b, "of the device's memory (its largest device-local heap)".into())),
        }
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
        assert!(offset + data.len() <= dst.raw.len, "upload of {} at {offset} into {}", data.len(), dst.raw.len);
        if data.is_empty() {
            return;
        }
        self.submit();
        self.ctx.queue.write_buffer(&dst.raw.buffer, offset as u64 * 4, bytemuck::cast_slice(data));
    }

    fn download(&self, src: &GpuBuf) -> Vec<f32> {
        bytemuck::pod_collect_to_vec(&self.read_back(&src.raw))
    }

    fn download_idx(&self, src: &GpuIdx) -> Vec<u32> {
        bytemuck::pod_collect_to_vec(&self.read_back(&src.raw))
    }

    fn flush(&self) {
        self.submit();
    }

    fn dispatch_count(&self) -> Option<u64> {
        self.flush_held(); // held-back work counts as recorded
        Some(self.total_dispatches.get())
    }

    fn profile_reset(&self) {
        self.submit();
        self.submit_us.set([0.0; 2]);
        if let Some(p) = &self.prof {
            p.borrow_mut().stats.clear();
        }
    }

    fn profile_report(&self) -> Option<Vec<(String, u64, f64)>> {
        let p = self.prof.as_ref()?;
        self.submit();
        let mut v: Vec<(String, u64, f64)> = p.borrow().stats.iter().map(|(k, &(n, t))| (k.clone(), n, t)).collect();
        v.sort_by(|a, b| b.2.total_cmp(&a.2));
        Some(v)
    }

    fn submit_times(&self) -> Option<Vec<(&'static str, f64)>> {
        let [f, q] = self.submit_us.get();
        Some(vec![("finishing the command buffers (wgpu encodes them for the driver)", f), ("submitting", q)])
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
            &[(1, Access::Read, &src.raw), (3, Access::ReadWrite, &dst.raw)],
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
        assert!((rows - 1) * src_stride + src_off + cols <= src.raw.len, "copy_cols: source out of bounds");
        assert!((rows - 1) * dst_stride + dst_off + cols <= dst.raw.len, "copy_cols: destination out of bounds");
        self.copy_kernel(
            "copy_cols",
            0,
            rows,
            cols,
            (src_stride, src_off),
            (dst_stride, dst_off),
            &[(1, Access::Read, &src.raw), (3, Access::ReadWrite, &dst.raw)],
        );
    }

    fn add_assign(&self, n: usize, dst: &mut GpuBuf, src: &GpuBuf) {
        assert!(n <= dst.raw.len && n <= src.raw.len, "add_assign: n out of bounds");
        self.ew("add_assign", n, 0, &[], &[(1, Access::Read, &src.raw), (6, Access::ReadWrite, &dst.raw)]);
    }

    fn exp(&self, n: usize, src: &GpuBuf, dst: &mut GpuBuf) {
        assert!(n <= dst.raw.len && n <= src.raw.len, "exp: n out of bounds");
        if self.exp_in_adam(n, &src.raw, &dst.raw) {
            return;
        }
        self.ew("ew_exp", n, 0, &[], &[(1, Access::Read, &src.raw), (6, Access::ReadWrite, &dst.raw)]);
    }

    fn min(&self, n: usize, a: &GpuBuf, b: &GpuBuf, out: &mut GpuBuf) {
        assert!(n <= a.raw.len && n <= b.raw.len && n <= out.raw.len, "min: n out of bounds");
        self.ew(
            "ew_min",
            n,
            0,
            &[],
            &[(1, Access::Read, &a.raw), (2, Access::Read, &b.raw), (6, Access::ReadWrite, &out.raw)],
        );
    }

    fn mean(&self, n: usize, x: &GpuBuf, metrics: &mut GpuBuf, slot: usize) {
        assert!(n <= x.raw.len && slot < metrics.raw.len, "mean: out of bounds");
        self.reduce("mean", n, slot, 0.0, &[(1, Access::Read, &x.raw), (5, Access::ReadWrite, &metrics.raw)]);
    }

    fn sample_indices(&self, seed: u64, step: u32, bound: u32, n: usize, dst: &mut GpuIdx) {
        assert!(bound > 0, "sample_indices: empty range");
        assert!(n <= dst.raw.len, "sample_indices: n out of bounds");
        self.rng("draw_indices", seed, streams::MINIBATCH, step, n, bound, 0, &dst.raw);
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
        assert!((rows - 1) * dst_stride + dst_off + cols <= dst.raw.len, "gather_rows: destination out of bounds");
        self.copy_kernel(
            "gather_rows",
            0,
            rows,
            cols,
            (0, 0),
            (dst_stride, dst_off),
            &[(1, Access::Read, &src.raw), (2, Access::Read, &idx.raw), (3, Access::ReadWrite, &dst.raw)],
        );
    }

    fn fill_normal(&self, seed: u64, stream: u64, step: u32, elem_offset: u32, n: usize, dst: &mut GpuBuf) {
        assert!(n <= dst.raw.len, "fill_normal: n out of bounds");
        self.rng("draw_normal", seed, stream, step, n, 0, elem_offset, &dst.raw);
    }

    fn linear_forward(&self, layer: Layer, params: &GpuBuf, x: &GpuBuf, rows: usize, act: Act, y: &mut GpuBuf) {
        let g = Gemm::forward(u32_of(rows, "rows"), u32_of(layer.in_dim, "in"), u32_of(layer.out_dim, "out"))
            .offsets(0, u32_of(layer.offset, "offset"), 0)
            .bias(u32_of(layer.bias_offset(), "bias offset"));
        self.gemm(g, act_of(act), &x.raw, &params.raw, Some(&params.raw), None, &y.raw);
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
        let mut g =
            self.order(
                Gemm::data_grad(u32_of(rows, "rows"), u32_of(layer.in_dim, "in"), u32_of(layer.out_dim, "out"))
                    .offsets(0, u32_of(layer.offset, "offset"), 0),
            );
        if relu_input.is_some() {
            g = g.relu_mask(0);
        }
        self.gemm(g, Activation::Identity, &dy.raw, &params.raw, None, relu_input.map(|b| &b.raw), &dx.raw);
    }

    fn linear_backward_params(&self, layer: Layer, x: &GpuBuf, dy: &GpuBuf, rows: usize, grads: &mut GpuBuf) {
        let mut g =
            self.order(
                Gemm::weight_grad(u32_of(rows, "rows"), u32_of(layer.in_dim, "in"), u32_of(layer.out_dim, "out"))
                    .offsets(0, 0, u32_of(layer.offset, "offset")),
            );
        assert!(rows * layer.out_dim <= dy.raw.len, "linear_backward_params: dy out of bounds");
        if self.opts.fuse {
            // db as a virtual ones column of the same product (one dispatch, same sums).
            g = g.ones_column(u32_of(layer.bias_offset(), "bias offset"));
            if let Some(sp) = self.split_of(&g) {
                self.gemm_split(sp, &g, &[[&dy.raw, &x.raw, &dy.raw, &dy.raw, &grads.raw]]);
                return;
            }
        }
        self.gemm(g, Activation::Identity, &dy.raw, &x.raw, None, None, &grads.raw);
        if self.opts.fuse {
            return;
        }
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
            &[("WG", 64u32.into()), ("RANGED", u32::from(g.is_ranged()).into())],
            words(&w),
            &[(1, Access::Read, &dy.raw), (5, Access::ReadWrite, &grads.raw)],
            self.grid(layer.out_dim, 64),
        );
    }

    fn sample_and_gather(
        &self,
        seed: u64,
        step: u32,
        bound: u32,
        rows: usize,
        idx: &mut GpuIdx,
        outs: &mut [GatherInto<'_, Self>],
    ) {
        const SRCS: usize = 6;
        const DSTS: usize = 8;
        const PARTS: usize = 8;
        let parts: usize = outs.iter().map(|o| o.from.len()).sum();
        let mut srcs: Vec<&Raw> = vec![];
        for o in outs.iter() {
            for (src, _, _) in &o.from {
                if !srcs.iter().any(|r| r.id == src.raw.id) {
                    srcs.push(&src.raw);
                }
            }
        }
        let small =
            outs.iter().all(|o| o.stride < 1 << 16 && o.from.iter().all(|&(_, c, off)| c < 1 << 16 && off < 1 << 16));
        let fits = self.opts.fuse
            && parts <= PARTS
            && parts > 0
            && outs.len() <= DSTS
            && srcs.len() <= SRCS
            && small
            && self.ctx.limits.max_storage_buffers_per_shader_stage as usize >= 1 + SRCS + DSTS
            && outs.iter().all(|o| o.from.iter().all(|(s, _, _)| outs.iter().all(|d| d.dst.raw.id != s.raw.id)));
        if !fits || rows == 0 {
            self.sample_indices(seed, step, bound, rows, idx);
            for o in outs.iter_mut() {
                for &(src, cols, off) in &o.from {
                    self.gather_rows(src, cols, idx, rows, o.dst, o.stride, off);
                }
            }
            return;
        }
        assert!(bound > 0, "sample_and_gather: empty range");
        assert!(rows <= idx.raw.len, "sample_and_gather: idx out of bounds");
        let mut w = vec![
            seed as u32,
            (seed >> 32) as u32,
            streams::MINIBATCH as u32,
            (streams::MINIBATCH >> 32) as u32,
            step,
            bound,
            u32_of(rows, "rows"),
            parts as u32,
        ];
        let mut table = [0u32; 2 * PARTS];
        let mut q = 0;
        let mut total = 0usize;
        for (d, o) in outs.iter().enumerate() {
            for &(src, cols, off) in &o.from {
                assert!(
                    cols > 0 && (rows - 1) * o.stride + off + cols <= o.dst.raw.len,
                    "sample_and_gather: destination out of bounds"
                );
                let si = srcs.iter().position(|r| r.id == src.raw.id).unwrap() as u32;
                table[2 * q] = cols as u32 | (o.stride as u32) << 16;
                table[2 * q + 1] = off as u32 | si << 16 | (d as u32) << 20;
                q += 1;
                total += rows * cols;
            }
        }
        w.extend_from_slice(&table);
        let dsts: Vec<&Raw> = outs.iter().map(|o| &o.dst.raw).collect();
        if self.minibatch_in_adam(&w, &idx.raw, &srcs, &dsts, total) {
            return;
        }
        let mut bufs: Vec<(u32, Access, Raw)> = vec![(1, Access::ReadWrite, idx.raw.clone())];
        for j in 0..SRCS {
            bufs.push((2 + j as u32, Access::Read, srcs.get(j).copied().unwrap_or(srcs[0]).clone()));
        }
        for j in 0..DSTS {
            let r = outs.get(j).map(|o| o.dst.raw.clone()).unwrap_or_else(|| self.dummy(j));
            bufs.push((8 + j as u32, Access::ReadWrite, r));
        }
        let refs: Vec<(u32, Access, &Raw)> = bufs.iter().map(|(b, a, r)| (*b, *a, r)).collect();
        self.dispatch(
            "gather.wgsl",
            "sample_gather",
            &[("WG", 256u32.into())],
            words(&w),
            &refs,
            self.grid(total, 256),
        );
    }

    #[allow(clippy::too_many_arguments)]
    fn sample_policy_into(
        &self,
        rows: usize,
        act_dim: usize,
        head: &GpuBuf,
        noise: NoiseAt,
        eps: &mut GpuBuf,
        a: &mut GpuBuf,
        logp: &mut GpuBuf,
        (sa, sa_stride, sa_off): (&mut GpuBuf, usize, usize),
    ) {
        if !self.opts.fuse {
            self.fill_normal(noise.seed, noise.stream, noise.step, noise.elem_offset, rows * act_dim, eps);
            self.tanh_gaussian_sample(rows, act_dim, head, eps, a, logp);
            self.copy_cols(rows, act_dim, a, act_dim, 0, sa, sa_stride, sa_off);
            return;
        }
        if rows == 0 {
            return;
        }
        assert!(
            rows * 2 * act_dim <= head.raw.len
                && rows * act_dim <= eps.raw.len
                && rows * act_dim <= a.raw.len
                && rows <= logp.raw.len
                && (rows - 1) * sa_stride + sa_off + act_dim <= sa.raw.len,
            "sample_policy_into: out of bounds"
        );
        let outs = [&eps.raw, &a.raw, &logp.raw, &sa.raw];
        let sample = Sample { rows, act_dim, head: &head.raw, noise, outs, sa_stride, sa_off };
        if self.sample_in_forward(&sample) || self.sample_beside_sample(&sample) {
            return;
        }
        // PolicyParams: rows, A, padding, seed, stream, step, first element, the concat's stride, offset.
        let [r, na, stride, off, noise @ ..] = sample.words();
        let mut w = vec![r, na, 0, 0];
        w.extend(noise);
        w.extend([stride, off]);
        let spec = vec![("WG", SAMPLE_WG.into())];
        let bufs = [(1, &head.raw), (6, &a.raw), (7, &logp.raw), (8, &eps.raw), (9, &sa.raw)];
        let bufs = bufs.map(|(b, r)| (b, if b == 1 { Access::Read } else { Access::ReadWrite }, r));
        let groups = self.grid(rows, SAMPLE_WG);
        if groups.1 > 1 {
            self.dispatch("policy.wgsl", "sample_into", &spec, words(&w), &bufs, groups);
            return;
        }
        // Held back: a second independent sample may join it (`held.rs`).
        self.hold(HeldDispatch {
            shader: "policy.wgsl",
            entry: "sample_into",
            spec,
            params: words(&w).to_vec(),
            bufs: bufs.iter().map(|&(b, a, r)| (b, a, r.clone())).collect(),
            groups,
            join: Join::SecondSample { rows },
        });
    }

    fn means(&self, n: usize, xs: &[(&GpuBuf, usize)], metrics: &mut GpuBuf) {
        if !self.opts.fuse {
            for &(x, slot) in xs {
                self.mean(n, x, metrics, slot);
            }
            return;
        }
        for chunk in xs.chunks(3) {
            for &(x, slot) in chunk {
                assert!(n <= x.raw.len && slot < metrics.raw.len, "means: out of bounds");
            }
            let slot = |i: usize| chunk.get(i).map_or(0, |c| c.1);
            let w = [u32_of(n, "n"), slot(0) as u32, slot(1) as u32, slot(2) as u32, f(chunk.len() as f32), 0, 0, 0];
            let input = |i: usize| &chunk.get(i).unwrap_or(&chunk[0]).0.raw;
            self.dispatch(
                "reduce.wgsl",
                "mean3",
                &self.reduce_spec(),
                words(&w),
                &[
                    (1, Access::Read, input(0)),
                    (2, Access::Read, input(1)),
                    (3, Access::Read, input(2)),
                    (5, Access::ReadWrite, &metrics.raw),
                ],
                (1, 1, 1),
            );
        }
    }

    fn mlp_forward(&self, net: &MlpLayout, params: &GpuBuf, x: &GpuBuf, rows: usize, outs: &mut [GpuBuf]) {
        assert_eq!(outs.len(), net.n_layers(), "mlp_forward: one output per layer");
        let o: Vec<&Raw> = outs.iter().map(|b| &b.raw).collect();
        if net.n_layers() <= MLP_TAPE_LAYERS
            && self.mlp_call(vec![MlpJob::new(net, &[(&params.raw, 0)], &x.raw, rows, MlpOut::Tape, &o)])
        {
            return;
        }
        for l in 0..net.n_layers() {
            let (done, rest) = outs.split_at_mut(l);
            let input = if l == 0 { x } else { &done[l - 1] };
            self.linear_forward(net.layer(l), params, input, rows, net.act(l), &mut rest[0]);
        }
    }

    fn mlp_forward_pair(
        &self,
        net: &MlpLayout,
        params: [&GpuBuf; 2],
        x: &GpuBuf,
        rows: usize,
        outs: [&mut [GpuBuf]; 2],
    ) {
        let [o0, o1] = outs;
        assert!(o0.len() == net.n_layers() && o1.len() == net.n_layers(), "mlp_forward_pair: one output per layer");
        let o: Vec<&Raw> = o0.iter().chain(o1.iter()).map(|b| &b.raw).collect();
        let sets = [(&params[0].raw, 0), (&params[1].raw, 0)];
        if net.n_layers() <= MLP_TAPE_LAYERS
            && self.mlp_call(vec![MlpJob::new(net, &sets, &x.raw, rows, MlpOut::Tape, &o)])
        {
            return;
        }
        for l in 0..net.n_layers() {
            let (d0, r0) = o0.split_at_mut(l);
            let (d1, r1) = o1.split_at_mut(l);
            let input = if l == 0 { [x, x] } else { [&d0[l - 1], &d1[l - 1]] };
            self.linear_forward_pair(net.layer(l), params, input, rows, net.act(l), [&mut r0[0], &mut r1[0]]);
        }
    }

    fn mlp_forward_two(
        &self,
        nets: [&MlpLayout; 2],
        params: [&GpuBuf; 2],
        x: &GpuBuf,
        rows: usize,
        outs: [&mut [GpuBuf]; 2],
    ) {
        let [o0, o1] = outs;
        // One dispatch (two jobs) when the networks share the number of layers and the hidden
        // widths; they differ in the input or head.
        let tape = |net: &MlpLayout, p: &GpuBuf, o: &[GpuBuf]| {
            let o: Vec<&Raw> = o.iter().map(|b| &b.raw).collect();
            MlpJob::new(net, &[(&p.raw, 0)], &x.raw, rows, MlpOut::Tape, &o)
        };
        let shapes_ok = nets.iter().all(|n| n.n_layers() <= MLP_TAPE_LAYERS)
            && o0.len() == nets[0].n_layers()
            && o1.len() == nets[1].n_layers();
        if shapes_ok && self.mlp_call(vec![tape(nets[0], params[0], o0), tape(nets[1], params[1], o1)]) {
            return;
        }
        self.mlp_forward(nets[0], params[0], x, rows, o0);
        self.mlp_forward(nets[1], params[1], x, rows, o1);
    }

    fn linear_backward(
        &self,
        layer: Layer,
        params: &GpuBuf,
        x: &GpuBuf,
        dy: &GpuBuf,
        rows: usize,
        grads: &mut GpuBuf,
        dx: &mut GpuBuf,
    ) {
        if !self.backward_dual(&[layer], &[&params.raw], &[&x.raw], &[&dy.raw], rows, &[&grads.raw], &[&dx.raw], None) {
            self.linear_backward_params(layer, x, dy, rows, grads);
            self.linear_backward_data(layer, params, dy, rows, Some(x), dx);
        }
    }

    fn linear_backward_pair(
        &self,
        layer: Layer,
        params: [&GpuBuf; 2],
        x: [&GpuBuf; 2],
        dy: [&GpuBuf; 2],
        rows: usize,
        grads: [&mut GpuBuf; 2],
        dx: [&mut GpuBuf; 2],
    ) {
        let fused = self.backward_dual_pair(
            [layer, layer],
            [params, x, dy],
            rows,
            [&*grads[0], &*grads[1]],
            [&*dx[0], &*dx[1]],
            None,
        );
        if !fused {
            self.linear_backward_params_pair(layer, x, dy, rows, grads);
            self.linear_backward_data_pair(layer, params, dy, rows, Some(x), dx);
        }
    }

    fn linear_backward_two(
        &self,
        layers: [Layer; 2],
        params: [&GpuBuf; 2],
        x: [&GpuBuf; 2],
        dy: [&GpuBuf; 2],
        rows: usize,
        grads: [&mut GpuBuf; 2],
        dx: [&mut GpuBuf; 2],
    ) {
        let fused =
            self.backward_dual_pair(layers, [params, x, dy], rows, [&*grads[0], &*grads[1]], [&*dx[0], &*dx[1]], None);
        if !fused {
            let ([g0, g1], [d0, d1]) = (grads, dx);
            self.linear_backward(layers[0], params[0], x[0], dy[0], rows, g0, d0);
            self.linear_backward(layers[1], params[1], x[1], dy[1], rows, g1, d1);
        }
    }

    fn linear_backward_params_pair_and_sum(
        &self,
        layer: Layer,
        params: [&GpuBuf; 2],
        x: [&GpuBuf; 2],
        dy: [&GpuBuf; 2],
        rows: usize,
        grads: [&mut GpuBuf; 2],
        (dy2, col_off, cols, out): ([&GpuBuf; 2], usize, usize, &mut GpuBuf),
    ) {
        assert!(col_off + cols <= layer.in_dim, "linear_backward_params_pair_and_sum: columns out of range");
        let fused = self.params_pair_beside_sum(
            layer,
            [&params[0].raw, &params[1].raw],
            [&x[0].raw, &x[1].raw],
            [&dy[0].raw, &dy[1].raw],
            rows,
            [&grads[0].raw, &grads[1].raw],
            ([&dy2[0].raw, &dy2[1].raw], col_off, cols, &out.raw),
        );
        if !fused {
            self.linear_backward_params_pair(layer, x, dy, rows, grads);
            self.linear_backward_data_pair_sum(layer, params, dy2, rows, col_off, cols, out);
        }
    }

    fn linear_backward_pair_beside(
        &self,
        layer: Layer,
        params: [&GpuBuf; 2],
        x: [&GpuBuf; 2],
        dy: [&GpuBuf; 2],
        rows: usize,
        grads: [&mut GpuBuf; 2],
        dx: [&mut GpuBuf; 2],
        beside: crate::backend::DataGradPair<'_, Self>,
    ) {
        let beside_raw = Beside {
            x: [&beside.relu_input[0].raw, &beside.relu_input[1].raw],
            dy: [&beside.dy[0].raw, &beside.dy[1].raw],
            dx: [&beside.dx[0].raw, &beside.dx[1].raw],
        };
        let fused = self.backward_dual_pair(
            [layer, layer],
            [params, x, dy],
            rows,
            [&*grads[0], &*grads[1]],
            [&*dx[0], &*dx[1]],
            Some(beside_raw),
        );
        if !fused {
            self.linear_backward_pair(layer, params, x, dy, rows, grads, dx);
            let [d0, d1] = beside.dx;
            self.linear_backward_data_pair(layer, params, beside.dy, rows, Some(beside.relu_input), [d0, d1]);
        }
    }

    fn linear_forward_pair(
        &self,
        layer: Layer,
        params: [&GpuBuf; 2],
        x: [&GpuBuf; 2],
        rows: usize,
        act: Act,
        y: [&mut GpuBuf; 2],
    ) {
        if !self.pairs() {
            let [y0, y1] = y;
            self.linear_forward(layer, params[0], x[0], rows, act, y0);
            self.linear_forward(layer, params[1], x[1], rows, act, y1);
            return;
        }
        let g = Gemm::forward(u32_of(rows, "rows"), u32_of(layer.in_dim, "in"), u32_of(layer.out_dim, "out"))
            .offsets(0, u32_of(layer.offset, "offset"), 0)
            .bias(u32_of(layer.bias_offset(), "bias offset"));
        let p = [&params[0].raw, &params[1].raw];
        self.gemm_pair(g, act_of(act), [&x[0].raw, &x[1].raw], p, Some(p), None, [&y[0].raw, &y[1].raw], false);
    }

    fn linear_backward_data_pair(
        &self,
        layer: Layer,
        params: [&GpuBuf; 2],
        dy: [&GpuBuf; 2],
        rows: usize,
        relu_input: Option<[&GpuBuf; 2]>,
        dx: [&mut GpuBuf; 2],
    ) {
        if !self.pairs() {
            let [dx0, dx1] = dx;
            self.linear_backward_data(layer, params[0], dy[0], rows, relu_input.map(|r| r[0]), dx0);
            self.linear_backward_data(layer, params[1], dy[1], rows, relu_input.map(|r| r[1]), dx1);
            return;
        }
        let mut g =
            self.order(
                Gemm::data_grad(u32_of(rows, "rows"), u32_of(layer.in_dim, "in"), u32_of(layer.out_dim, "out"))
                    .offsets(0, u32_of(layer.offset, "offset"), 0),
            );
        if relu_input.is_some() {
            g = g.relu_mask(0);
        }
        self.gemm_pair(
            g,
            Activation::Identity,
            [&dy[0].raw, &dy[1].raw],
            [&params[0].raw, &params[1].raw],
            None,
            relu_input.map(|r| [&r[0].raw, &r[1].raw]),
            [&dx[0].raw, &dx[1].raw],
            false,
        );
    }

    fn linear_backward_params_pair(
        &self,
        layer: Layer,
        x: [&GpuBuf; 2],
        dy: [&GpuBuf; 2],
        rows: usize,
        grads: [&mut GpuBuf; 2],
    ) {
        if !self.pairs() {
            let [g0, g1] = grads;
            self.linear_backward_params(layer, x[0], dy[0], rows, g0);
            self.linear_backward_params(layer, x[1], dy[1], rows, g1);
            return;
        }
        let g = self.order(
            Gemm::weight_grad(u32_of(rows, "rows"), u32_of(layer.in_dim, "in"), u32_of(layer.out_dim, "out"))
                .offsets(0, 0, u32_of(layer.offset, "offset"))
                .ones_column(u32_of(layer.bias_offset(), "bias offset")),
        );
        if let Some(sp) = self.split_of(&g) {
            let ops = [0, 1].map(|m| [&dy[m].raw, &x[m].raw, &dy[m].raw, &dy[m].raw, &grads[m].raw]);
            self.gemm_split(sp, &g, &ops);
            return;
        }
        self.gemm_pair(
            g,
            Activation::Identity,
            [&dy[0].raw, &dy[1].raw],
            [&x[0].raw, &x[1].raw],
            None,
            None,
            [&grads[0].raw, &grads[1].raw],
            false,
        );
    }

    fn linear_backward_data_pair_sum(
        &self,
        layer: Layer,
        params: [&GpuBuf; 2],
        dy: [&GpuBuf; 2],
        rows: usize,
        col_off: usize,
        cols: usize,
        out: &mut GpuBuf,
    ) {
        assert!(col_off + cols <= layer.in_dim, "linear_backward_data_pair_sum: columns out of range");
        if !self.pairs() {
            // The default's chain, with the two full input gradients in scratch.
            let n = rows * layer.in_dim;
            let (dx0, dx1) = (self.scratch(6, n), self.scratch(7, n));
            for (m, dx) in [(0, &dx0), (1, &dx1)] {
                let g = self.order(
                    Gemm::data_grad(u32_of(rows, "rows"), u32_of(layer.in_dim, "in"), u32_of(layer.out_dim, "out"))
                        .offsets(0, u32_of(layer.offset, "offset"), 0),
                );
                self.gemm(g, Activation::Identity, &dy[m].raw, &params[m].raw, None, None, dx);
            }
            self.ew("add_assign", n, 0, &[], &[(1, Access::Read, &dx1), (6, Access::ReadWrite, &dx0)]);
            assert!(rows * cols <= out.raw.len, "linear_backward_data_pair_sum: out of bounds");
            self.copy_kernel(
                "copy_cols",
                0,
                rows,
                cols,
                (layer.in_dim, col_off),
                (cols, 0),
                &[(1, Access::Read, &dx0), (3, Access::ReadWrite, &out.raw)],
            );
            return;
        }
        let (ni, no) = (u32_of(layer.in_dim, "in"), u32_of(layer.out_dim, "out"));
        let g = self.order(
            Gemm::plain(u32_of(rows, "rows"), u32_of(cols, "cols"), no, (no, 1), (1, ni), (u32_of(cols, "cols"), 1))
                .offsets(0, u32_of(layer.offset + col_off, "offset"), 0),
        );
        self.gemm_pair(
            g,
            Activation::Identity,
            [&dy[0].raw, &dy[1].raw],
            [&params[0].raw, &params[1].raw],
            None,
            None,
            [&out.raw, &out.raw],
            true,
        );
    }

    fn half_mse_grad_pair(
        &self,
        n: usize,
        pred: [&GpuBuf; 2],
        target: &GpuBuf,
        grad: [&mut GpuBuf; 2],
        metrics: &mut GpuBuf,
        slots: [usize; 2],
    ) {
        assert!(slots[0] < metrics.raw.len && slots[1] < metrics.raw.len);
        if !self.opts.fuse {
            let [g0, g1] = grad;
            self.half_mse_grad(n, pred[0], target, g0, metrics, slots[0]);
            self.half_mse_grad(n, pred[1], target, g1, metrics, slots[1]);
            return;
        }
        // The target: given, or formed in this pass by the held-back combine that writes it.
        let held = self.take_target_for(&target.raw, n);
        let mut w = vec![u32_of(n, "n"), u32_of(slots[0], "slot"), u32_of(slots[1], "slot")];
        let mut spec = self.reduce_spec().to_vec();
        let mut bufs = vec![
            (1, Access::Read, &pred[0].raw),
            (3, Access::Read, &pred[1].raw),
            (5, Access::ReadWrite, &grad[0].raw),
            (6, Access::ReadWrite, &metrics.raw),
            (7, Access::ReadWrite, &grad[1].raw),
        ];
        match &held {
            Some(t) => {
                w.extend(t.words());
                spec.extend(t.spec());
                bufs.extend(t.bindings());
            }
            None => {
                w.extend([0; 5]);
                bufs.push((2, Access::Read, &target.raw));
            }
        }
        // Held back: the step's soft losses may join it (`held.rs`).
        self.hold(HeldDispatch {
            shader: "reduce.wgsl",
            entry: "half_mse_grad_pair",
            spec,
            params: words(&w).to_vec(),
            bufs: bufs.into_iter().map(|(b, a, r)| (b, a, r.clone())).collect(),
            groups: (1, 1, 1),
            join: Join::SoftLosses { metrics: metrics.raw.id, slots },
        });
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
            words(&w),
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
        let ins = [&head.raw, &eps.raw, &a.raw, &g_a.raw, &g_logp.raw];
        if self.tanh_backward_in_sum(&TanhBackward { rows, act_dim, ins, d_head: &d_head.raw }) {
            return;
        }
        let w = [u32_of(rows, "rows"), u32_of(act_dim, "act_dim"), 0, 0];
        self.dispatch(
            "policy.wgsl",
            "tanh_gaussian_backward",
            &[("WG", 64u32.into())],
            words(&w),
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

    fn soft_value_target(&self, n: usize, q1: &GpuBuf, q2: &GpuBuf, logp: &GpuBuf, alpha: &GpuBuf, out: &mut GpuBuf) {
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

    fn value_loss_grad(
        &self,
        n: usize,
        pred: &GpuBuf,
        soft: (&GpuBuf, &GpuBuf, &GpuBuf, &GpuBuf),
        target: &mut GpuBuf,
        grad: &mut GpuBuf,
        metrics: &mut GpuBuf,
        slot: usize,
    ) {
        if !self.opts.fuse {
            let (q1, q2, logp, alpha) = soft;
            self.soft_value_target(n, q1, q2, logp, alpha, target);
            self.half_mse_grad(n, pred, target, grad, metrics, slot);
            return;
        }
        self.soft_losses(n, soft, Some((pred, target, grad, slot)), None, metrics);
    }

    fn value_and_policy_loss_grad(
        &self,
        n: usize,
        pred: &GpuBuf,
        soft: (&GpuBuf, &GpuBuf, &GpuBuf, &GpuBuf),
        (target, grad): (&mut GpuBuf, &mut GpuBuf),
        (g_q1, g_q2, g_logp): (&mut GpuBuf, &mut GpuBuf, &mut GpuBuf),
        metrics: &mut GpuBuf,
        slots: [usize; 2],
    ) {
        if !self.opts.fuse {
            let (q1, q2, logp, alpha) = soft;
            self.value_loss_grad(n, pred, soft, target, grad, metrics, slots[0]);
            self.policy_loss_grad(n, q1, q2, logp, alpha, g_q1, g_q2, g_logp, metrics, slots[1]);
            return;
        }
        self.soft_losses(n, soft, Some((pred, target, grad, slots[0])), Some((g_q1, g_q2, g_logp, slots[1])), metrics);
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
        self.soft_losses(n, (q1, q2, logp, alpha), None, Some((g_q1, g_q2, g_logp, slot)), metrics);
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
        let bufs = [&logp.raw, &alpha.raw, &metrics.raw, &g_log_alpha.raw];
        if n > 0 && self.alpha_beside_soft_losses(n, bufs, target_entropy, slot) {
            return;
        }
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
        sets: &[(&GpuBuf, usize)],
        s2: &GpuBuf,
        r: &GpuBuf,
        d: &GpuBuf,
        gamma: f32,
        rows: usize,
        y: &mut GpuBuf,
    ) {
        assert!(!sets.is_empty(), "averaged_value_target: no parameter sets");
        assert_eq!(net.out_dim(), 1, "a value network has one output");
        assert!(rows <= r.raw.len && rows <= d.raw.len && rows <= y.raw.len, "averaged_value_target: rows");
        // All K forwards in one dispatch, then the per-row mean in set order.
        let raws: Vec<(&Raw, usize)> = sets.iter().map(|&(p, off)| (&p.raw, off)).collect();
        let part = self.scratch(5, sets.len() * rows);
        if self.mlp_sets(net, &raws, &s2.raw, rows, &part) {
            let (r, d, y) = (r.raw.clone(), d.raw.clone(), y.raw.clone());
            self.combine_target(HeldTarget { rows, sets: sets.len(), gamma, part, r, d, soft: None, y });
            return;
        }
        let acc = self.scratch(0, rows);
        for (k, &(p, off)) in sets.iter().enumerate() {
            self.mlp(net, (&p.raw, off), &s2.raw, rows, &acc, k > 0, 1);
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
        sets: &[[(&GpuBuf, usize); 2]],
        s2a2: &GpuBuf,
        logp2: &GpuBuf,
        alpha: &GpuBuf,
        r: &GpuBuf,
        d: &GpuBuf,
        gamma: f32,
        rows: usize,
        y: &mut GpuBuf,
    ) {
        assert!(!sets.is_empty(), "averaged_twin_q_target: no parameter sets");
        assert_eq!(net.out_dim(), 1, "a Q network has one output");
        assert!(rows <= r.raw.len && rows <= d.raw.len && rows <= y.raw.len && rows <= logp2.raw.len);
        // Both members of all K sets in one dispatch (set-major: 2s + m), then min, mean and the
        // entropy term per row.
        let raws: Vec<(&Raw, usize)> =
            sets.iter().flat_map(|[(p1, o1), (p2, o2)]| [(&p1.raw, *o1), (&p2.raw, *o2)]).collect();
        let part = self.scratch(5, 2 * sets.len() * rows);
        if self.mlp_sets(net, &raws, &s2a2.raw, rows, &part) {
            let (r, d, y) = (r.raw.clone(), d.raw.clone(), y.raw.clone());
            let soft = Some((logp2.raw.clone(), alpha.raw.clone()));
            self.combine_target(HeldTarget { rows, sets: sets.len(), gamma, part, r, d, soft, y });
            return;
        }
        let acc = self.scratch(0, rows);
        let q1 = self.scratch(1, rows);
        let q2 = self.scratch(2, rows);
        for (k, [(p1, o1), (p2, o2)]) in sets.iter().enumerate() {
            self.mlp(net, (&p1.raw, *o1), &s2a2.raw, rows, &q1, false, 3);
            self.mlp(net, (&p2.raw, *o2), &s2a2.raw, rows, &q2, false, 3);
            self.ew(
                "twin_min_acc",
                rows,
                k as u32,
                &[],
                &[(1, Access::Read, &q1), (2, Access::Read, &q2), (6, Access::ReadWrite, &acc)],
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
        assert!(g.raw.len >= n && m.raw.len >= n && v.raw.len >= n, "adam: buffer lengths");
        self.ew(
            "adam",
            n,
            0,
            &[h.beta1, h.beta2, h.one_minus_beta1, h.one_minus_beta2, h.eps, h.step_size, h.bias_c2_sqrt],
            &[
                (1, Access::Read, &g.raw),
                (6, Access::ReadWrite, &p.raw),
                (7, Access::ReadWrite, &m.raw),
                (8, Access::ReadWrite, &v.raw),
            ],
        );
    }

    fn adam_many(&self, sets: &mut [AdamSet<'_, Self>], h: AdamStep) {
        const MEMBERS: usize = 4;
        let fused = self.opts.fuse && self.ctx.limits.max_storage_buffers_per_shader_stage as usize >= 5 * MEMBERS;
        if !fused {
            for s in sets.iter_mut() {
                self.adam(s.p, s.g, s.m, s.v, h);
                if let Some((t, tau)) = s.polyak.as_mut() {
                    self.polyak(t, s.p, *tau);
                }
            }
            return;
        }
        for chunk in sets.chunks_mut(MEMBERS) {
            let mut head = vec![
                f(h.beta1),
                f(h.beta2),
                f(h.one_minus_beta1),
                f(h.one_minus_beta2),
                f(h.eps),
                f(h.step_size),
                f(h.bias_c2_sqrt),
                chunk.len() as u32,
            ];
            let (mut members, mut taus) = (vec![0u32; 4 * MEMBERS], vec![0u32; 4 * MEMBERS]);
            let mut bufs: Vec<(u32, Access, Raw)> = vec![];
            let mut wg = 0usize;
            for (j, s) in chunk.iter().enumerate() {
                let n = s.p.raw.len;
                assert!(s.g.raw.len >= n && s.m.raw.len >= n && s.v.raw.len >= n, "adam: buffer lengths");
                members[4 * j] = u32_of(wg, "workgroups");
                members[4 * j + 1] = u32_of(n, "n");
                let base = 1 + 5 * j as u32;
                bufs.push((base, Access::Read, s.g.raw.clone()));
                bufs.push((base + 1, Access::ReadWrite, s.p.raw.clone()));
                bufs.push((base + 2, Access::ReadWrite, s.m.raw.clone()));
                bufs.push((base + 3, Access::ReadWrite, s.v.raw.clone()));
                match &s.polyak {
                    Some((t, tau)) => {
                        // polyak's n = min(target, online): the update covers the target's prefix.
                        assert!(t.raw.len >= n, "adam_many: Polyak target shorter than its network");
                        members[4 * j + 2] = 1;
                        taus[4 * j] = f(*tau);
                        taus[4 * j + 1] = f(1.0 - *tau);
                        bufs.push((base + 4, Access::ReadWrite, t.raw.clone()));
                    }
                    None => bufs.push((base + 4, Access::ReadWrite, self.dummy(5 * j + 4))),
                }
                wg += n.div_ceil(256);
            }
            for j in chunk.len()..MEMBERS {
                let base = 1 + 5 * j as u32;
                bufs.push((base, Access::Read, chunk[0].g.raw.clone()));
                for k in 1..5 {
                    bufs.push((base + k, Access::ReadWrite, self.dummy(5 * j + k as usize)));
                }
            }
            head.extend_from_slice(&members);
            head.extend_from_slice(&taus);
            if wg == 0 {
                continue;
            }
            let groups =
                crate::gpu::grid_1d(u32_of(wg, "workgroups"), self.ctx.limits.max_compute_workgroups_per_dimension);
            // Held back: exp of a member's new parameters (the learned α) and the next step's
            // minibatch may join it (`held.rs`).
            let mut polyak = [false; MEMBERS];
            chunk.iter().enumerate().for_each(|(j, s)| polyak[j] = s.polyak.is_some());
            let join = Join::Adam {
                members: chunk.iter().map(|s| (s.p.raw.id, s.p.raw.len)).collect(),
                exp: true,
                workgroups: u32_of(wg, "workgroups"),
                polyak,
            };
            let spec = vec![("WG", 256u32.into())];
            let params = words(&head).to_vec();
            self.hold(HeldDispatch { shader: "adam.wgsl", entry: "adam_many", spec, params, bufs, groups, join });
        }
    }

    fn polyak(&self, target: &mut GpuBuf, online: &GpuBuf, tau: f32) {
        let n = target.raw.len.min(online.raw.len);
        self.ew(
            "polyak",
            n,
            0,
            &[tau, 1.0 - tau],
            &[(1, Access::Read, &online.raw), (6, Access::ReadWrite, &target.raw)],
        );
    }
}

#[cfg(test)]
mod tests {
    use super::{
        AUTO_TILES, Gemm, KGroups, Layouts, RETIRED_KNOBS, THIN_TILE, TUNE_KNOBS, Tune, WgpuOptions, check_knobs, knob,
        scratch_len, tune_summary, with_depth,
    };

    #[test]
    fn scratch_grows_to_a_power_of_two_within_the_largest_buffer() {
        assert_eq!(scratch_len(5, 1 << 20), 8);
        assert_eq!(scratch_len(8, 1 << 20), 8);
        // A limit that is not a power of two (drivers often report 2³² − 1 bytes): the
        // doubling stops at it, and a length at or above it is left as asked (its own check fails).
        let max = (u32::MAX / 4) as usize;
        assert_eq!(scratch_len(max / 2 + 7, max), max);
        assert_eq!(scratch_len(max + 1, max), max + 1);
        assert_eq!(scratch_len(usize::MAX, max), usize::MAX);
    }

    /// `ASAC_DENSE_BK` deepens a tiling where the device has the workgroup memory for it; where
    /// it has not, the tiling keeps its own depth and a note says so.
    #[test]
    fn a_staged_depth_that_does_not_fit_is_said() {
        let (big, small) = (
            ::wgpu::Limits::default(),
            ::wgpu::Limits { max_compute_workgroup_storage_size: 32_768, ..Default::default() },
        );
        let t = AUTO_TILES[0]; // 64 × 64, 16 deep: 64 deep needs 4 · 64 · (128 + 8) = 34 816 bytes
        assert_eq!(with_depth(t, ("ASAC_DENSE_BK", None), &small), (t, None));
        assert_eq!(with_depth(t, ("ASAC_DENSE_BK", Some(t.bk)), &small), (t, None));
        assert_eq!(with_depth(t, ("ASAC_DENSE_BK", Some(32)), &small).0.bk, 32);
        assert_eq!(
            with_depth(
                t,
                ("ASAC_DENSE_BK", Some(64)),
                &::wgpu::Limits { max_compute_workgroup_storage_size: 49_152, ..big }
            )
            .0
            .bk,
            64
        );
        let (kept, note) = with_depth(t, ("ASAC_DENSE_BK", Some(64)), &small);
        assert_eq!(kept, t);
        let note = note.expect("a note");
        assert!(note.contains("ASAC_DENSE_BK=64 does not fit the 64×64 tiling (34816 bytes"), "{note}");
        assert!(note.ends_with("its own depth, 16"), "{note}");
        // The thin tile (16 × 16, 256 invocations) stages up to 256 deep where it fits.
        assert_eq!(with_depth(THIN_TILE, ("ASAC_THIN_BK", Some(128)), &small).0.bk, 128);
        let (kept, note) = with_depth(THIN_TILE, ("ASAC_THIN_BK", Some(256)), &small);
        assert_eq!(kept, THIN_TILE);
        assert!(note.expect("a note").starts_with("ASAC_THIN_BK=256 does not fit the 16×16 tiling"));
        let h200 = ::wgpu::Limits { max_compute_workgroup_storage_size: 49_152, ..big };
        assert_eq!(with_depth(THIN_TILE, ("ASAC_THIN_BK", Some(256)), &h200).0.bk, 256);
    }

    /// The layout knobs (`=0` off, `=1` on) set their layout (and the subgroup tail) in the
    /// options the backend runs with, and leave everything else as given.
    #[test]
    fn layout_knobs_apply_to_the_options() {
        let on = WgpuOptions::default();
        assert_eq!(Tune::default().apply(on), on);
        let set = |v: bool| Tune {
            dense_av: Some(v),
            dense_bv: Some(v),
            dense_dw: Some(v),
            dense_pad: Some(v),
            mlp_quad: Some(v),
            mlp_pad: Some(v),
            mlp_wt: Some(v),
            mlp_wv: Some(v),
            mlp_hsk: Some(v),
            mlp_sw: Some(v),
            subgroups: Some(v),
            ..Tune::default()
        };
        let off = WgpuOptions {
            mlp_quad: false,
            mlp_pad: false,
            mlp_warp_tile: false,
            mlp_vec_stage: false,
            mlp_head_skew: false,
            mlp_tile_switch: false,
            dense_layouts: Layouts::NONE,
            subgroups: false,
            ..on
        };
        assert_eq!(set(false).apply(on), off);
        let all = WgpuOptions {
            mlp_quad: true,
            mlp_pad: true,
            mlp_warp_tile: true,
            mlp_vec_stage: true,
            mlp_head_skew: true,
            mlp_tile_switch: true,
            dense_layouts: Layouts::ALL,
            subgroups: true,
            ..on
        };
        assert_eq!(set(true).apply(off), all);
        let pad = Tune { dense_pad: Some(false), ..Tune::default() };
        assert_eq!(pad.apply(on).dense_layouts, Layouts { pad: false, ..on.dense_layouts });
        // The layouts off by default (measured slower, benches/NOTES.md session 11) turn on.
        let av = Tune { dense_av: Some(true), mlp_quad: Some(true), ..Tune::default() };
        assert!(!on.dense_layouts.adjacent_rows && !on.mlp_quad);
        assert!(av.apply(on).dense_layouts.adjacent_rows && av.apply(on).mlp_quad);
        // The k-split: from k = 1 024 by default, `ASAC_SPLIT_K=N` from k = N, `=0` never.
        assert_eq!(on.split_min_k, 1024);
        let split = |k| Tune { split_min_k: Some(k), ..Tune::default() };
        assert_eq!(split(2048).apply(on).split_min_k, 2048);
        assert_eq!(split(0).apply(on).split_min_k, u32::MAX);
        // The head join: off by default, `ASAC_HEAD_JOIN=1` on, `=0` off.
        assert!(!on.head_join);
        let head = |v| Tune { head_join: Some(v), ..Tune::default() };
        assert!(head(true).apply(on).head_join && !head(false).apply(head(true).apply(on)).head_join);
        // The k groups: `ASAC_KGROUPS=0|1|2` off, all, the thin products; 3 is refused.
        let env = |v: &'static str| move |k: &str| (k == "ASAC_KGROUPS").then(|| v.to_string());
        for (v, want) in [("0", KGroups::Off), ("1", KGroups::All), ("2", KGroups::Thin)] {
            let t = Tune { kgroups: knob(&env(v), "ASAC_KGROUPS").unwrap().map(KGroups::of_knob), ..Tune::default() };
            assert_eq!(t.apply(on).kgroups, want);
        }
        assert!(knob(&env("3"), "ASAC_KGROUPS").unwrap_err().contains("0, 1, 2"));
    }

    /// `KGroups::Thin` ranges a product by its shape alone: fewer than 16 rows or columns, its
    /// ones column not counted (the fused weight gradient has one, the unfused one does not).
    #[test]
    fn thin_kgroups_depend_on_the_shape_alone() {
        let thin = KGroups::Thin;
        let wg = |rows, inp, out| Gemm::weight_grad(rows, inp, out);
        assert!(thin.ranges(&wg(256, 256, 1)) && thin.ranges(&wg(256, 256, 6))); // the heads
        assert!(thin.ranges(&wg(256, 14, 256)) && thin.ranges(&wg(256, 15, 256).ones_column(0)));
        assert!(!thin.ranges(&wg(256, 256, 256)) && !thin.ranges(&wg(256, 16, 256).ones_column(0)));
        assert!(!thin.ranges(&Gemm::data_grad(256, 256, 256)) && thin.ranges(&Gemm::data_grad(256, 3, 256)));
        assert!(KGroups::All.ranges(&wg(256, 256, 256)) && !KGroups::Off.ranges(&wg(256, 256, 1)));
    }

    #[test]
    fn a_knob_that_is_not_a_number_is_an_error() {
        let env = |v: &'static str| move |k: &str| (k == "ASAC_DENSE_TILE").then(|| v.to_string());
        assert_eq!(check_knobs(env("32")), Ok(()));
        assert_eq!(check_knobs(|_| None), Ok(()));
        let e = check_knobs(env("big")).unwrap_err();
        assert!(e.starts_with("ASAC_DENSE_TILE=\"big\" is not a whole number"), "{e}");
        assert!(check_knobs(env("-1")).is_err());
    }

    /// A knob taken out is an error that says what became of it, whatever its value.
    #[test]
    fn a_retired_knob_is_an_error() {
        let env = |k0: &'static str| move |k: &str| (k == k0).then(|| "1".to_string());
        let e = check_knobs(env("ASAC_MLP_WIDE")).unwrap_err();
        assert!(e.starts_with("ASAC_MLP_WIDE is no longer a knob (the wide rule is the default"), "{e}");
        assert!(e.ends_with("unset it"), "{e}");
        for (k, _) in RETIRED_KNOBS {
            assert!(check_knobs(env(k)).is_err(), "{k}");
            assert!(!TUNE_KNOBS.contains(&k), "{k} is both a knob and retired");
        }
    }

    /// A whole number that the knob does not take (one its planner would pass over) is an
    /// error too, naming the values it takes.
    #[test]
    fn a_knob_value_it_does_not_take_is_an_error() {
        let env = |k0: &'static str, v: &'static str| move |k: &str| (k == k0).then(|| v.to_string());
        let e = check_knobs(env("ASAC_DENSE_TILE", "48")).unwrap_err();
        assert!(e.starts_with("ASAC_DENSE_TILE=\"48\" is not a value it takes: give one of 64, 32, 16"), "{e}");
        assert!(check_knobs(env("ASAC_MLP_BK", "8")).is_ok());
        assert!(check_knobs(env("ASAC_MLP_BK", "64")).is_err());
        assert!(check_knobs(env("ASAC_MLP_ROWS", "4")).is_ok());
        assert!(check_knobs(env("ASAC_MLP_ROWS", "5")).is_err());
        assert!(check_knobs(env("ASAC_DENSE_AV", "2")).is_err());
        assert!(check_knobs(env("ASAC_FUSED_MLP", "0")).is_ok());
        let e = check_knobs(env("ASAC_FIRST_SUBMIT", "0")).unwrap_err();
        assert!(e.contains("give one of 1 to 256"), "{e}");
        assert!(check_knobs(env("ASAC_FIRST_SUBMIT", "256")).is_ok());
        assert!(check_knobs(env("ASAC_SPLIT_K", "3000")).is_ok());
        // Every listed knob takes the value its reader treats as "off" or its default.
        for k in TUNE_KNOBS {
            let v = match k {
                "ASAC_DENSE_TILE" => "64",
                "ASAC_DENSE_BK" | "ASAC_THIN_BK" | "ASAC_MLP_ROWS" | "ASAC_MLP_BK" | "ASAC_FIRST_SUBMIT" => "16",
                _ => "1",
            };
            assert_eq!(check_knobs(env(k, v)), Ok(()), "{k}={v}");
        }
    }

    #[test]
    fn profile_mode_settings() {
        use crate::gpu::context::{ProfileMode, parse_profile_mode};
        assert_eq!(parse_profile_mode(None).unwrap(), None);
        assert_eq!(parse_profile_mode(Some("0")).unwrap(), None);
        assert_eq!(parse_profile_mode(Some("1")).unwrap(), Some(ProfileMode::Dispatch));
        assert_eq!(parse_profile_mode(Some("span")).unwrap(), Some(ProfileMode::Span));
        let e = parse_profile_mode(Some("spam")).unwrap_err().to_string();
        assert!(e.contains("ASAC_PROFILE=\"spam\" is not a setting"), "{e}");
    }

    #[test]
    fn tune_summary_names_the_knobs_set_in_order() {
        let env = |k: &str| match k {
            "ASAC_MLP_WT" => Some("0".to_string()),
            "ASAC_DENSE_TILE" => Some("32".to_string()),
            _ => None,
        };
        assert_eq!(tune_summary(env), "ASAC_DENSE_TILE=32 ASAC_MLP_WT=0");
        assert_eq!(tune_summary(|_| None), "");
    }

    /// Every knob `Tune::from_env` reads is listed, so that `name()` never hides one.
    #[test]
    fn every_knob_read_is_listed() {
        let src = include_str!("mod.rs");
        let read: Vec<&str> = src.split("num(\"").skip(1).filter_map(|r| r.split('"').next()).collect();
        assert!(read.len() >= TUNE_KNOBS.len(), "{read:?}");
        for k in read {
            assert!(TUNE_KNOBS.contains(&k), "{k} is read by Tune::from_env but not in TUNE_KNOBS");
        }
    }
}
