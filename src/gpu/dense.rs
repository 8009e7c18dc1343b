//! `shaders/dense.wgsl`: the fused dense-layer product
//! `C = act(alpha · A·Bᵀ + bias + beta · C)` over strided views, in a naive reference kernel and a
//! tiled one. [`Gemm`] describes the product (shapes, strides, offsets — in f32 elements, so whole
//! buffers are bound and views need no alignment), [`DenseOp`] records it against buffers.

use std::sync::Arc;

use crate::gpu::context::{GpuContext, GpuError, Result};
use crate::gpu::pipelines::{Access, Pipeline};
use crate::gpu::shaders::SpecValue;

/// The activation applied in the epilogue.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Activation {
    Identity,
    Relu,
}

impl Activation {
    fn code(self) -> u32 {
        match self {
            Activation::Identity => 0,
            Activation::Relu => 1,
        }
    }
}

/// Padding of `dense_tiled`'s staged tile rows, in floats (`TPAD`; a multiple of 4 keeps the
/// vec4 loads of `AV` / `BV` aligned).
pub const TILE_PAD: u32 = 4;

/// Tile shape of the tiled kernel: a `bm × bn` output tile per workgroup, `bk`-deep staged tiles,
/// a `tm × tn` register tile per invocation (so `(bn/tn) × (bm/tm)` invocations per k group;
/// `tm ≤ 8`, `tn ≤ 4`), `kg` k groups per workgroup (1, or [`KR`]: a ranged product's k ranges
/// summed at once, one per group; see [`Gemm::ranged`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Tiling {
    pub bm: u32,
    pub bn: u32,
    pub bk: u32,
    pub tm: u32,
    pub tn: u32,
    pub kg: u32,
}

impl Default for Tiling {
    fn default() -> Self {
        Self { bm: 64, bn: 64, bk: 16, tm: 4, tn: 4, kg: 1 }
    }
}

impl Tiling {
    /// Invocations per k group (the workgroup has `kg` of them).
    pub fn threads(&self) -> u32 {
        (self.bm / self.tm) * (self.bn / self.tn)
    }

    /// Whether `dense_tiled` gives each invocation adjacent rows, read together (`AV`): at
    /// `tm` 2, 4 or 8 with `bm` a multiple of 4 (the A tile is then an array of vec4s).
    pub fn adjacent_rows(&self) -> bool {
        matches!(self.tm, 2 | 4 | 8) && self.bm.is_multiple_of(4)
    }

    /// Whether each invocation's columns are adjacent, read as one vec4 (`BV`): at `tn` 4
    /// (`bn` is then a multiple of 4).
    pub fn adjacent_cols(&self) -> bool {
        self.tn == 4
    }

    /// Whether a warp is 8 × 4 invocations (`DW`): the workgroup is a multiple of 8 invocations
    /// wide and of 4 high.
    pub fn warp_tiles(&self) -> bool {
        (self.bn / self.tn).is_multiple_of(8) && (self.bm / self.tm).is_multiple_of(4)
    }

    /// The rows of job `g`'s output tile in a `DUAL` dispatch on this tiling: `bm`, or with k
    /// groups `kg · bm` for a job of one k range, whose groups then sum `kg` row tiles of it, one
    /// each (`dense.wgsl` `spread`: a head's data gradient, k = its outputs, beside its weight
    /// gradient's 8 ranges). The grid's tiles per job follow from it.
    pub fn job_rows(&self, g: &Gemm) -> u32 {
        if self.kg > 1 && k_range_count(g.k, g.is_ranged()) == 1 { self.kg * self.bm } else { self.bm }
    }

    /// Workgroup memory of the staged tiles: A and B, `bk` deep, rows padded by `TILE_PAD`, one
    /// pair per k group.
    pub fn workgroup_bytes(&self) -> u32 {
        4 * self.kg * self.bk * (self.bm + self.bn + 2 * TILE_PAD)
    }

    /// That the kernel can run this tiling on a device of `limits`.
    pub fn check(&self, limits: &wgpu::Limits) -> Result<()> {
        let t = self;
        // The kernel keeps the register tile in eight vec4 accumulators (shaders/dense.wgsl).
        let ok = t.tm > 0
            && t.tn > 0
            && t.tm <= 8
            && t.tn <= 4
            && t.bk > 0
            && t.bm.is_multiple_of(t.tm)
            && t.bn.is_multiple_of(t.tn)
            && t.bm >= t.tm
            && t.bn >= t.tn
            && (t.kg == 1 || t.kg == KR)
            && t.threads() * t.kg <= limits.max_compute_invocations_per_workgroup
            && t.bn / t.tn <= limits.max_compute_workgroup_size_x
            && t.bm / t.tm <= limits.max_compute_workgroup_size_y
            && t.kg <= limits.max_compute_workgroup_size_z
            // The partial sums of one group at least fit the B tiles' memory (unpadded).
            && (t.kg == 1 || t.threads() * t.tm * 4 <= t.kg * t.bk * t.bn)
            && t.workgroup_bytes() <= limits.max_compute_workgroup_storage_size
            // Each invocation stages at most sixteen elements of each tile (four vec4 in flight).
            && t.bm * t.bk <= 16 * t.threads()
            && t.bn * t.bk <= 16 * t.threads();
        if ok {
            Ok(())
        } else {
            Err(GpuError::Invalid(format!("dense tiling {t:?} is invalid or exceeds the device limits")))
        }
    }
}

/// The shared-memory layouts `dense_tiled` may use where a tiling allows them (session 8 of
/// `benches/NOTES.md`). None changes a value: every output is the same one accumulator summing k
/// in order. `DEFAULT` is what the backend runs; the others exist so A/Bs
/// (`ASAC_DENSE_AV/BV/DW/PAD=0|1`) and tests can run every layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Layouts {
    /// Adjacent register rows, one load per k (`AV`, where `Tiling::adjacent_rows`).
    pub adjacent_rows: bool,
    /// Adjacent register columns, one vec4 per k (`BV`, where `Tiling::adjacent_cols`).
    pub adjacent_cols: bool,
    /// Warps of 8 × 4 invocations (`DW`, where `Tiling::warp_tiles`).
    pub warp_tiles: bool,
    /// Staged tile rows padded by `TILE_PAD` floats (`TPAD`).
    pub pad: bool,
}

impl Layouts {
    pub const ALL: Self = Self { adjacent_rows: true, adjacent_cols: true, warp_tiles: true, pad: true };
    /// The backend's: all but adjacent register rows, which measured slower on an H200 (turning
    /// them off: +1.6 % at K = 10, batch 256, +1.2 % at 1 024; benches/NOTES.md session 11).
    pub const DEFAULT: Self = Self { adjacent_rows: false, ..Self::ALL };
    /// The layouts of the kernel before session 8: strided register tiles, TX-major warps, no padding.
    pub const NONE: Self = Self { adjacent_rows: false, adjacent_cols: false, warp_tiles: false, pad: false };
}

/// The tilings the backend's automatic choice picks from, largest first (256, 256, 256 and 128
/// invocations; every invocation a full vec4 of columns).
pub const AUTO_TILES: [Tiling; 4] = [
    Tiling { bm: 64, bn: 64, bk: 16, tm: 4, tn: 4, kg: 1 },
    Tiling { bm: 32, bn: 64, bk: 16, tm: 2, tn: 4, kg: 1 },
    Tiling { bm: 16, bn: 64, bk: 16, tm: 1, tn: 4, kg: 1 },
    Tiling { bm: 16, bn: 32, bk: 16, tm: 1, tn: 4, kg: 1 },
];
/// The k ranges of a ranged product ([`Gemm::ranged`]; `dense.wgsl`'s `KR`).
pub const KR: u32 = 8;
/// The shortest k a ranged product sums in ranges (`KR_MIN_K`).
pub const KR_MIN_K: u32 = 64;
/// The k-group form of the smallest automatic tiling, for ranged products (`WgpuOptions::kgroups`):
/// the same 16 × 32 output tile, each of [`KR`] groups of 32 invocations summing one k range into
/// 4 × 4 outputs apiece — at batch 256 a 32-deep chain of 16 accumulators per invocation instead of
/// a 256-deep chain of 4 (benches/NOTES.md session 22; the probe's 16 × 32, G = 8 form).
pub const KGROUP_TILE: Tiling = Tiling { bm: 16, bn: 32, bk: 16, tm: 4, tn: 4, kg: KR };
/// The k-group forms of the two middle automatic tilings (`WgpuOptions::kgroup_wide`): 16 × 64
/// and 32 × 64 output tiles, 4 × 4 outputs per invocation, 8 deep (the staged tiles of eight
/// groups fit 27 KiB); the partial sums reach group 0 a few groups at a time.
pub const KGROUP_WIDE_TILES: [Tiling; 2] =
    [Tiling { bm: 16, bn: 64, bk: 8, tm: 4, tn: 4, kg: KR }, Tiling { bm: 32, bn: 64, bk: 8, tm: 4, tn: 4, kg: KR }];
/// The k-group form of [`THIN_TILE`], for ranged products: an 8 × 16 output tile, one output per
/// invocation (as the summed pair needs), each of [`KR`] groups of 128 invocations summing one
/// k range — the input layers' weight gradients (k = the batch) and the critics' summed action
/// gradient, whose grids at batch 256 are 16–32 workgroups, each a 256-deep chain per output.
pub const THIN_KGROUP_TILE: Tiling = Tiling { bm: 8, bn: 16, bk: 32, tm: 1, tn: 1, kg: KR };

/// The k ranges a product of `k` is summed in, in order: `[0, k)` alone unless `ranged` and
/// k ≥ [`KR_MIN_K`], else [`KR`] ranges of ⌈k / KR⌉ (the last shorter). Each range is summed in
/// k order from 0 and the range sums are added in range order (`dense.wgsl`, "Ranged k order").
pub fn k_ranges(k: u32, ranged: bool) -> Vec<std::ops::Range<u32>> {
    let n = k_range_count(k, ranged);
    let kr = k.div_ceil(n.max(1));
    (0..n).map(|r| (r * kr).min(k)..((r + 1) * kr).min(k)).collect()
}

/// How many of [`k_ranges`] there are (1 or [`KR`]), without building them: the backend asks
/// for every product it records.
pub fn k_range_count(k: u32, ranged: bool) -> u32 {
    if ranged && k >= KR_MIN_K { KR } else { 1 }
}

/// Workgroups a dense dispatch should have at least (about one per SM of a large GPU).
pub const AUTO_TARGET_WG: u32 = 128;

/// The automatic tiling of a dispatch whose grid has `workgroups(t)` workgroups at tiling `t`:
/// the largest of [`AUTO_TILES`] that still gives [`AUTO_TARGET_WG`] (at batch 256 a 64×64 tile
/// leaves most of a large GPU idle), the smallest otherwise.
pub fn auto_tiling(workgroups: impl Fn(&Tiling) -> u32) -> Tiling {
    *AUTO_TILES.iter().find(|t| workgroups(t) >= AUTO_TARGET_WG).unwrap_or(&AUTO_TILES[AUTO_TILES.len() - 1])
}

/// The tiling of thin products (an output dimension below 16, k ≥ [`THIN_MIN_K`]: weight
/// gradients of the input layers and of the heads, the action gradient): one output per
/// invocation, but k staged 32 deep through workgroup memory by the whole workgroup instead of
/// one dependent global load chain per output (the naive kernel). 32 deep since session 21: on an
/// H200 it was +1.0 % per step at batch 256 over 64 deep (the heads' data gradients, k = 1, share
/// their dispatch and pad k to the staged depth), 128 and 256 deep were 5 % and 20–35 % slower.
pub const THIN_TILE: Tiling = Tiling { bm: 16, bn: 16, bk: 32, tm: 1, tn: 1, kg: 1 };
/// The thin tiling of a k-split product's ranges ([`auto_split`]): 64 deep (as timed in session 21;
/// its ranges are ≥ 256 deep and share their dispatch with no padded job).
pub const SPLIT_THIN_TILE: Tiling = Tiling { bk: 64, ..THIN_TILE };
/// The shortest k a thin product is tiled at (below it the naive kernel).
pub const THIN_MIN_K: u32 = 32;
/// A product with fewer rows or columns than this is thin: it runs [`THIN_TILE`] (or, split,
/// [`SPLIT_THIN_TILE`]), and with the backend's thin k groups it sums in ranges.
pub const THIN_BELOW: u32 = 16;

/// Whether a product of `m × n` outputs is thin ([`THIN_BELOW`]).
pub fn is_thin(m: u32, n: u32) -> bool {
    m < THIN_BELOW || n < THIN_BELOW
}

/// The shortest k from which splitting a weight gradient pays (batch 1 024 on; the analysis in
/// benches/NOTES.md session 12, timed in session 21: +18 % at batch 1 024, +84 % at 4 096 on an
/// H200; splitting at 256 was 17 % slower). The backend's default `WgpuOptions::split_min_k`;
/// `ASAC_SPLIT_K` overrides it.
pub const SPLIT_MIN_K: u32 = 1024;
/// The shortest k range [`auto_split`] gives a workgroup.
pub const SPLIT_MIN_RANGE: u32 = 256;

/// Whether to split a product's k into ranges ([`DenseKernel::Split`]), and how: `None` below
/// `min_k` (the backend's `split_min_k`, e.g. [`SPLIT_MIN_K`]) or where fewer than two ranges would do;
/// else the tiling (64 × 64, or [`SPLIT_THIN_TILE`] when an output dimension is below 16) and enough
/// ranges of at least [`SPLIT_MIN_RANGE`] (`min_k / 4` if smaller) to give about twice
/// [`AUTO_TARGET_WG`] workgroups.
/// A function of the shapes alone, so the same product is always summed the same way.
///
/// Why: a weight gradient's k is the batch, its output only out × (in + 1). At batch 4 096
/// the 256 × 257 hidden-layer gradient is 80 tiles of 16 × 64 (the only tiling with enough
/// workgroups), each a 4 096-deep chain at one load per multiply-add per column; split, it is
/// 20 tiles of 64 × 64 (16 multiply-adds per two loads) × 13 ranges, plus one small pass.
pub fn auto_split(m: u32, n: u32, k: u32, min_k: u32) -> Option<(Tiling, u32)> {
    if k < min_k.max(2) || m == 0 || n == 0 {
        return None;
    }
    let t = if is_thin(m, n) { SPLIT_THIN_TILE } else { AUTO_TILES[0] };
    let tiles = m.div_ceil(t.bm) * n.div_ceil(t.bn);
    // (A quarter of min_k below the default, so that tests can split small products.)
    let min_range = (min_k / 4).clamp(1, SPLIT_MIN_RANGE);
    let ranges = (2 * AUTO_TARGET_WG).div_ceil(tiles).min(k / min_range);
    (ranges >= 2).then_some((t, ranges))
}

/// Which kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DenseKernel {
    /// One invocation per output element.
    Naive,
    /// Workgroup-memory and register tiling.
    Tiled(Tiling),
    /// k split into (about) this many ranges, each summed by its own workgroups on the tiling,
    /// then the ranges added in order by a second dispatch ([`SplitPlan`]; a different
    /// summation order from the others).
    Split(Tiling, u32),
}

const NAIVE_WG: (u32, u32) = (16, 16);

/// The uniform block of `dense.wgsl` (`DenseParams`).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Gemm {
    pub m: u32,
    pub n: u32,
    pub k: u32,
    /// bit 0: add `bias[bias_off + n]`; bit 1: accumulate `beta · C`; bit 2: zero where the
    /// mask input `x[mask_off + m·c_sm + n·c_sn]` is not `> 0` (NaN included); bit 6: the
    /// ranged k order ([`Gemm::ranged`]; the plan's `RANGED`).
    pub flags: u32,
    pub a_off: u32,
    pub a_sm: u32,
    pub a_sk: u32,
    pub b_off: u32,
    pub b_sn: u32,
    pub b_sk: u32,
    pub c_off: u32,
    pub c_sm: u32,
    pub c_sn: u32,
    pub bias_off: u32,
    pub alpha: f32,
    pub beta: f32,
    /// First element of the ReLU mask input (flag bit 2).
    pub mask_off: u32,
    /// Flag bit 3 ("ones column", the fused bias gradient): the last column `n − 1` of B is a
    /// virtual column of ones (B's buffer is read only for `n < self.n − 1`), and output column
    /// `n − 1` is stored at `c[ones_off + m]` instead of its strided place. With the weight
    /// gradient this yields `db = Σ_rows dy` beside `dW`, summed in row order exactly as a
    /// separate column sum (`a·1 = a`).
    pub ones_off: u32,
    /// A k-split product's passes (see [`SplitPlan`]): the first pass's k per range, or the
    /// second pass's number of ranges; 0 otherwise.
    pub split_k: u32,
    /// The first pass of a k-split product: tile rows per range (grid y = range · split_rows +
    /// tile row); 0 otherwise.
    pub split_rows: u32,
}

impl Gemm {
    /// The layer forward `Y[batch×out] = X[batch×in] · W[out×in]ᵀ` (then `.bias(..)`).
    pub fn forward(batch: u32, inp: u32, out: u32) -> Self {
        Self::plain(batch, out, inp, (inp, 1), (inp, 1), (out, 1))
    }

    /// The data gradient `dX[batch×in] = dY[batch×out] · W[out×in]`.
    pub fn data_grad(batch: u32, inp: u32, out: u32) -> Self {
        Self::plain(batch, inp, out, (out, 1), (1, inp), (inp, 1))
    }

    /// The weight gradient `dW[out×in] = dY[batch×out]ᵀ · X[batch×in]`.
    pub fn weight_grad(batch: u32, inp: u32, out: u32) -> Self {
        Self::plain(out, inp, batch, (1, out), (1, inp), (inp, 1))
    }

    /// `C[m×n] = Σ_k A(m,k)·B(n,k)` with the given (row, k) strides of A, (col, k) strides of B and
    /// (row, col) strides of C.
    pub fn plain(m: u32, n: u32, k: u32, a: (u32, u32), b: (u32, u32), c: (u32, u32)) -> Self {
        Self {
            m,
            n,
            k,
            flags: 0,
            a_off: 0,
            a_sm: a.0,
            a_sk: a.1,
            b_off: 0,
            b_sn: b.0,
            b_sk: b.1,
            c_off: 0,
            c_sm: c.0,
            c_sn: c.1,
            bias_off: 0,
            alpha: 1.0,
            beta: 0.0,
            mask_off: 0,
            ones_off: 0,
            split_k: 0,
            split_rows: 0,
        }
    }

    /// Element offsets of A, B and C in their buffers.
    pub fn offsets(mut self, a: u32, b: u32, c: u32) -> Self {
        self.a_off = a;
        self.b_off = b;
        self.c_off = c;
        self
    }

    /// Add `bias[off + n]` to column n.
    pub fn bias(mut self, off: u32) -> Self {
        self.flags |= 1;
        self.bias_off = off;
        self
    }

    /// `C = … + beta · C`.
    pub fn accumulate(mut self, beta: f32) -> Self {
        self.flags |= 2;
        self.beta = beta;
        self
    }

    pub fn alpha(mut self, alpha: f32) -> Self {
        self.alpha = alpha;
        self
    }

    /// Zero the outputs where `x[mask_off + m·c_sm + n·c_sn]` is not `> 0` (bound as the mask
    /// buffer).
    pub fn relu_mask(mut self, mask_off: u32) -> Self {
        self.flags |= 4;
        self.mask_off = mask_off;
        self
    }

    /// Append the bias gradient to a weight gradient: `n` grows by one virtual column of ones
    /// whose outputs `Σ_k A(m, k)` go to `c[off + m]` (see [`Gemm::ones_off`]).
    pub fn ones_column(mut self, off: u32) -> Self {
        self.flags |= 8;
        self.n += 1;
        self.ones_off = off;
        self
    }

    /// Flag bit 6: sum k in [`k_ranges`] (the range sums added in order) instead of one
    /// accumulator in k order. The backend sets it on the backward products with
    /// `WgpuOptions::kgroups`; a k-split's first pass drops it (its ranges are its own).
    pub fn ranged(mut self) -> Self {
        self.flags |= 64;
        self
    }

    pub fn is_ranged(&self) -> bool {
        self.flags & 64 != 0
    }

    pub fn has_ones(&self) -> bool {
        self.flags & 8 != 0
    }

    pub fn has_mask(&self) -> bool {
        self.flags & 4 != 0
    }

    pub fn has_bias(&self) -> bool {
        self.flags & 1 != 0
    }

    /// One past the largest element index each operand touches: (A, B, C, bias).
    pub fn extents(&self) -> (u64, u64, u64, u64) {
        let last = |off: u32, r: u32, sr: u32, c: u32, sc: u32| {
            if r == 0 || c == 0 { 0 } else { off as u64 + (r as u64 - 1) * sr as u64 + (c as u64 - 1) * sc as u64 + 1 }
        };
        // With the ones column, B and the strided C cover n − 1 columns; column n − 1 lands at
        // c[ones_off + m].
        let nr = if self.has_ones() { self.n.saturating_sub(1) } else { self.n };
        let c_strided = last(self.c_off, self.m, self.c_sm, nr, self.c_sn);
        let c_ones = if self.has_ones() && self.m > 0 { self.ones_off as u64 + self.m as u64 } else { 0 };
        (
            last(self.a_off, self.m, self.a_sm, self.k, self.a_sk),
            last(self.b_off, nr, self.b_sn, self.k, self.b_sk),
            c_strided.max(c_ones),
            if self.has_bias() { self.bias_off as u64 + self.n as u64 } else { 0 },
        )
    }

    /// The CPU reference in f64 (tests): `C` given its prior contents (`mask` is read only
    /// with the mask flag).
    pub fn reference(&self, act: Activation, a: &[f32], b: &[f32], bias: &[f32], mask: &[f32], c: &mut [f32]) {
        for mm in 0..self.m as usize {
            for nn in 0..self.n as usize {
                let mut s = 0.0f64;
                let ones = self.has_ones() && nn + 1 == self.n as usize;
                for kk in 0..self.k as usize {
                    let av = a[self.a_off as usize + mm * self.a_sm as usize + kk * self.a_sk as usize];
                    let bv = if ones {
                        1.0
                    } else {
                        b[self.b_off as usize + nn * self.b_sn as usize + kk * self.b_sk as usize]
                    };
                    s += av as f64 * bv as f64;
                }
                let ci = if ones {
                    self.ones_off as usize + mm
                } else {
                    self.c_off as usize + mm * self.c_sm as usize + nn * self.c_sn as usize
                };
                let mut v = self.alpha as f64 * s;
                if self.has_bias() {
                    v += bias[self.bias_off as usize + nn] as f64;
                }
                if self.flags & 2 != 0 {
                    v += self.beta as f64 * c[ci] as f64;
                }
                if act == Activation::Relu {
                    v = v.max(0.0);
                }
                let mi = self.mask_off as usize + mm * self.c_sm as usize + nn * self.c_sn as usize;
                // Not `<= 0`: a NaN input masks out too, as in the CPU backend.
                #[allow(clippy::neg_cmp_op_on_partial_ord)]
                if self.has_mask() && !(mask[mi] > 0.0) {
                    v = 0.0;
                }
                c[ci] = v as f32;
            }
        }
    }
}

/// The pipeline entry point, specialisation and dispatch grid of a product: a pure function of
/// the kernel choice, the activation and the shapes.
pub struct DensePlan {
    pub entry: &'static str,
    pub spec: Vec<(&'static str, SpecValue)>,
    pub groups: (u32, u32, u32),
}

impl DensePlan {
    /// The plan with every layout the tiling allows (`Layouts::ALL`).
    pub fn new(limits: &wgpu::Limits, kernel: DenseKernel, act: Activation, gemm: &Gemm) -> Result<Self> {
        Self::with_layouts(limits, kernel, Layouts::ALL, act, gemm)
    }

    pub fn with_layouts(
        limits: &wgpu::Limits,
        kernel: DenseKernel,
        layouts: Layouts,
        act: Activation,
        gemm: &Gemm,
    ) -> Result<Self> {
        let l = layouts;
        let (entry, spec, groups) = match kernel {
            DenseKernel::Naive => (
                "dense_naive",
                vec![
                    ("ACT", act.code().into()),
                    ("NX", NAIVE_WG.0.into()),
                    ("NY", NAIVE_WG.1.into()),
                    ("RANGED", u32::from(gemm.is_ranged()).into()),
                ],
                (gemm.n.div_ceil(NAIVE_WG.0), gemm.m.div_ceil(NAIVE_WG.1), 1),
            ),
            DenseKernel::Split(..) => {
                return Err(GpuError::Invalid("a k-split product is two dispatches: plan it with SplitPlan".into()));
            }
            DenseKernel::Tiled(t) => {
                t.check(limits)?;
                let spec: Vec<(&str, SpecValue)> = vec![
                    ("ACT", act.code().into()),
                    ("BM", t.bm.into()),
                    ("BN", t.bn.into()),
                    ("BK", t.bk.into()),
                    ("TM", t.tm.into()),
                    ("TN", t.tn.into()),
                    ("A_KC", u32::from(gemm.a_sk == 1 || gemm.a_sm != 1).into()),
                    ("B_KC", u32::from(gemm.b_sk == 1 || gemm.b_sn != 1).into()),
                    ("AV", u32::from(l.adjacent_rows && t.adjacent_rows()).into()),
                    ("BV", u32::from(l.adjacent_cols && t.adjacent_cols()).into()),
                    ("DW", u32::from(l.warp_tiles && t.warp_tiles()).into()),
                    ("TPAD", if l.pad { TILE_PAD } else { 0 }.into()),
                    ("RANGED", u32::from(gemm.is_ranged()).into()),
                    ("KG", t.kg.into()),
                ];
                ("dense_tiled", spec, (gemm.n.div_ceil(t.bn), gemm.m.div_ceil(t.bm), 1))
            }
        };
        let maxd = limits.max_compute_workgroups_per_dimension;
        if groups.0 > maxd || groups.1 > maxd {
            return Err(GpuError::Invalid(format!("dense grid {groups:?} exceeds {maxd} workgroups per dimension")));
        }
        Ok(Self { entry, spec, groups })
    }
}

/// The two dispatches of a k-split product ([`DenseKernel::Split`]; `dense.wgsl`'s k-split):
/// `partial` (`dense_tiled` with `KSPLIT`, on `partial_gemm`) stores range r's plain sums to
/// slab r of a scratch buffer bound as C (member 1's as C of member 1), then `sum`
/// (`dense_ksum`, on `sum_gemm`) reads that scratch as A (binding 1; member 1's at 6) and
/// writes C with the product's epilogue.
pub struct SplitPlan {
    pub partial: DensePlan,
    pub partial_gemm: Gemm,
    pub sum: DensePlan,
    /// (`sum_gemm.split_k` is the number of ranges: at most the number asked for, every range
    /// holding whole `bk` tiles.)
    pub sum_gemm: Gemm,
    /// Scratch f32 elements per member: ranges · m · n.
    pub scratch: u64,
}

/// `dense_ksum`'s workgroup size.
const KSUM_WG: u32 = 64;

impl SplitPlan {
    pub fn new(
        limits: &wgpu::Limits,
        t: Tiling,
        ranges: u32,
        layouts: Layouts,
        act: Activation,
        g: &Gemm,
    ) -> Result<Self> {
        if g.k == 0 || ranges == 0 {
            return Err(GpuError::Invalid(format!("k-split of a product with k = {} into {ranges} ranges", g.k)));
        }
        let k_per = g.k.div_ceil(ranges).next_multiple_of(t.bk);
        let ranges = g.k.div_ceil(k_per);
        let mut pg = *g;
        pg.flags &= 8; // the ones column still shapes B's loads; the epilogue is the second pass's
        pg.c_off = 0;
        (pg.c_sm, pg.c_sn) = (g.n, 1);
        pg.split_k = k_per;
        pg.split_rows = g.m.div_ceil(t.bm);
        let mut partial = DensePlan::with_layouts(limits, DenseKernel::Tiled(t), layouts, Activation::Identity, &pg)?;
        partial.spec.push(("KSPLIT", 1u32.into()));
        partial.groups.1 *= ranges;
        let mut sg = *g;
        sg.a_off = 0;
        sg.split_k = ranges;
        let outputs = g.m as u64 * g.n as u64;
        let sum = DensePlan {
            entry: "dense_ksum",
            spec: vec![("ACT", act.code().into())],
            groups: (u32::try_from(outputs.div_ceil(KSUM_WG as u64)).unwrap_or(u32::MAX), 1, 1),
        };
        let maxd = limits.max_compute_workgroups_per_dimension;
        if partial.groups.1 > maxd || sum.groups.0 > maxd || ranges as u64 * outputs > u32::MAX as u64 {
            return Err(GpuError::Invalid(format!(
                "k-split of {g:?} into {ranges} ranges exceeds the grid or index range"
            )));
        }
        Ok(Self { partial, partial_gemm: pg, sum, sum_gemm: sg, scratch: ranges as u64 * outputs })
    }
}

/// Check that every element `gemm` touches lies inside the bound buffers (sizes in f32 elements;
/// `bias` and `mask` are only checked when the flags use them).
pub fn check_extents(gemm: &Gemm, a: u64, b: u64, c: u64, bias: u64, mask: u64) -> Result<()> {
    let (ea, eb, ec, ebias) = gemm.extents();
    let emask = if gemm.has_mask() {
        let mut g = *gemm;
        g.c_off = g.mask_off;
        g.extents().2
    } else {
        0
    };
    for (what, need, have) in [("A", ea, a), ("B", eb, b), ("C", ec, c), ("bias", ebias, bias), ("mask", emask, mask)] {
        if need > have {
            return Err(GpuError::Invalid(format!(
                "dense {what}: needs {need} f32 elements, buffer holds {have} ({gemm:?})"
            )));
        }
    }
    Ok(())
}

/// One recorded product against fixed buffers: one dispatch, or two for a k-split product
/// (with its own scratch buffer).
pub struct DenseOp {
    stages: Vec<Stage>,
    pub gemm: Gemm,
}

struct Stage {
    pipeline: Arc<Pipeline>,
    bind: wgpu::BindGroup,
    groups: (u32, u32, u32),
    /// The explicit layout's uniform offset (`dense_ksum`), or none (an automatic layout).
    offsets: &'static [u32],
    _params: wgpu::Buffer,
}

impl DenseOp {
    /// Record `c = act(alpha·A·Bᵀ + bias + beta·c)·mask`. `bias` / `mask` may be `None` when
    /// `gemm` uses none. `c` must be a different buffer from all the others.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        ctx: &GpuContext,
        kernel: DenseKernel,
        layouts: Layouts,
        act: Activation,
        gemm: Gemm,
        a: &wgpu::Buffer,
        b: &wgpu::Buffer,
        bias: Option<&wgpu::Buffer>,
        c: &wgpu::Buffer,
        mask: Option<&wgpu::Buffer>,
    ) -> Result<Self> {
        let len = |b: Option<&wgpu::Buffer>| b.map_or(0, |b| b.size() / 4);
        check_extents(&gemm, len(Some(a)), len(Some(b)), len(Some(c)), len(bias), len(mask))?;
        // Unused optional operands are bound to A (read-only, never read).
        let bias = if gemm.has_bias() { bias.expect("checked above") } else { a };
        let mask = if gemm.has_mask() { mask.expect("checked above") } else { a };
        let stage = |plan: &DensePlan, g: &Gemm, bufs: [&wgpu::Buffer; 5]| -> Result<Stage> {
            let params = ctx.uniform_buffer("dense params", g)?;
            let [a, b, bias, c, mask] = bufs;
            let (pipeline, offsets): (_, &'static [u32]) = if plan.entry == "dense_ksum" {
                // dense_ksum reads no B: an explicit layout keeps the six bindings.
                let sig = [
                    (0, Access::UniformDynamic),
                    (1, Access::Read),
                    (2, Access::Read),
                    (3, Access::Read),
                    (4, Access::ReadWrite),
                    (5, Access::Read),
                ];
                (ctx.pipelines.get_explicit(ctx, "dense.wgsl", plan.entry, &plan.spec, &sig)?, &[0])
            } else {
                (ctx.pipelines.get(ctx, "dense.wgsl", plan.entry, &plan.spec)?, &[])
            };
            let bind = pipeline.bind(ctx, "dense", &[&params, a, b, bias, c, mask])?;
            Ok(Stage { pipeline, bind, groups: plan.groups, offsets, _params: params })
        };
        let stages = match kernel {
            DenseKernel::Split(t, ranges) => {
                let sp = SplitPlan::new(&ctx.limits, t, ranges, layouts, act, &gemm)?;
                let scratch = ctx.storage_buffer("dense k-split scratch", 4 * sp.scratch)?;
                vec![
                    stage(&sp.partial, &sp.partial_gemm, [a, b, bias, &scratch, mask])?,
                    stage(&sp.sum, &sp.sum_gemm, [&scratch, b, bias, c, mask])?,
                ]
            }
            _ => {
                let plan = DensePlan::with_layouts(&ctx.limits, kernel, layouts, act, &gemm)?;
                vec![stage(&plan, &gemm, [a, b, bias, c, mask])?]
            }
        };
        Ok(Self { stages, gemm })
    }

    pub fn encode(&self, pass: &mut wgpu::ComputePass<'_>) {
        for s in &self.stages {
            if s.groups.0 == 0 || s.groups.1 == 0 {
                continue;
            }
            pass.set_pipeline(&s.pipeline.pipeline);
            pass.set_bind_group(0, &s.bind, s.offsets);
            pass.dispatch_workgroups(s.groups.0, s.groups.1, s.groups.2);
        }
    }
}

/// Upload, run one product, read `C` back (tests and tools; blocks). `c0` is C's prior contents;
/// `bias` and `mask` may be empty when unused.
#[allow(clippy::too_many_arguments)]
pub fn dense_host(
    ctx: &GpuContext,
    kernel: DenseKernel,
    layouts: Layouts,
    act: Activation,
    gemm: Gemm,
    a: &[f32],
    b: &[f32],
    bias: &[f32],
    mask: &[f32],
    c0: &[f32],
) -> Result<Vec<f32>> {
    let ab = ctx.storage_buffer_init("dense A", a)?;
    let bb = ctx.storage_buffer_init("dense B", b)?;
    let biasb = ctx.storage_buffer_init("dense bias", bias)?;
    let maskb = ctx.storage_buffer_init("dense mask", mask)?;
    let cb = ctx.storage_buffer_init("dense C", c0)?;
    let opt = |v: &[f32], b| if v.is_empty() { None } else { Some(b) };
    let op = DenseOp::new(ctx, kernel, layouts, act, gemm, &ab, &bb, opt(bias, &biasb), &cb, opt(mask, &maskb))?;
    let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("dense") });
    {
        let mut pass =
            enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("dense"), timestamp_writes: None });
        op.encode(&mut pass);
    }
    ctx.submit_and_wait([enc.finish()])?;
    let mut v: Vec<f32> = ctx.read(&cb)?;
    v.truncate(c0.len());
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shaders' ranges (`shaders/ranges.wgsl`, included by dense.wgsl and reduce.wgsl) are
    /// the host's: the same constants, so `k_ranges` is the order the kernels sum in.
    #[test]
    fn shader_ranges_are_the_hosts() {
        let src = crate::gpu::shaders::raw("ranges.wgsl").expect("ranges.wgsl is in SHADERS");
        for (name, v) in [("KR", KR), ("KR_MIN_K", KR_MIN_K)] {
            let decl = format!("const {name}: u32 = {v}u;");
            assert!(src.contains(&decl), "shaders/ranges.wgsl should declare `{decl}` (src/gpu/dense.rs)");
        }
        for shader in ["dense.wgsl", "reduce.wgsl"] {
            let composed = crate::gpu::shaders::compose(shader, &[]).unwrap();
            assert!(composed.contains("fn range_count("), "{shader} includes ranges.wgsl");
        }
    }

    /// `k_ranges`: one range below KR_MIN_K or unranged; else KR ranges of ⌈k / KR⌉ covering k
    /// in order (the last ones may be short or empty).
    #[test]
    fn k_ranges_cover_k_in_order() {
        assert_eq!(k_ranges(256, false), vec![0..256]);
        assert_eq!(k_ranges(63, true), vec![0..63]);
        assert_eq!(k_range_count(63, true), 1);
        for k in [64u32, 70, 256, 1000, 1025] {
            let r = k_ranges(k, true);
            assert_eq!(r.len() as u32, KR);
            assert_eq!(k_range_count(k, true), KR);
            assert_eq!(r[0].start, 0);
            assert_eq!(r[r.len() - 1].end, k);
            assert!(r.windows(2).all(|w| w[0].end == w[1].start), "{k}: {r:?}");
            assert!(r.iter().all(|x| x.len() as u32 <= k.div_ceil(KR)), "{k}: {r:?}");
        }
    }
}
