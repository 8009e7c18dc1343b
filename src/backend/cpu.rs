//! The plain-Rust CPU backend: the readable oracle of every [`Backend`] op.
//!
//! Deterministic: every result is a pure function of the inputs (no thread count, no timing, no
//! allocation address enters any sum). With two cores a partner thread takes half of each large
//! product or elementwise pass, or one member of a paired op (`split2`, `both`); either way each
//! element is summed exactly as on one thread. The large GEMMs go to
//! `matrixmultiply::sgemm` (packed micro-kernels, runtime SIMD detection, reduction order fixed
//! by the shapes); thin products where one dimension is tiny (a value head with one output, the
//! input layer's data gradient) use straightforward loops instead, because a packed micro-kernel
//! wastes most of its tile on them. Which path runs is a function of the shapes alone.
//!
//! Elementwise epilogues (bias + activation, ReLU mask) run as separate passes over the GEMM
//! output; they are memory-bound on L2-resident data and cheap next to the GEMMs.

use std::cell::RefCell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard, OnceLock};

use super::partner::Partner;

use super::{Act, AdamStep, Backend, Capacity, LOG_STD_MAX, LOG_STD_MIN, Layer, MlpLayout, draws};

/// A CPU "device" buffer.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CpuBuf(pub Vec<f32>);

impl std::ops::Deref for CpuBuf {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        &self.0
    }
}
impl std::ops::DerefMut for CpuBuf {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.0
    }
}

/// A CPU index buffer.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CpuIdx(pub Vec<u32>);

/// The CPU backend. Stateless (scratch memory for the fused multi-layer ops is per thread), so
/// that the two members of a paired op can run on the two threads.
#[derive(Debug, Default)]
pub struct CpuBackend {
    _private: (),
}

thread_local! {
    /// Scratch memory of the fused multi-layer ops, one per thread that computes.
    static SCRATCH: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

impl CpuBackend {
    pub fn new() -> Self {
        Self::default()
    }
}

/// Products whose `out` (forward) dimension is at most this use row dot products instead of
/// `sgemm`.
const THIN: usize = 8;

// ----- GEMM ------------------------------------------------------------------------------------

/// `C[m×n] = A[m×k] · B[k×n]` with arbitrary strides (C overwritten).
#[allow(clippy::too_many_arguments)]
fn gemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &[f32],
    rsb: usize,
    csb: usize,
    c: &mut [f32],
    rsc: usize,
    csc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        for i in 0..m {
            for j in 0..n {
                c[i * rsc + j * csc] = 0.0;
            }
        }
        return;
    }
    assert!((m - 1) * rsa + (k - 1) * csa < a.len(), "gemm: A out of bounds");
    assert!((k - 1) * rsb + (n - 1) * csb < b.len(), "gemm: B out of bounds");
    assert!((m - 1) * rsc + (n - 1) * csc < c.len(), "gemm: C out of bounds");
    if m >= 2 * PAR_MIN_ROWS
        && rsc >= n * csc
        && let Some((h, p)) = split2(m, m * n * k, PAR_MIN_WORK)
    {
        // The two row blocks of C are independent products with the same k-order per element
        // (matrixmultiply blocks k by shape-independent constants), so the bits do not depend
        // on the split or on who runs which half: `gemm_row_split_is_bitwise` checks it.
        let (top, bottom) = c[..(m - 1) * rsc + (n - 1) * csc + 1].split_at_mut(h * rsc);
        p.join(
            || sgemm_raw(h, k, n, a, rsa, csa, b, rsb, csb, top, rsc, csc),
            || sgemm_raw(m - h, k, n, &a[h * rsa..], rsa, csa, b, rsb, csb, bottom, rsc, csc),
        );
        return;
    }
    sgemm_raw(m, k, n, a, rsa, csa, b, rsb, csb, c, rsc, csc);
}

/// Products of at least this many multiply-adds split C's rows in two, one half on the
/// partner thread.
const PAR_MIN_WORK: usize = 1 << 19;
/// Elementwise and row-wise passes over at least this many elements split the same way.
const PAR_MIN_ELEMS: usize = 1 << 14;
/// The smallest row block of a split product (smaller blocks lose more to packing than they
/// gain).
const PAR_MIN_ROWS: usize = 64;

/// Threads the CPU backend computes with: 2 where the machine has at least two cores, unless
/// `ASAC_CPU_THREADS=1`. Results are bitwise the same either way.
pub fn cpu_threads() -> usize {
    static T: OnceLock<usize> = OnceLock::new();
    *T.get_or_init(|| {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let asked = std::env::var("ASAC_CPU_THREADS").ok().and_then(|v| v.parse::<usize>().ok());
        asked.unwrap_or(cores).clamp(1, 2).min(cores.max(1))
    })
}

/// Where to split `rows` in two (a multiple of 8) and the partner to run the second half, when
/// `work ≥ min_work` and the partner is free; `None`: run it whole here.
fn split2(rows: usize, work: usize, min_work: usize) -> Option<(usize, MutexGuard<'static, Partner>)> {
    if work < min_work || rows < 16 {
        return None;
    }
    Some(((rows / 2).next_multiple_of(8), partner()?))
}

/// Runs the two independent halves of a paired op (the twin critics, V next to π) at once, `b`
/// on the partner, when `work` (the pair's size) is at least [`PAR_MIN_ELEMS`] and the partner
/// is free; else `a` then `b` here. While they run the partner is taken, so every op inside computes on its
/// thread alone: whole products, which are bitwise their row-split halves
/// (`gemm_row_split_is_bitwise`), so the bits are those of the single-threaded run. One join per
/// pair instead of one per product halves the hand-offs, and the elementwise passes and thin
/// products of both members overlap too.
fn both(work: usize, a: impl FnOnce() + Send, b: impl FnOnce() + Send) {
    match if work >= PAR_MIN_ELEMS { partner() } else { None } {
        Some(p) => p.join(a, b),
        None => {
            a();
            b();
        }
    }
}

/// The process's partner thread (`None` with one thread).
fn partner_slot() -> Option<&'static Mutex<Partner>> {
    static P: OnceLock<Option<Mutex<Partner>>> = OnceLock::new();
    P.get_or_init(|| if cpu_threads() >= 2 { Partner::spawn().map(Mutex::new) } else { None }).as_ref()
}

/// Two-way splits run so far in this process (tests and benchmarks read it).
static SPLITS: AtomicU64 = AtomicU64::new(0);

/// The partner, if it computes with two threads and no other thread is using the partner right
/// now (then the caller computes alone: same bits).
fn partner() -> Option<MutexGuard<'static, Partner>> {
    let g = partner_slot()?.try_lock().ok()?;
    SPLITS.fetch_add(1, Ordering::Relaxed);
    Some(g)
}

/// Runs `f` with the partner reserved, so that every CPU-backend op in `f` computes on this
/// thread alone (tests: the bits must not change).
#[doc(hidden)]
pub fn single_threaded<R>(f: impl FnOnce() -> R) -> R {
    let _held = partner_slot().map(|m| m.lock().unwrap_or_else(|e| e.into_inner()));
    f()
}

/// Two-way splits run so far in this process.
#[doc(hidden)]
pub fn split_count() -> u64 {
    SPLITS.load(Ordering::Relaxed)
}

/// `matrixmultiply::sgemm` on bounds-checked slices (the caller asserted the bounds).
#[allow(clippy::too_many_arguments)]
fn sgemm_raw(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    rsa: usize,
    csa: usize,
    b: &[f32],
    rsb: usize,
    csb: usize,
    c: &mut [f32],
    rsc: usize,
    csc: usize,
) {
    debug_assert!((m - 1) * rsa + (k - 1) * csa < a.len());
    debug_assert!((k - 1) * rsb + (n - 1) * csb < b.len());
    debug_assert!((m - 1) * rsc + (n - 1) * csc < c.len());
    // SAFETY: `gemm` asserted that A, B and C bound every element the kernel touches (the row
    // blocks it passes here are sub-slices with the same strides; the debug checks above restate
    // it); C does not alias A or B (distinct borrows).
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa as isize,
            csa as isize,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            0.0,
            c.as_mut_ptr(),
            rsc as isize,
            csc as isize,
        );
    }
}

/// Dot product with eight interleaved partial sums, combined pairwise (a fixed order).
#[inline(always)]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    debug_assert_eq!(a.len(), b.len());
    let mut acc = [0.0f32; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]));
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

#[inline(always)]
fn axpy(alpha: f32, x: &[f32], y: &mut [f32]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

#[inline]
fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

const HALF_LN_2PI: f32 = 0.918_938_5; // ½ ln 2π
const LN_2: f32 = std::f32::consts::LN_2;

// ----- runtime-dispatched loops ------------------------------------------------------------------

/// Defines `fn $name` whose body is compiled twice: for the baseline target and with AVX2
/// enabled, picking the AVX2 copy at run time when the CPU has it. Both copies compute bitwise
/// the same results: Rust never contracts `a * b + c` into an FMA, and every lane operation
/// (add, mul, div, sqrt, min/max, compare) is exactly rounded whatever the vector width; the
/// order of every reduction is fixed by the source (explicit partial-sum lanes).
macro_rules! multiversion {
    ($(#[$m:meta])* fn $name:ident($($a:ident : $t:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        fn $name($($a: $t),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn wide($($a: $t),*) $body
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: AVX2 is available (checked on the line above).
                    return unsafe { wide($($a),*) };
                }
            }
            $body
        }
    };
}

multiversion! {
    /// `y[r, o] = act(y[r, o] + b[o])` over `y` (rows of `no`).
    fn bias_act(y: &mut [f32], bias: &[f32], no: usize, relu: bool) {
        if relu {
            for yr in y.chunks_exact_mut(no) {
                for (v, b) in yr.iter_mut().zip(bias) {
                    *v = (*v + b).max(0.0);
                }
            }
        } else {
            for yr in y.chunks_exact_mut(no) {
                for (v, b) in yr.iter_mut().zip(bias) {
                    *v += b;
                }
            }
        }
    }
}

multiversion! {
    /// `g ← g ⊙ [x > 0]`, branch-free (the sign pattern is random, so a branch mispredicts half
    /// the time): keeps the bits of `g` where `x > 0`, else writes +0.0.
    fn relu_mask(g: &mut [f32], x: &[f32]) {
        for (g, &xv) in g.iter_mut().zip(x) {
            let keep = ((xv > 0.0) as u32).wrapping_neg();
            *g = f32::from_bits(g.to_bits() & keep);
        }
    }
}

multiversion! {
    /// `gb[j] = Σ_r dy[r, o0 + j]` for the columns `o0 .. o0 + gb.len()`, rows in order.
    fn bias_grad(gb: &mut [f32], dy: &[f32], no: usize, o0: usize) {
        gb.fill(0.0);
        for dyr in dy.chunks_exact(no) {
            for (b, g) in gb.iter_mut().zip(&dyr[o0..]) {
                *b += g;
            }
        }
    }
}

multiversion! {
    /// Thin forward product: `y[r, o] = dot(x_r, W_o)` (no bias).
    fn thin_forward(x: &[f32], w: &[f32], y: &mut [f32], ni: usize, no: usize) {
        for (xr, yr) in x.chunks_exact(ni).zip(y.chunks_exact_mut(no)) {
            for (o, yo) in yr.iter_mut().enumerate() {
                *yo = dot(xr, &w[o * ni..(o + 1) * ni]);
            }
        }
    }
}

multiversion! {
    /// Thin data gradient: `dx_r = Σ_o dy[r, o] · W_o`.
    fn thin_backward_data(dy: &[f32], w: &[f32], dx: &mut [f32], ni: usize, no: usize) {
        for (dyr, dxr) in dy.chunks_exact(no).zip(dx.chunks_exact_mut(ni)) {
            dxr.fill(0.0);
            for (o, &g) in dyr.iter().enumerate() {
                axpy(g, &w[o * ni..(o + 1) * ni], dxr);
            }
        }
    }
}

multiversion! {
    /// Thin weight gradient: `dW_o = Σ_r dy[r, o] · x_r`, rows in order.
    fn thin_backward_params(x: &[f32], dy: &[f32], gw: &mut [f32], ni: usize, no: usize) {
        gw.fill(0.0);
        for (xr, dyr) in x.chunks_exact(ni).zip(dy.chunks_exact(no)) {
            for (o, &g) in dyr.iter().enumerate() {
                axpy(g, xr, &mut gw[o * ni..(o + 1) * ni]);
            }
        }
    }
}

multiversion! {
    /// The Adam update of [`AdamStep`], elementwise.
    fn adam_loop(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], h: AdamStep) {
        let (b1, b2) = (h.beta1, h.beta2);
        let (c1, c2) = (h.one_minus_beta1, h.one_minus_beta2);
        for (((pi, &gi), mi), vi) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *mi = b1 * *mi + c1 * gi;
            *vi = b2 * *vi + c2 * gi * gi;
            let denom = vi.sqrt() / h.bias_c2_sqrt + h.eps;
            *pi -= h.step_size * (*mi / denom);
        }
    }
}

multiversion! {
    /// `t ← τ·o + (1 − τ)·t`.
    fn polyak_loop(t: &mut [f32], o: &[f32], tau: f32) {
        let keep = 1.0 - tau;
        for (t, &o) in t.iter_mut().zip(o) {
            *t = tau * o + keep * *t;
        }
    }
}

// ----- slice-level kernels (shared by the trait methods and the fused ops) ----------------------

/// `y = act(x · Wᵀ + b)` on slices.
fn linear_fwd(layer: Layer, p: &[f32], x: &[f32], rows: usize, act: Act, y: &mut [f32]) {
    let (ni, no) = (layer.in_dim, layer.out_dim);
    let w = &p[layer.offset..layer.offset + ni * no];
    let bias = &p[layer.bias_offset()..layer.bias_offset() + no];
    let x = &x[..rows * ni];
    let y = &mut y[..rows * no];
    if no <= THIN {
        if let Some((h, p)) = split2(rows, rows * ni * no, PAR_MIN_ELEMS) {
            let ((x0, x1), (y0, y1)) = (x.split_at(h * ni), y.split_at_mut(h * no));
            p.join(|| thin_forward(x0, w, y0, ni, no), || thin_forward(x1, w, y1, ni, no));
        } else {
            thin_forward(x, w, y, ni, no);
        }
    } else {
        // Y[rows×out] = X[rows×in] · Wᵀ, Wᵀ[i, o] = W[o·in + i].
        gemm(rows, ni, no, x, ni, 1, w, 1, ni, y, no, 1);
    }
    let relu = act == Act::Relu;
    if let Some((h, p)) = split2(rows, rows * no, PAR_MIN_ELEMS) {
        let (y0, y1) = y.split_at_mut(h * no);
        p.join(|| bias_act(y0, bias, no, relu), || bias_act(y1, bias, no, relu));
    } else {
        bias_act(y, bias, no, relu);
    }
}

/// A full MLP forward into `out` (`rows × net.out_dim()`), hidden activations in `scratch`
/// (at least `2 · rows · net.max_width()` floats). Bitwise the same as chaining `linear_fwd`.
fn mlp_fwd(net: &MlpLayout, p: &[f32], x: &[f32], rows: usize, out: &mut [f32], scratch: &mut [f32]) {
    let w = rows * net.max_width();
    let nl = net.n_layers();
    if nl == 1 {
        linear_fwd(net.layer(0), p, x, rows, net.act(0), out);
        return;
    }
    let (mut cur, mut nxt) = scratch[..2 * w].split_at_mut(w);
    linear_fwd(net.layer(0), p, x, rows, net.act(0), cur);
    for l in 1..nl - 1 {
        linear_fwd(net.layer(l), p, cur, rows, net.act(l), nxt);
        std::mem::swap(&mut cur, &mut nxt);
    }
    linear_fwd(net.layer(nl - 1), p, cur, rows, net.act(nl - 1), out);
}

/// MLP forwards of `n_sets` parameter sets (`set(s)`) on one input: set `s` into
/// `outs[s·rows·out ..]`. Two halves of the list run on the two threads (each set's forward whole
/// on one thread, so its weights are packed once); bitwise the same as [`mlp_fwd`] per set.
fn mlp_fwd_sets<'p>(
    net: &MlpLayout,
    n_sets: usize,
    set: impl Fn(usize) -> &'p [f32] + Sync,
    x: &[f32],
    rows: usize,
    outs: &mut [f32],
    scratch: &mut [f32],
) {
    let (w, no) = (2 * rows * net.max_width(), rows * net.out_dim());
    let run = |first: usize, outs: &mut [f32], scr: &mut [f32]| {
        for (i, o) in outs.chunks_exact_mut(no).enumerate() {
            mlp_fwd(net, set(first + i), x, rows, o, scr);
        }
    };
    let (scr0, scr1) = scratch[..2 * w].split_at_mut(w);
    let outs = &mut outs[..n_sets * no];
    if n_sets >= 2
        && rows * net.n_params() >= PAR_MIN_WORK
        && let Some(p) = partner()
    {
        let h = n_sets / 2;
        let (o0, o1) = outs.split_at_mut(h * no);
        p.join(|| run(0, o0, scr0), || run(h, o1, scr1));
    } else {
        run(0, outs, scr0);
    }
}

/// The `np` parameters of a set stored at `off` in `p`.
fn param_set(p: &CpuBuf, off: usize, np: usize) -> &[f32] {
    &p.0[off..off + np]
}

impl CpuBackend {
    fn with_scratch<R>(&self, len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
        SCRATCH.with(|s| {
            let mut s = s.borrow_mut();
            if s.len() < len {
                s.resize(len, 0.0);
            }
            f(&mut s[..len])
        })
    }
}

/// `MemAvailable` of `/proc/meminfo`, in bytes (None where there is no such file).
fn mem_available() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

impl Backend for CpuBackend {
    type Buf = CpuBuf;
    type Idx = CpuIdx;

    fn name(&self) -> String {
        "cpu".into()
    }

    /// Rust's largest allocation per buffer; all of them together, the host's available memory
    /// (Linux's `MemAvailable`: free memory plus what the kernel can reclaim), where it says.
    fn capacity(&self) -> Capacity {
        Capacity {
            max_buffer: (isize::MAX as usize / 4, "the largest allocation Rust makes".into()),
            total_bytes: mem_available().map(|b| (b, "of memory available on this host".into())),
        }
    }

    fn alloc(&self, len: usize) -> CpuBuf {
        CpuBuf(vec![0.0; len])
    }
    fn alloc_idx(&self, len: usize) -> CpuIdx {
        CpuIdx(vec![0; len])
    }
    fn buf_len(&self, buf: &CpuBuf) -> usize {
        buf.0.len()
    }
    fn upload(&self, dst: &mut CpuBuf, offset: usize, data: &[f32]) {
        dst.0[offset..offset + data.len()].copy_from_slice(data);
    }
    fn download(&self, src: &CpuBuf) -> Vec<f32> {
        src.0.clone()
    }
    fn download_idx(&self, src: &CpuIdx) -> Vec<u32> {
        src.0.clone()
    }
    fn flush(&self) {}

    fn compute_scope<R>(f: impl FnOnce() -> R) -> R {
        let _mode = super::float_mode::Flush::on();
        f()
    }

    fn copy(&self, src: &CpuBuf, dst: &mut CpuBuf) {
        dst.0[..src.0.len()].copy_from_slice(&src.0);
    }

    fn copy_cols(
        &self,
        rows: usize,
        cols: usize,
        src: &CpuBuf,
        src_stride: usize,
        src_off: usize,
        dst: &mut CpuBuf,
        dst_stride: usize,
        dst_off: usize,
    ) {
        for r in 0..rows {
            let s = r * src_stride + src_off;
            let d = r * dst_stride + dst_off;
            dst.0[d..d + cols].copy_from_slice(&src.0[s..s + cols]);
        }
    }

    fn add_assign(&self, n: usize, dst: &mut CpuBuf, src: &CpuBuf) {
        for (d, s) in dst.0[..n].iter_mut().zip(&src.0[..n]) {
            *d += s;
        }
    }

    fn exp(&self, n: usize, src: &CpuBuf, dst: &mut CpuBuf) {
        for (d, s) in dst.0[..n].iter_mut().zip(&src.0[..n]) {
            *d = s.exp();
        }
    }

    fn min(&self, n: usize, a: &CpuBuf, b: &CpuBuf, out: &mut CpuBuf) {
        for ((o, x), y) in out.0[..n].iter_mut().zip(&a.0[..n]).zip(&b.0[..n]) {
            *o = x.min(*y);
        }
    }

    fn mean(&self, n: usize, x: &CpuBuf, metrics: &mut CpuBuf, slot: usize) {
        let s: f32 = x.0[..n].iter().sum();
        metrics.0[slot] = s / n as f32;
    }

    fn sample_indices(&self, seed: u64, step: u32, bound: u32, n: usize, dst: &mut CpuIdx) {
        assert!(bound > 0, "sample_indices: empty range");
        for g in 0..n.div_ceil(4) {
            let w = crate::rng::block(seed, crate::rng::streams::MINIBATCH, draws::counter(step, g as u32));
            for (j, &word) in w.iter().enumerate() {
                let b = 4 * g + j;
                if b < n {
                    dst.0[b] = crate::rng::below(bound, word);
                }
            }
        }
    }

    fn gather_rows(
        &self,
        src: &CpuBuf,
        cols: usize,
        idx: &CpuIdx,
        rows: usize,
        dst: &mut CpuBuf,
        dst_stride: usize,
        dst_off: usize,
    ) {
        for (r, &i) in idx.0[..rows].iter().enumerate() {
            let s = i as usize * cols;
            let d = r * dst_stride + dst_off;
            dst.0[d..d + cols].copy_from_slice(&src.0[s..s + cols]);
        }
    }

    fn fill_normal(&self, seed: u64, stream: u64, step: u32, elem_offset: u32, n: usize, dst: &mut CpuBuf) {
        let dst = &mut dst.0[..n];
        let mut i = 0usize;
        while i < n {
            let g = elem_offset + i as u32;
            let z = draws::normal_group(seed, stream, step, g >> 2);
            let first = (g & 3) as usize;
            let take = (4 - first).min(n - i);
            dst[i..i + take].copy_from_slice(&z[first..first + take]);
            i += take;
        }
    }

    fn linear_forward(&self, layer: Layer, params: &CpuBuf, x: &CpuBuf, rows: usize, act: Act, y: &mut CpuBuf) {
        linear_fwd(layer, params, x, rows, act, y);
    }

    fn linear_backward_data(
        &self,
        layer: Layer,
        params: &CpuBuf,
        dy: &CpuBuf,
        rows: usize,
        relu_input: Option<&CpuBuf>,
        dx: &mut CpuBuf,
    ) {
        let (ni, no) = (layer.in_dim, layer.out_dim);
        let w = &params.0[layer.offset..layer.offset + ni * no];
        let dy = &dy.0[..rows * no];
        let dx = &mut dx.0[..rows * ni];
        if no <= THIN {
            if let Some((h, p)) = split2(rows, rows * ni * no, PAR_MIN_ELEMS) {
                let ((dy0, dy1), (dx0, dx1)) = (dy.split_at(h * no), dx.split_at_mut(h * ni));
                p.join(|| thin_backward_data(dy0, w, dx0, ni, no), || thin_backward_data(dy1, w, dx1, ni, no));
            } else {
                thin_backward_data(dy, w, dx, ni, no);
            }
        } else {
            // dX[rows×in] = dY[rows×out] · W[out×in]. Rows of dY that are all zero give exactly
            // +0.0 rows of dX (the GEMM accumulates from +0), so when at least a quarter of the
            // rows are zero — the policy gradient reaches each row through only one of the twin
            // Q networks — only the live rows are multiplied. Same bits either way (for finite W).
            let is_live = |row: &[f32]| row.iter().any(|&v| v != 0.0);
            let live = dy.chunks_exact(no).filter(|r| is_live(r)).count();
            if 4 * live > 3 * rows {
                gemm(rows, no, ni, dy, no, 1, w, ni, 1, dx, ni, 1);
            } else {
                self.with_scratch(live * (no + ni), |scr| {
                    let (a, c) = scr.split_at_mut(live * no);
                    let mut ids = Vec::with_capacity(live);
                    for (r, row) in dy.chunks_exact(no).enumerate() {
                        if is_live(row) {
                            a[ids.len() * no..(ids.len() + 1) * no].copy_from_slice(row);
                            ids.push(r);
                        }
                    }
                    gemm(live, no, ni, a, no, 1, w, ni, 1, c, ni, 1);
                    dx.fill(0.0);
                    for (j, &r) in ids.iter().enumerate() {
                        dx[r * ni..(r + 1) * ni].copy_from_slice(&c[j * ni..(j + 1) * ni]);
                    }
                });
            }
        }
        if let Some(x) = relu_input {
            let x = &x.0[..rows * ni];
            if let Some((h, p)) = split2(rows, rows * ni, PAR_MIN_ELEMS) {
                let ((dx0, dx1), (x0, x1)) = (dx.split_at_mut(h * ni), x.split_at(h * ni));
                p.join(|| relu_mask(dx0, x0), || relu_mask(dx1, x1));
            } else {
                relu_mask(dx, x);
            }
        }
    }

    fn linear_backward_params(&self, layer: Layer, x: &CpuBuf, dy: &CpuBuf, rows: usize, grads: &mut CpuBuf) {
        let (ni, no) = (layer.in_dim, layer.out_dim);
        let x = &x.0[..rows * ni];
        let dy = &dy.0[..rows * no];
        let (gw, gb) = grads.0[layer.offset..layer.offset + layer.n_params()].split_at_mut(ni * no);
        if no <= THIN {
            thin_backward_params(x, dy, gw, ni, no);
        } else {
            // dW[out×in] = dYᵀ · X: A = dYᵀ (A[o, r] = dy[r·out + o]).
            gemm(no, rows, ni, dy, 1, no, x, ni, 1, gw, ni, 1);
        }
        // Split by columns: each column still sums its rows in order.
        if let Some((h, p)) = split2(no, rows * no, PAR_MIN_ELEMS) {
            let (gb0, gb1) = gb.split_at_mut(h);
            p.join(|| bias_grad(gb0, dy, no, 0), || bias_grad(gb1, dy, no, h));
        } else {
            bias_grad(gb, dy, no, 0);
        }
    }

    fn mlp_forward_pair(
        &self,
        net: &MlpLayout,
        params: [&CpuBuf; 2],
        x: &CpuBuf,
        rows: usize,
        outs: [&mut [CpuBuf]; 2],
    ) {
        self.mlp_forward_two([net, net], params, x, rows, outs);
    }

    fn mlp_forward_two(
        &self,
        nets: [&MlpLayout; 2],
        params: [&CpuBuf; 2],
        x: &CpuBuf,
        rows: usize,
        outs: [&mut [CpuBuf]; 2],
    ) {
        let [o0, o1] = outs;
        both(
            rows * nets[0].n_params().min(nets[1].n_params()),
            || self.mlp_forward(nets[0], params[0], x, rows, o0),
            || self.mlp_forward(nets[1], params[1], x, rows, o1),
        );
    }

    fn linear_backward_pair(
        &self,
        layer: Layer,
        params: [&CpuBuf; 2],
        x: [&CpuBuf; 2],
        dy: [&CpuBuf; 2],
        rows: usize,
        grads: [&mut CpuBuf; 2],
        dx: [&mut CpuBuf; 2],
    ) {
        let ([g0, g1], [dx0, dx1]) = (grads, dx);
        both(
            rows * layer.n_params(),
            || self.linear_backward(layer, params[0], x[0], dy[0], rows, g0, dx0),
            || self.linear_backward(layer, params[1], x[1], dy[1], rows, g1, dx1),
        );
    }

    fn linear_backward_data_pair(
        &self,
        layer: Layer,
        params: [&CpuBuf; 2],
        dy: [&CpuBuf; 2],
        rows: usize,
        relu_input: Option<[&CpuBuf; 2]>,
        dx: [&mut CpuBuf; 2],
    ) {
        let [dx0, dx1] = dx;
        both(
            rows * layer.n_params(),
            || self.linear_backward_data(layer, params[0], dy[0], rows, relu_input.map(|r| r[0]), dx0),
            || self.linear_backward_data(layer, params[1], dy[1], rows, relu_input.map(|r| r[1]), dx1),
        );
    }

    fn linear_backward_params_pair(
        &self,
        layer: Layer,
        x: [&CpuBuf; 2],
        dy: [&CpuBuf; 2],
        rows: usize,
        grads: [&mut CpuBuf; 2],
    ) {
        let [g0, g1] = grads;
        both(
            rows * layer.n_params(),
            || self.linear_backward_params(layer, x[0], dy[0], rows, g0),
            || self.linear_backward_params(layer, x[1], dy[1], rows, g1),
        );
    }

    fn tanh_gaussian_sample(
        &self,
        rows: usize,
        act_dim: usize,
        head: &CpuBuf,
        eps: &CpuBuf,
        a: &mut CpuBuf,
        logp: &mut CpuBuf,
    ) {
        let na = act_dim;
        for r in 0..rows {
            let h = &head.0[r * 2 * na..(r + 1) * 2 * na];
            let mut lp = 0.0f32;
            for j in 0..na {
                let e = eps.0[r * na + j];
                let ls = h[na + j].clamp(LOG_STD_MIN, LOG_STD_MAX);
                let u = h[j] + ls.exp() * e;
                a.0[r * na + j] = u.tanh();
                lp += -0.5 * e * e - ls - HALF_LN_2PI - 2.0 * (LN_2 - u - softplus(-2.0 * u));
            }
            logp.0[r] = lp;
        }
    }

    fn tanh_gaussian_backward(
        &self,
        rows: usize,
        act_dim: usize,
        head: &CpuBuf,
        eps: &CpuBuf,
        a: &CpuBuf,
        g_a: &CpuBuf,
        g_logp: &CpuBuf,
        d_head: &mut CpuBuf,
    ) {
        let na = act_dim;
        for r in 0..rows {
            let gl = g_logp.0[r];
            for j in 0..na {
                let k = r * na + j;
                let raw = head.0[r * 2 * na + na + j];
                let ls = raw.clamp(LOG_STD_MIN, LOG_STD_MAX);
                let av = a.0[k];
                let du = g_a.0[k] * (1.0 - av * av) + 2.0 * av * gl;
                d_head.0[r * 2 * na + j] = du;
                d_head.0[r * 2 * na + na + j] =
                    if (LOG_STD_MIN..=LOG_STD_MAX).contains(&raw) { du * ls.exp() * eps.0[k] - gl } else { 0.0 };
            }
        }
    }

    fn soft_value_target(&self, n: usize, q1: &CpuBuf, q2: &CpuBuf, logp: &CpuBuf, alpha: &CpuBuf, out: &mut CpuBuf) {
        let al = alpha.0[0];
        for i in 0..n {
            out.0[i] = q1.0[i].min(q2.0[i]) - al * logp.0[i];
        }
    }

    fn half_mse_grad(
        &self,
        n: usize,
        pred: &CpuBuf,
        target: &CpuBuf,
        grad: &mut CpuBuf,
        metrics: &mut CpuBuf,
        slot: usize,
    ) {
        let nf = n as f32;
        let mut s = 0.0f32;
        for i in 0..n {
            let e = pred.0[i] - target.0[i];
            s += e * e;
            grad.0[i] = e / nf;
        }
        metrics.0[slot] = 0.5 * (s / nf);
    }

    fn policy_loss_grad(
        &self,
        n: usize,
        q1: &CpuBuf,
        q2: &CpuBuf,
        logp: &CpuBuf,
        alpha: &CpuBuf,
        g_q1: &mut CpuBuf,
        g_q2: &mut CpuBuf,
        g_logp: &mut CpuBuf,
        metrics: &mut CpuBuf,
        slot: usize,
    ) {
        let al = alpha.0[0];
        let nf = n as f32;
        let mut s = 0.0f32;
        for i in 0..n {
            let (a, b) = (q1.0[i], q2.0[i]);
            s += al * logp.0[i] - a.min(b);
            let first = a <= b;
            g_q1.0[i] = if first { -1.0 / nf } else { 0.0 };
            g_q2.0[i] = if first { 0.0 } else { -1.0 / nf };
            g_logp.0[i] = al / nf;
        }
        metrics.0[slot] = s / nf;
    }

    fn alpha_loss_grad(
        &self,
        n: usize,
        logp: &CpuBuf,
        alpha: &CpuBuf,
        target_entropy: f32,
        g_log_alpha: &mut CpuBuf,
        metrics: &mut CpuBuf,
        slot: usize,
    ) {
        let al = alpha.0[0];
        let s: f32 = logp.0[..n].iter().map(|&l| l + target_entropy).sum();
        let m = s / n as f32;
        metrics.0[slot] = -al * m;
        g_log_alpha.0[0] = -al * m;
    }

    fn averaged_value_target(
        &self,
        net: &MlpLayout,
        sets: &[(&CpuBuf, usize)],
        s2: &CpuBuf,
        r: &CpuBuf,
        d: &CpuBuf,
        gamma: f32,
        rows: usize,
        y: &mut CpuBuf,
    ) {
        assert!(!sets.is_empty(), "averaged_value_target: no parameter sets");
        assert_eq!(net.out_dim(), 1, "a value network has one output");
        let np = net.n_params();
        let (k, w) = (sets.len(), rows * net.max_width());
        self.with_scratch(4 * w + k * rows, |scr| {
            let (hid, v) = scr.split_at_mut(4 * w);
            mlp_fwd_sets(net, k, |s| param_set(sets[s].0, sets[s].1, np), s2, rows, v, hid);
            // ψ̄_1 first, then the snapshots, summed left to right.
            let (acc, rest) = v.split_at_mut(rows);
            for vs in rest.chunks_exact(rows) {
                for (a, x) in acc.iter_mut().zip(vs) {
                    *a += x;
                }
            }
            let kf = k as f32;
            for (i, &sum) in acc.iter().enumerate() {
                let vbar = sum / kf;
                y.0[i] = r.0[i] + (gamma * (1.0 - d.0[i])) * vbar;
            }
        });
    }

    fn averaged_twin_q_target(
        &self,
        net: &MlpLayout,
        sets: &[[(&CpuBuf, usize); 2]],
        s2a2: &CpuBuf,
        logp2: &CpuBuf,
        alpha: &CpuBuf,
        r: &CpuBuf,
        d: &CpuBuf,
        gamma: f32,
        rows: usize,
        y: &mut CpuBuf,
    ) {
        assert!(!sets.is_empty(), "averaged_twin_q_target: no parameter sets");
        assert_eq!(net.out_dim(), 1, "a Q network has one output");
        let np = net.n_params();
        let (k, w) = (sets.len(), rows * net.max_width());
        self.with_scratch(4 * w + 2 * k * rows + rows, |scr| {
            let (hid, rest) = scr.split_at_mut(4 * w);
            let (q, acc) = rest.split_at_mut(2 * k * rows);
            // Q̄₁ and Q̄₂ of each set, in set order: [Q̄₁⁽⁰⁾, Q̄₂⁽⁰⁾, Q̄₁⁽¹⁾, …].
            let member = |s: usize| sets[s / 2][s % 2];
            mlp_fwd_sets(net, 2 * k, |s| param_set(member(s).0, member(s).1, np), s2a2, rows, q, hid);
            for (k, pair) in q.chunks_exact(2 * rows).enumerate() {
                let (q1, q2) = pair.split_at(rows);
                for i in 0..rows {
                    let m = q1[i].min(q2[i]);
                    if k == 0 {
                        acc[i] = m;
                    } else {
                        acc[i] += m;
                    }
                }
            }
            let kf = k as f32;
            let al = alpha.0[0];
            for (i, &sum) in acc.iter().enumerate() {
                let qbar = sum / kf;
                y.0[i] = r.0[i] + (gamma * (1.0 - d.0[i])) * (qbar - al * logp2.0[i]);
            }
        });
    }

    fn adam(&self, p: &mut CpuBuf, g: &CpuBuf, m: &mut CpuBuf, v: &mut CpuBuf, h: AdamStep) {
        let n = p.0.len();
        assert!(g.0.len() >= n && m.0.len() >= n && v.0.len() >= n, "adam: buffer lengths");
        let (g, m, v) = (&g.0[..n], &mut m.0[..n], &mut v.0[..n]);
        if let Some((s, partner)) = split2(n, n, PAR_MIN_ELEMS) {
            let ((p0, p1), (g0, g1)) = (p.0.split_at_mut(s), g.split_at(s));
            let ((m0, m1), (v0, v1)) = (m.split_at_mut(s), v.split_at_mut(s));
            partner.join(|| adam_loop(p0, g0, m0, v0, h), || adam_loop(p1, g1, m1, v1, h));
        } else {
            adam_loop(&mut p.0, g, m, v, h);
        }
    }

    fn polyak(&self, target: &mut CpuBuf, online: &CpuBuf, tau: f32) {
        assert!(online.0.len() >= target.0.len(), "polyak: buffer lengths");
        let n = target.0.len();
        let o = &online.0[..n];
        if let Some((s, p)) = split2(n, n, PAR_MIN_ELEMS) {
            let ((t0, t1), (o0, o1)) = (target.0.split_at_mut(s), o.split_at(s));
            p.join(|| polyak_loop(t0, o0, tau), || polyak_loop(t1, o1, tau));
        } else {
            polyak_loop(&mut target.0, o, tau);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The premise of the two-way split: two row blocks of a product are bitwise the rows of
    /// the whole product, for every operand layout the backend uses and for uneven shapes.
    #[test]
    fn gemm_row_split_is_bitwise() {
        let mut rng = crate::rng::Philox::new(3, 0);
        for &(m, k, n) in &[(256, 256, 256), (256, 11, 256), (136, 300, 77), (256, 1000, 6), (64, 256, 256)] {
            let a: Vec<f32> = (0..m * k).map(|_| rng.uniform_f32() - 0.5).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.uniform_f32() - 0.5).collect();
            // (rsa, csa, rsb, csb): forward (B = Wᵀ), data gradient, weight gradient (A = dYᵀ).
            for (rsa, csa, rsb, csb) in [(k, 1, 1, k), (k, 1, n, 1), (1, m, n, 1)] {
                let mut whole = vec![0.0; m * n];
                sgemm_raw(m, k, n, &a, rsa, csa, &b, rsb, csb, &mut whole, n, 1);
                for h in [8, 64, m / 2].into_iter().filter(|&h| h < m) {
                    let mut split = vec![0.0; m * n];
                    let (top, bottom) = split.split_at_mut(h * n);
                    sgemm_raw(h, k, n, &a, rsa, csa, &b, rsb, csb, top, n, 1);
                    sgemm_raw(m - h, k, n, &a[h * rsa..], rsa, csa, &b, rsb, csb, bottom, n, 1);
                    let same = whole.iter().zip(&split).all(|(x, y)| x.to_bits() == y.to_bits());
                    assert!(same, "m{m} k{k} n{n} layout ({rsa},{csa},{rsb},{csb}) split at {h}");
                }
            }
        }
    }
}
