//! The compute backends: one [`Backend`] trait, implemented by the plain-Rust [`cpu`] oracle (and
//! later by a wgpu backend), so that the learner in [`crate::learner`] is written once.
//!
//! # Granularity
//!
//! Every trait method is one *batched kernel* at the granularity of a fused GPU dispatch: "dense
//! layer forward with bias + activation", "its data gradient (with the ReLU mask of its input
//! fused in)", "its weight/bias gradient", "tanh-Gaussian sample with log-prob", "averaged target
//! over K parameter sets", "Adam over a flat buffer", "gather rows"…  A GPU implementation
//! records each call into a command buffer (one shader per op, buffers resident on the device)
//! and never waits for the device inside a gradient step: only [`Backend::download`] /
//! [`Backend::download_idx`] read back (metrics, acting, tests, checkpoints) and
//! [`Backend::flush`] submits what was recorded. Scalars (step counters, replay size, γ, τ,
//! Adam's bias corrections) are passed by value, so an implementation can put them into a
//! per-dispatch uniform; quantities that change *on the device* between steps (the learned α)
//! live in 1-element buffers instead.
//!
//! Some ops are *composites* that a GPU backend records as fewer dispatches than their parts —
//! the twin critics as a pair (`*_pair`), a whole MLP forward (`mlp_forward`), a layer's whole
//! backward (`linear_backward`), Adam over every network with its Polyak target (`adam_many`),
//! the minibatch draw with all its gathers (`sample_and_gather`), the policy sample with its noise
//! (`sample_policy_into`), several means (`means`), the value loss (`value_loss_grad`). Each has
//! a default implementation that is exactly the chain of simple ops it stands for (the CPU
//! backend uses these), and each backend's fused version must be bitwise that chain
//! (`testsuite` checks it).
//!
//! Conventions shared by every op:
//! * All matrices are row-major, `rows × cols`, packed (row stride = `cols`) unless an op takes an
//!   explicit stride. An op reads/writes only the first `rows · cols` elements of its buffers; the
//!   buffers may be longer. Output buffers are overwritten (never accumulated into), except the
//!   ones documented as in-place updates (Adam, Polyak, `add_assign`).
//! * Reductions are deterministic: the CPU backend sums in index order; a GPU backend must use a
//!   fixed reduction order (no atomics on floats), so reruns are bitwise reproducible.
//! * Loss scalars are written into a caller-owned metrics buffer at a given slot, so the learner
//!   can read the last step's losses rarely, with one download.
//!
//! # Flat parameter layout of a network
//!
//! A network is an MLP described by [`MlpLayout`] (`sizes = [in, h₁, …, out]`). All its
//! parameters live in ONE flat `f32` buffer: for layer `l = 0, 1, …` in order, first the weight
//! matrix `W_l` row-major `[out_l × in_l]` (element `(o, i)` at `offset_l + o·in_l + i`), then the
//! bias `b_l` (`out_l` values at `offset_l + out_l·in_l`). `offset_0 = 0` and
//! `offset_{l+1} = offset_l + out_l·(in_l + 1)`. Layer `l` computes
//! `y = act_l(x · W_lᵀ + b_l)`, with ReLU on hidden layers and identity on the last one (PyTorch's
//! `nn.Linear` convention, so a state dict maps onto it one to one). Gradient buffers and Adam
//! moments use the same layout as the parameters they belong to.
//!
//! Initialisation ([`MlpLayout::init_params`]) is PyTorch's `nn.Linear` default: every weight
//! and bias of layer `l` is uniform in `±1/√in_l`, drawn from the Philox stream
//! `streams::INIT + net_index` as described in [`draws`].
//!
//! # Random numbers
//!
//! All randomness is a pure function of `(seed, stream, counter)` through
//! [`crate::rng::block`], so a GPU kernel can draw in parallel exactly what the CPU draws. The
//! complete index mapping is in the [`draws`] module (the single place that defines it; the CPU
//! backend calls those functions and a WGSL shader must reproduce them).

pub mod cpu;
pub mod float_mode;
pub mod partner;
#[doc(hidden)]
pub mod testsuite;
pub mod wgpu;

use serde::{Deserialize, Serialize};

pub use cpu::CpuBackend;

/// The lower clamp of the policy's log σ.
pub const LOG_STD_MIN: f32 = -20.0;
/// The upper clamp of the policy's log σ.
pub const LOG_STD_MAX: f32 = 2.0;

/// Activation applied in the epilogue of [`Backend::linear_forward`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Act {
    Identity,
    /// `max(z, 0)`; its derivative is taken as `[z > 0]` (0 at the kink, as PyTorch).
    Relu,
}

/// Where one dense layer's parameters sit inside a network's flat parameter buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layer {
    pub in_dim: usize,
    pub out_dim: usize,
    /// Index of `W[0, 0]` in the flat buffer; `W` is `[out_dim × in_dim]` row-major, followed
    /// directly by the `out_dim` biases.
    pub offset: usize,
}

impl Layer {
    /// Index of the first bias.
    pub fn bias_offset(&self) -> usize {
        self.offset + self.in_dim * self.out_dim
    }
    /// Number of parameters of this layer, `out·(in + 1)`.
    pub fn n_params(&self) -> usize {
        self.out_dim * (self.in_dim + 1)
    }
}

/// An MLP's shape: `sizes = [in, h₁, …, h_n, out]`; ReLU after every hidden layer, identity after
/// the last. See the module docs for the flat parameter layout.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct MlpLayout {
    pub sizes: Vec<usize>,
}

impl MlpLayout {
    pub fn new(sizes: Vec<usize>) -> Self {
        assert!(sizes.len() >= 2, "an MLP needs at least an input and an output size");
        assert!(sizes.iter().all(|&s| s > 0), "MLP sizes must be positive: {sizes:?}");
        Self { sizes }
    }

    /// `[in, hidden…, out]`.
    pub fn with_hidden(input: usize, hidden: &[usize], output: usize) -> Self {
        let mut sizes = vec![input];
        sizes.extend_from_slice(hidden);
        sizes.push(output);
        Self::new(sizes)
    }

    pub fn n_layers(&self) -> usize {
        self.sizes.len() - 1
    }
    pub fn in_dim(&self) -> usize {
        self.sizes[0]
    }
    pub fn out_dim(&self) -> usize {
        *self.sizes.last().unwrap()
    }
    /// The widest layer output (scratch sizing).
    pub fn max_width(&self) -> usize {
        *self.sizes[1..].iter().max().unwrap()
    }

    /// Layer `l`'s position in the flat buffer.
    pub fn layer(&self, l: usize) -> Layer {
        assert!(l < self.n_layers());
        let offset = (0..l).map(|j| self.sizes[j + 1] * (self.sizes[j] + 1)).sum();
        Layer { in_dim: self.sizes[l], out_dim: self.sizes[l + 1], offset }
    }

    pub fn layers(&self) -> impl Iterator<Item = Layer> + '_ {
        (0..self.n_layers()).map(|l| self.layer(l))
    }

    /// The activation after layer `l`: ReLU for hidden layers, identity for the last.
    pub fn act(&self, l: usize) -> Act {
        if l + 1 == self.n_layers() { Act::Identity } else { Act::Relu }
    }

    /// Total parameter count (length of the flat buffer). Saturates: a layout too large to
    /// count reports `usize::MAX`, which no backend holds (the learner's `memory` check says so).
    pub fn n_params(&self) -> usize {
        self.sizes.windows(2).fold(0usize, |n, w| n.saturating_add(w[0].saturating_add(1).saturating_mul(w[1])))
    }

    /// PyTorch `nn.Linear` default initialisation, drawn as [`draws::init_param`] describes.
    pub fn init_params(&self, seed: u64, net_index: u64) -> Vec<f32> {
        let mut p = vec![0.0f32; self.n_params()];
        for layer in self.layers() {
            let bound = draws::init_bound(layer.in_dim);
            for (i, v) in p[layer.offset..layer.offset + layer.n_params()].iter_mut().enumerate() {
                *v = draws::init_param(seed, net_index, layer.offset + i, bound);
            }
        }
        p
    }
}

/// The scalars of one Adam step (PyTorch's `torch.optim.Adam`, no weight decay, no amsgrad).
///
/// The op computes, per element: `m ← β₁·m + (1−β₁)·g`, `v ← β₂·v + (1−β₂)·g·g` (products
/// and sums left to right in f32),
/// `p ← p − step_size · (m / (√v / bias_c2_sqrt + ε))` (PyTorch's `addcdiv` grouping) with `step_size = lr / (1 − β₁ᵗ)` and
/// `bias_c2_sqrt = √(1 − β₂ᵗ)` precomputed on the host in f64 by [`AdamStep::new`] (so both
/// backends use identical scalars), `t = 1, 2, …` the number of the step being taken.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamStep {
    pub beta1: f32,
    pub beta2: f32,
    /// `1 − β₁`, computed in f64.
    pub one_minus_beta1: f32,
    /// `1 − β₂`, computed in f64.
    pub one_minus_beta2: f32,
    pub eps: f32,
    pub step_size: f32,
    pub bias_c2_sqrt: f32,
}

impl AdamStep {
    /// The scalars of step `t` (1-based), computed in f64 from f64 hyperparameters (as PyTorch
    /// does with Python floats) and rounded to f32 once.
    pub fn new(lr: f64, beta1: f64, beta2: f64, eps: f64, t: u64) -> Self {
        assert!(t >= 1, "Adam steps are numbered from 1");
        let t = i32::try_from(t).unwrap_or(i32::MAX);
        let bc1 = 1.0 - beta1.powi(t);
        let bc2 = 1.0 - beta2.powi(t);
        Self {
            beta1: beta1 as f32,
            beta2: beta2 as f32,
            one_minus_beta1: (1.0 - beta1) as f32,
            one_minus_beta2: (1.0 - beta2) as f32,
            eps: eps as f32,
            step_size: (lr / bc1) as f32,
            bias_c2_sqrt: bc2.sqrt() as f32,
        }
    }
}

/// The randomness index mapping: THE single definition of which Philox word feeds which draw.
///
/// Notation: `block(seed, stream, counter)` is [`crate::rng::block`], four `u32` words
/// `w[0..4]`. Every per-step draw uses a 64-bit counter split as
/// `counter = (step << 32) | group` (Philox counter words `c0 = group`, `c1 = step`), where
/// `step` is a `u32` (gradient-step number or acting-call number) and `group` indexes groups of
/// four elements of the draw. Streams come from [`crate::rng::streams`].
///
/// * **Minibatch indices** ([`Backend::sample_indices`], stream `MINIBATCH`): row `b` of the
///   minibatch of gradient step `t` is
///   `below(bound, block(seed, MINIBATCH, (t << 32) | (b >> 2))[b & 3])`, `bound` the number of
///   stored transitions; index `i` means physical replay row `i`.
/// * **Gaussian noise** ([`Backend::fill_normal`]): element `i` of a fill with `elem_offset = o`
///   has global index `g = o + i` and value
///   `normal_pair(w[2p], w[2p + 1]).{0 if g even, 1 if g odd}` with
///   `w = block(seed, stream, (step << 32) | (g >> 2))` and `p = (g >> 1) & 1`
///   (elements `4j, 4j+1` take the cosine/sine of the pair from words 0,1; `4j+2, 4j+3` from
///   words 2,3).
///   - Gradient step `t` uses stream `UPDATE_NOISE`, `step = t`. The policy sample at the
///     minibatch states `s` (`rows = batch`, `act_dim` columns, row-major) is noise slot 0,
///     `elem_offset = 0`; the next-state sample at `s'` (SAC-v2 only) is slot 1,
///     `elem_offset = batch · act_dim`. Element `(b, j)` of slot `q` is
///     `g = q·batch·act_dim + b·act_dim + j`.
///   - Acting call `n` (stochastic actions) uses stream `ACT_NOISE`, `step = n`,
///     `elem_offset = 0`, element `(env, j)` at `g = env·act_dim + j`.
/// * **Initialisation** (host side, [`MlpLayout::init_params`]): network `net` (policy 0, Q₁ 1,
///   Q₂ 2, V 3) uses stream `INIT + net`; flat parameter `p` (layout of the module docs) is
///   `bound · (2·uniform_f32(block(seed, INIT + net, p >> 2)[p & 3]) − 1)` in f32, with
///   `bound = (1/√in_l)` of its layer computed in f64 and rounded to f32.
pub mod draws {
    use crate::rng::{self, streams};

    /// Network indices of the initialisation streams (`streams::INIT + index`).
    pub const NET_PI: u64 = 0;
    pub const NET_Q1: u64 = 1;
    pub const NET_Q2: u64 = 2;
    pub const NET_V: u64 = 3;

    /// The 64-bit Philox counter of element group `group` of a draw made at `step`.
    #[inline]
    pub fn counter(step: u32, group: u32) -> u64 {
        ((step as u64) << 32) | group as u64
    }

    /// Minibatch row `row` of gradient step `step`, uniform over `[0, bound)`.
    #[inline]
    pub fn minibatch_index(seed: u64, step: u32, row: u32, bound: u32) -> u32 {
        let w = rng::block(seed, streams::MINIBATCH, counter(step, row >> 2));
        rng::below(bound, w[(row & 3) as usize])
    }

    /// Standard normal number `g` (global element index) of the draw at `(stream, step)`.
    #[inline]
    pub fn normal(seed: u64, stream: u64, step: u32, g: u32) -> f32 {
        let w = rng::block(seed, stream, counter(step, g >> 2));
        let p = ((g >> 1) & 1) as usize;
        let (c, s) = rng::normal_pair(w[2 * p], w[2 * p + 1]);
        if g & 1 == 0 { c } else { s }
    }

    /// The four normals of group `group` (elements `4·group … 4·group + 3`) at once.
    #[inline]
    pub fn normal_group(seed: u64, stream: u64, step: u32, group: u32) -> [f32; 4] {
        let w = rng::block(seed, stream, counter(step, group));
        let (a, b) = rng::normal_pair(w[0], w[1]);
        let (c, d) = rng::normal_pair(w[2], w[3]);
        [a, b, c, d]
    }

    /// `1/√fan_in`, rounded to f32.
    pub fn init_bound(fan_in: usize) -> f32 {
        (1.0 / (fan_in as f64).sqrt()) as f32
    }

    /// Flat parameter `p` of network `net`.
    #[inline]
    pub fn init_param(seed: u64, net: u64, p: usize, bound: f32) -> f32 {
        let w = rng::block(seed, streams::INIT + net, (p >> 2) as u64);
        bound * (2.0 * rng::uniform_f32(w[p & 3]) - 1.0)
    }
}

/// What a backend can hold ([`Backend::capacity`]); each limit comes with what sets it, for the
/// error that names it.
#[derive(Clone, Debug)]
pub struct Capacity {
    /// The most floats one buffer may hold.
    pub max_buffer: (usize, String),
    /// The bytes all buffers together may take, where the backend knows.
    pub total_bytes: Option<(u64, String)>,
}

/// A size in bytes as the memory check and `asac-gpu info` write it: GB (10⁹) with two
/// decimals, or whole MB below a GB.
pub fn gb(bytes: u64) -> String {
    match bytes as f64 {
        b if b >= 1e9 => format!("{:.2} GB", b / 1e9),
        b => format!("{:.0} MB", b / 1e6),
    }
}

/// A compute backend: device buffers plus the batched kernels the learner is made of.
///
/// `rows` arguments are the batch dimension; every matrix argument is `rows × width` row-major.
/// Buffers are only read/written in their first `rows · width` elements (they may be longer).
/// Methods take `&self`: a GPU backend records into an internal command encoder.
pub trait Backend {
    /// A device buffer of `f32`.
    type Buf;
    /// A device buffer of `u32` row indices.
    type Idx;

    /// Human-readable name (e.g. `"cpu"`, or the GPU adapter).
    fn name(&self) -> String;

    /// What this backend can hold, which the learner checks before it allocates.
    fn capacity(&self) -> Capacity;

    // ----- buffers -------------------------------------------------------------------------

    /// A zero-filled buffer of `len` floats.
    fn alloc(&self, len: usize) -> Self::Buf;
    /// A zero-filled buffer of `len` indices.
    fn alloc_idx(&self, len: usize) -> Self::Idx;
    /// Length in floats.
    fn buf_len(&self, buf: &Self::Buf) -> usize;
    /// Write `data` into `dst[offset .. offset + data.len()]`.
    fn upload(&self, dst: &mut Self::Buf, offset: usize, data: &[f32]);
    /// Read a whole buffer back (waits for recorded work; for metrics, acting and tests only).
    fn download(&self, src: &Self::Buf) -> Vec<f32>;
    /// Read an index buffer back (tests).
    fn download_idx(&self, src: &Self::Idx) -> Vec<u32>;
    /// Submit everything recorded so far (no-op on the CPU). Never waits.
    fn flush(&self);
    /// Runs `f`, a run of this backend's ops (the learner's gradient steps, its acting), in the
    /// backend's arithmetic mode. CPU: f32 denormals flushed to zero ([`float_mode`]). Default:
    /// `f()`, the device's own mode.
    fn compute_scope<R>(f: impl FnOnce() -> R) -> R
    where
        Self: Sized,
    {
        f()
    }
    /// Device dispatches recorded since the backend was created (a GPU backend's diagnostic for
    /// benchmarks: dispatches per gradient step); `None` where the notion does not apply.
    fn dispatch_count(&self) -> Option<u64> {
        None
    }
    /// Start (or restart) collecting per-kernel device times, where the backend can (the wgpu
    /// backend with `ASAC_PROFILE=1`: timestamps around every dispatch, which slows it down; with
    /// `ASAC_PROFILE=span` only each submission's device span, one entry).
    fn profile_reset(&self) {}
    /// The per-kernel device times collected since [`Backend::profile_reset`], as
    /// `(kernel, dispatches, total µs)`, largest first; `None` when not profiling.
    fn profile_report(&self) -> Option<Vec<(String, u64, f64)>> {
        None
    }
    /// Where the host's time went in handing recorded work to the device since
    /// [`Backend::profile_reset`], as `(phase, total µs)` (the wgpu backend: ending the passes
    /// and finishing the command buffers, which is where wgpu encodes the recorded commands for
    /// the driver; submitting them); `None` where the backend hands nothing over.
    fn submit_times(&self) -> Option<Vec<(&'static str, f64)>> {
        None
    }

    // ----- data movement & elementwise -----------------------------------------------------

    /// `dst[..n] = src[..n]` with `n = buf_len(src)`; `dst` must be at least as long.
    fn copy(&self, src: &Self::Buf, dst: &mut Self::Buf);
    /// Strided 2-D copy: `dst[r·dst_stride + dst_off + c] = src[r·src_stride + src_off + c]`
    /// for `r < rows`, `c < cols` (concatenating / slicing columns).
    #[allow(clippy::too_many_arguments)]
    fn copy_cols(
        &self,
        rows: usize,
        cols: usize,
        src: &Self::Buf,
        src_stride: usize,
        src_off: usize,
        dst: &mut Self::Buf,
        dst_stride: usize,
        dst_off: usize,
    );
    /// `dst[i] += src[i]` for `i < n`.
    fn add_assign(&self, n: usize, dst: &mut Self::Buf, src: &Self::Buf);
    /// `dst[i] = exp(src[i])` for `i < n`.
    fn exp(&self, n: usize, src: &Self::Buf, dst: &mut Self::Buf);
    /// `out[i] = min(a[i], b[i])` for `i < n`.
    fn min(&self, n: usize, a: &Self::Buf, b: &Self::Buf, out: &mut Self::Buf);
    /// `metrics[slot] = (Σ_{i<n} x[i]) / n`.
    fn mean(&self, n: usize, x: &Self::Buf, metrics: &mut Self::Buf, slot: usize);

    // ----- randomness & replay -------------------------------------------------------------

    /// `dst[b] = draws::minibatch_index(seed, step, b, bound)` for `b < n` (stream `MINIBATCH`).
    fn sample_indices(&self, seed: u64, step: u32, bound: u32, n: usize, dst: &mut Self::Idx);
    /// Row gather: `dst[r·dst_stride + dst_off + c] = src[idx[r]·cols + c]` for `r < rows`,
    /// `c < cols` (replay → minibatch, optionally into columns of a wider matrix).
    #[allow(clippy::too_many_arguments)]
    fn gather_rows(
        &self,
        src: &Self::Buf,
        cols: usize,
        idx: &Self::Idx,
        rows: usize,
        dst: &mut Self::Buf,
        dst_stride: usize,
        dst_off: usize,
    );
    /// `dst[i] = draws::normal(seed, stream, step, elem_offset + i)` for `i < n`.
    fn fill_normal(&self, seed: u64, stream: u64, step: u32, elem_offset: u32, n: usize, dst: &mut Self::Buf);

    /// The minibatch of a gradient step in one op: [`Backend::sample_indices`] into `idx`, then
    /// for every destination `o` and every `(src, cols, col_off)` of `o.from` the
    /// [`Backend::gather_rows`] of `src` (`cols` columns) into columns `col_off…` of `o.dst`
    /// (row stride `o.stride`). Bitwise those calls (the default).
    #[allow(clippy::too_many_arguments)]
    fn sample_and_gather(
        &self,
        seed: u64,
        step: u32,
        bound: u32,
        rows: usize,
        idx: &mut Self::Idx,
        outs: &mut [GatherInto<'_, Self>],
    ) {
        self.sample_indices(seed, step, bound, rows, idx);
        for o in outs.iter_mut() {
            for &(src, cols, off) in &o.from {
                self.gather_rows(src, cols, idx, rows, o.dst, o.stride, off);
            }
        }
    }

    /// The policy sample of a gradient step in one op: `eps` = the normals
    /// [`Backend::fill_normal`]`(seed, stream, step, elem_offset, rows·A)` draws, then
    /// [`Backend::tanh_gaussian_sample`] into `a` and `logp`, then `a` also copied into columns
    /// `[sa_off, sa_off + A)` of `sa` (row stride `sa_stride`, the critics' input concat(s, ã)).
    /// Bitwise those three ops (the default).
    #[allow(clippy::too_many_arguments)]
    fn sample_policy_into(
        &self,
        rows: usize,
        act_dim: usize,
        head: &Self::Buf,
        noise: NoiseAt,
        eps: &mut Self::Buf,
        a: &mut Self::Buf,
        logp: &mut Self::Buf,
        (sa, sa_stride, sa_off): (&mut Self::Buf, usize, usize),
    ) {
        self.fill_normal(noise.seed, noise.stream, noise.step, noise.elem_offset, rows * act_dim, eps);
        self.tanh_gaussian_sample(rows, act_dim, head, eps, a, logp);
        self.copy_cols(rows, act_dim, a, act_dim, 0, sa, sa_stride, sa_off);
    }

    /// Several [`Backend::mean`]s over the same length: `metrics[slot] = mean(x[..n])` for
    /// every `(x, slot)`. Bitwise those calls (the default).
    fn means(&self, n: usize, xs: &[(&Self::Buf, usize)], metrics: &mut Self::Buf) {
        for &(x, slot) in xs {
            self.mean(n, x, metrics, slot);
        }
    }

    // ----- dense layers --------------------------------------------------------------------

    /// `y = act(x · Wᵀ + b)`: `x` is `rows × in`, `y` is `rows × out`, `(W, b)` = `layer` of
    /// `params`. Each output is `act(dot(x_r, W_o) + b_o)` (the bias added after the sum).
    fn linear_forward(&self, layer: Layer, params: &Self::Buf, x: &Self::Buf, rows: usize, act: Act, y: &mut Self::Buf);
    /// Data gradient: `dx = (dy · W) ⊙ mask`, `dy` is `rows × out`, `dx` is `rows × in`;
    /// `mask = [x > 0]` elementwise when `relu_input = Some(x)` (the layer's input was the output
    /// `x` of a ReLU: this fuses the previous layer's activation backward), else 1.
    fn linear_backward_data(
        &self,
        layer: Layer,
        params: &Self::Buf,
        dy: &Self::Buf,
        rows: usize,
        relu_input: Option<&Self::Buf>,
        dx: &mut Self::Buf,
    );
    /// Parameter gradient, written into `layer`'s slots of the flat gradient buffer `grads`
    /// (other slots untouched): `dW = dyᵀ · x` (`[out × in]`), `db = Σ_rows dy`.
    fn linear_backward_params(&self, layer: Layer, x: &Self::Buf, dy: &Self::Buf, rows: usize, grads: &mut Self::Buf);

    /// A whole MLP forward keeping every layer's activations (the tape a backward pass needs):
    /// `outs[l]` = output of layer `l` (`rows × sizes[l+1]`), `outs[0]` computed from `x`.
    /// Bitwise the chain of [`Backend::linear_forward`] calls the default records.
    fn mlp_forward(&self, net: &MlpLayout, params: &Self::Buf, x: &Self::Buf, rows: usize, outs: &mut [Self::Buf]) {
        assert_eq!(outs.len(), net.n_layers(), "mlp_forward: one output per layer");
        for l in 0..net.n_layers() {
            let (done, rest) = outs.split_at_mut(l);
            let input = if l == 0 { x } else { &done[l - 1] };
            self.linear_forward(net.layer(l), params, input, rows, net.act(l), &mut rest[0]);
        }
    }
    /// [`Backend::mlp_forward`] of two networks of one layout on a shared input (the twin
    /// critics): `outs[m]` from `params[m]`. Bitwise two `mlp_forward` calls.
    fn mlp_forward_pair(
        &self,
        net: &MlpLayout,
        params: [&Self::Buf; 2],
        x: &Self::Buf,
        rows: usize,
        outs: [&mut [Self::Buf]; 2],
    ) {
        let [o0, o1] = outs;
        assert!(o0.len() == net.n_layers() && o1.len() == net.n_layers(), "mlp_forward_pair: one output per layer");
        for l in 0..net.n_layers() {
            let (d0, r0) = o0.split_at_mut(l);
            let (d1, r1) = o1.split_at_mut(l);
            let input = if l == 0 { [x, x] } else { [&d0[l - 1], &d1[l - 1]] };
            self.linear_forward_pair(net.layer(l), params, input, rows, net.act(l), [&mut r0[0], &mut r1[0]]);
        }
    }

    /// [`Backend::mlp_forward`] of two networks with the same input and hidden layers but heads
    /// of any widths (the value network and the policy) on a shared input: `outs[m]` from
    /// `params[m]` with `nets[m]`. Bitwise two `mlp_forward` calls (the default).
    fn mlp_forward_two(
        &self,
        nets: [&MlpLayout; 2],
        params: [&Self::Buf; 2],
        x: &Self::Buf,
        rows: usize,
        outs: [&mut [Self::Buf]; 2],
    ) {
        let [o0, o1] = outs;
        self.mlp_forward(nets[0], params[0], x, rows, o0);
        self.mlp_forward(nets[1], params[1], x, rows, o1);
    }

    /// A hidden layer's whole backward: [`Backend::linear_backward_params`] into `grads`, then
    /// [`Backend::linear_backward_data`] with the ReLU mask of the layer's input `x` into `dx`
    /// (the layer input was a ReLU output). Both read `dy`; a GPU backend records them as one
    /// dispatch. Bitwise those two calls (the default).
    #[allow(clippy::too_many_arguments)]
    fn linear_backward(
        &self,
        layer: Layer,
        params: &Self::Buf,
        x: &Self::Buf,
        dy: &Self::Buf,
        rows: usize,
        grads: &mut Self::Buf,
        dx: &mut Self::Buf,
    ) {
        self.linear_backward_params(layer, x, dy, rows, grads);
        self.linear_backward_data(layer, params, dy, rows, Some(x), dx);
    }
    /// [`Backend::linear_backward`] for both members of a pair. Bitwise
    /// [`Backend::linear_backward_params_pair`] then [`Backend::linear_backward_data_pair`].
    #[allow(clippy::too_many_arguments)]
    fn linear_backward_pair(
        &self,
        layer: Layer,
        params: [&Self::Buf; 2],
        x: [&Self::Buf; 2],
        dy: [&Self::Buf; 2],
        rows: usize,
        grads: [&mut Self::Buf; 2],
        dx: [&mut Self::Buf; 2],
    ) {
        self.linear_backward_params_pair(layer, x, dy, rows, grads);
        self.linear_backward_data_pair(layer, params, dy, rows, Some(x), dx);
    }
    /// [`Backend::linear_backward`] of two different layers (π's and V's heads, which read the
    /// same hidden shape) as one op: member `m` is layer `layers[m]` with `params[m]`, `x[m]`,
    /// `dy[m]` into `grads[m]`, `dx[m]`. Bitwise the two single ops.
    #[allow(clippy::too_many_arguments)]
    fn linear_backward_two(
        &self,
        layers: [Layer; 2],
        params: [&Self::Buf; 2],
        x: [&Self::Buf; 2],
        dy: [&Self::Buf; 2],
        rows: usize,
        grads: [&mut Self::Buf; 2],
        dx: [&mut Self::Buf; 2],
    ) {
        let ([g0, g1], [d0, d1]) = (grads, dx);
        self.linear_backward(layers[0], params[0], x[0], dy[0], rows, g0, d0);
        self.linear_backward(layers[1], params[1], x[1], dy[1], rows, g1, d1);
    }
    /// The input layer of the critics' two backward passes as one op:
    /// [`Backend::linear_backward_params_pair`] of `(x, dy)` into `grads` and, beside it,
    /// [`Backend::linear_backward_data_pair_sum`] of the second batch's `dy2` into `out`
    /// (`cols` columns from `col_off`). Bitwise those two ops.
    #[allow(clippy::too_many_arguments)]
    fn linear_backward_params_pair_and_sum(
        &self,
        layer: Layer,
        params: [&Self::Buf; 2],
        x: [&Self::Buf; 2],
        dy: [&Self::Buf; 2],
        rows: usize,
        grads: [&mut Self::Buf; 2],
        (dy2, col_off, cols, out): ([&Self::Buf; 2], usize, usize, &mut Self::Buf),
    ) {
        self.linear_backward_params_pair(layer, x, dy, rows, grads);
        self.linear_backward_data_pair_sum(layer, params, dy2, rows, col_off, cols, out);
    }
    /// [`Backend::linear_backward_pair`] of the twins on one batch and, beside it through the same
    /// weights, their masked data gradient on a second batch of as many rows
    /// ([`Backend::linear_backward_data_pair`] with `beside`): the critics' own backward on
    /// (s, a) and the policy gradient's pass through them on (s, ã), which are independent. Bitwise
    /// those two ops (a GPU backend records one dispatch).
    #[allow(clippy::too_many_arguments)]
    fn linear_backward_pair_beside(
        &self,
        layer: Layer,
        params: [&Self::Buf; 2],
        x: [&Self::Buf; 2],
        dy: [&Self::Buf; 2],
        rows: usize,
        grads: [&mut Self::Buf; 2],
        dx: [&mut Self::Buf; 2],
        beside: DataGradPair<'_, Self>,
    ) {
        self.linear_backward_pair(layer, params, x, dy, rows, grads, dx);
        self.linear_backward_data_pair(layer, params, beside.dy, rows, Some(beside.relu_input), beside.dx);
    }

    // ----- paired dense layers (the twin critics as one ensemble) ---------------------------
    //
    // Two networks of the same shape evaluated together: member `m` uses `params[m]`, `x[m]`,
    // … exactly as the single op would, so the results are bitwise those of two single calls
    // (the default implementations are those two calls; a GPU backend records one dispatch).

    /// [`Backend::linear_forward`] for both members: `y[m] = act(x[m] · W_mᵀ + b_m)`.
    fn linear_forward_pair(
        &self,
        layer: Layer,
        params: [&Self::Buf; 2],
        x: [&Self::Buf; 2],
        rows: usize,
        act: Act,
        y: [&mut Self::Buf; 2],
    ) {
        let [y0, y1] = y;
        self.linear_forward(layer, params[0], x[0], rows, act, y0);
        self.linear_forward(layer, params[1], x[1], rows, act, y1);
    }
    /// [`Backend::linear_backward_data`] for both members.
    fn linear_backward_data_pair(
        &self,
        layer: Layer,
        params: [&Self::Buf; 2],
        dy: [&Self::Buf; 2],
        rows: usize,
        relu_input: Option<[&Self::Buf; 2]>,
        dx: [&mut Self::Buf; 2],
    ) {
        let [dx0, dx1] = dx;
        self.linear_backward_data(layer, params[0], dy[0], rows, relu_input.map(|r| r[0]), dx0);
        self.linear_backward_data(layer, params[1], dy[1], rows, relu_input.map(|r| r[1]), dx1);
    }
    /// [`Backend::linear_backward_params`] for both members.
    fn linear_backward_params_pair(
        &self,
        layer: Layer,
        x: [&Self::Buf; 2],
        dy: [&Self::Buf; 2],
        rows: usize,
        grads: [&mut Self::Buf; 2],
    ) {
        let [g0, g1] = grads;
        self.linear_backward_params(layer, x[0], dy[0], rows, g0);
        self.linear_backward_params(layer, x[1], dy[1], rows, g1);
    }
    /// The summed input gradient of both members, restricted to columns
    /// `col_off .. col_off + cols`: `out[r·cols + j] = dx₀[r, col_off + j] + dx₁[r, col_off + j]`
    /// with `dx_m = dy[m] · W_m` (no ReLU mask: the layer's input is the network input). This is
    /// how the policy gradient reaches ã through both critics. Bitwise the two
    /// [`Backend::linear_backward_data`] calls (as a [`Backend::linear_backward_data_pair`]),
    /// [`Backend::add_assign`] (`dx₀ += dx₁`) and
    /// [`Backend::copy_cols`] that the default records.
    #[allow(clippy::too_many_arguments)]
    fn linear_backward_data_pair_sum(
        &self,
        layer: Layer,
        params: [&Self::Buf; 2],
        dy: [&Self::Buf; 2],
        rows: usize,
        col_off: usize,
        cols: usize,
        out: &mut Self::Buf,
    ) {
        assert!(col_off + cols <= layer.in_dim, "linear_backward_data_pair_sum: columns out of range");
        let n = rows * layer.in_dim;
        let (mut dx0, mut dx1) = (self.alloc(n), self.alloc(n));
        self.linear_backward_data_pair(layer, params, dy, rows, None, [&mut dx0, &mut dx1]);
        self.add_assign(n, &mut dx0, &dx1);
        self.copy_cols(rows, cols, &dx0, layer.in_dim, col_off, out, cols, 0);
    }
    /// [`Backend::half_mse_grad`] for two predictions of one target: `J_m` into
    /// `metrics[slots[m]]`, `grad[m] = (pred[m] − target) / n`.
    fn half_mse_grad_pair(
        &self,
        n: usize,
        pred: [&Self::Buf; 2],
        target: &Self::Buf,
        grad: [&mut Self::Buf; 2],
        metrics: &mut Self::Buf,
        slots: [usize; 2],
    ) {
        let [g0, g1] = grad;
        self.half_mse_grad(n, pred[0], target, g0, metrics, slots[0]);
        self.half_mse_grad(n, pred[1], target, g1, metrics, slots[1]);
    }

    // ----- the policy head -----------------------------------------------------------------

    /// Tanh-Gaussian sample. `head` is `rows × 2A`: columns `0..A` are μ, `A..2A` the raw log σ.
    /// With `ls = clamp(raw, LOG_STD_MIN, LOG_STD_MAX)`, `σ = exp(ls)`, `u = μ + σ·ε`
    /// (`eps` is `rows × A`):
    /// `a = tanh(u)` (`rows × A`) and
    /// `logp[r] = Σ_j (−½ε² − ls − ½ln 2π − 2(ln 2 − u − softplus(−2u)))`, the last term being
    /// the stable form of `ln(1 − tanh²u)`.
    #[allow(clippy::too_many_arguments)]
    fn tanh_gaussian_sample(
        &self,
        rows: usize,
        act_dim: usize,
        head: &Self::Buf,
        eps: &Self::Buf,
        a: &mut Self::Buf,
        logp: &mut Self::Buf,
    );
    /// Backward of [`Backend::tanh_gaussian_sample`] (ε fixed, reparameterised): given upstream
    /// `g_a` (`rows × A`) and `g_logp` (`rows`), writes `d_head` (`rows × 2A`):
    /// `du = g_a·(1 − a²) + 2a·g_logp` (d logp/du = −d ln(1 − tanh²u)/du = 2·tanh u), `dμ = du`,
    /// `d raw = (du·σ·ε − g_logp) · [LOG_STD_MIN ≤ raw ≤ LOG_STD_MAX]`.
    #[allow(clippy::too_many_arguments)]
    fn tanh_gaussian_backward(
        &self,
        rows: usize,
        act_dim: usize,
        head: &Self::Buf,
        eps: &Self::Buf,
        a: &Self::Buf,
        g_a: &Self::Buf,
        g_logp: &Self::Buf,
        d_head: &mut Self::Buf,
    );

    // ----- losses --------------------------------------------------------------------------

    /// The soft value target of J_V: `out = min(q1, q2) − α·logp`, `α = alpha[0]`.
    fn soft_value_target(
        &self,
        n: usize,
        q1: &Self::Buf,
        q2: &Self::Buf,
        logp: &Self::Buf,
        alpha: &Self::Buf,
        out: &mut Self::Buf,
    );
    /// `J = ½·mean((pred − target)²)` into `metrics[slot]`; `grad = (pred − target) / n`.
    #[allow(clippy::too_many_arguments)]
    fn half_mse_grad(
        &self,
        n: usize,
        pred: &Self::Buf,
        target: &Self::Buf,
        grad: &mut Self::Buf,
        metrics: &mut Self::Buf,
        slot: usize,
    );
    /// The value loss of SAC-v1 in one op: [`Backend::soft_value_target`] of `(q1, q2, logp,
    /// alpha)` into `target`, then [`Backend::half_mse_grad`] of `pred` against it (`J_V` into
    /// `metrics[slot]`, its gradient into `grad`). Bitwise those two calls (the default).
    #[allow(clippy::too_many_arguments)]
    fn value_loss_grad(
        &self,
        n: usize,
        pred: &Self::Buf,
        (q1, q2, logp, alpha): (&Self::Buf, &Self::Buf, &Self::Buf, &Self::Buf),
        target: &mut Self::Buf,
        grad: &mut Self::Buf,
        metrics: &mut Self::Buf,
        slot: usize,
    ) {
        self.soft_value_target(n, q1, q2, logp, alpha, target);
        self.half_mse_grad(n, pred, target, grad, metrics, slot);
    }
    /// Policy loss `J_π = mean(α·logp − min(q1, q2))` into `metrics[slot]`, and its gradients:
    /// `g_q1 = −[q1 ≤ q2]/n`, `g_q2 = −[q1 > q2]/n` (a tie goes to q1), `g_logp = α/n`.
    #[allow(clippy::too_many_arguments)]
    fn policy_loss_grad(
        &self,
        n: usize,
        q1: &Self::Buf,
        q2: &Self::Buf,
        logp: &Self::Buf,
        alpha: &Self::Buf,
        g_q1: &mut Self::Buf,
        g_q2: &mut Self::Buf,
        g_logp: &mut Self::Buf,
        metrics: &mut Self::Buf,
        slot: usize,
    );
    /// SAC-v1's value and policy losses, which read the same (q1, q2, logp, α) = (Q₁(s, ã),
    /// Q₂(s, ã), log π(ã|s), α), as one op: [`Backend::value_loss_grad`] of `pred` into
    /// `(target, grad)` and `metrics[slots[0]]`, then [`Backend::policy_loss_grad`] into
    /// `(g_q1, g_q2, g_logp)` and `metrics[slots[1]]`. Bitwise those two.
    #[allow(clippy::too_many_arguments)]
    fn value_and_policy_loss_grad(
        &self,
        n: usize,
        pred: &Self::Buf,
        soft: (&Self::Buf, &Self::Buf, &Self::Buf, &Self::Buf),
        (target, grad): (&mut Self::Buf, &mut Self::Buf),
        (g_q1, g_q2, g_logp): (&mut Self::Buf, &mut Self::Buf, &mut Self::Buf),
        metrics: &mut Self::Buf,
        slots: [usize; 2],
    ) {
        self.value_loss_grad(n, pred, soft, target, grad, metrics, slots[0]);
        let (q1, q2, logp, alpha) = soft;
        self.policy_loss_grad(n, q1, q2, logp, alpha, g_q1, g_q2, g_logp, metrics, slots[1]);
    }
    /// Temperature loss `J(α) = mean(−α(logp + H̄))` into `metrics[slot]`, and its gradient
    /// with respect to `log α` (the optimised parameter): `g_log_alpha[0] = −α·mean(logp + H̄)`.
    #[allow(clippy::too_many_arguments)]
    fn alpha_loss_grad(
        &self,
        n: usize,
        logp: &Self::Buf,
        alpha: &Self::Buf,
        target_entropy: f32,
        g_log_alpha: &mut Self::Buf,
        metrics: &mut Self::Buf,
        slot: usize,
    );

    /// The averaged SAC-v1 target over K value-network parameter sets:
    /// `y = r + (γ·(1 − d)) · v̄`, `v̄ = (V_1(s') + V_2(s') + … + V_K(s')) / K`, summed left to
    /// right in the order of `sets`, each `V_k` the MLP `net` with the parameters at
    /// `sets[k] = (buffer, offset)` (the flat layout of `net` starting at element `offset`, so K
    /// sets may share one contiguous buffer, as the snapshot ring keeps them).
    /// `s2` is `rows × in`, `r`, `d`, `y` are `rows`. With K = 1 the result must be bitwise the
    /// value computed from [`Backend::linear_forward`] chains and that formula.
    #[allow(clippy::too_many_arguments)]
    fn averaged_value_target(
        &self,
        net: &MlpLayout,
        sets: &[(&Self::Buf, usize)],
        s2: &Self::Buf,
        r: &Self::Buf,
        d: &Self::Buf,
        gamma: f32,
        rows: usize,
        y: &mut Self::Buf,
    );
    /// The averaged SAC-v2 target over K twin-Q parameter sets:
    /// `y = r + (γ·(1 − d)) · (q̄ − α·logp2)`, `q̄ = (m_1 + … + m_K) / K`,
    /// `m_k = min(Q(sets[k][0]; s2a2), Q(sets[k][1]; s2a2))`, summed in the order of `sets`
    /// (each member a `(buffer, offset)` as in [`Backend::averaged_value_target`]).
    /// `s2a2` is `rows × (obs + act)` (= concat(s', a'), a' ~ π(·|s')), `logp2` its log-prob.
    #[allow(clippy::too_many_arguments)]
    fn averaged_twin_q_target(
        &self,
        net: &MlpLayout,
        sets: &[[(&Self::Buf, usize); 2]],
        s2a2: &Self::Buf,
        logp2: &Self::Buf,
        alpha: &Self::Buf,
        r: &Self::Buf,
        d: &Self::Buf,
        gamma: f32,
        rows: usize,
        y: &mut Self::Buf,
    );

    // ----- optimisation --------------------------------------------------------------------

    /// Adam over a whole flat buffer (see [`AdamStep`]); `p`, `m`, `v` updated in place.
    fn adam(&self, p: &mut Self::Buf, g: &Self::Buf, m: &mut Self::Buf, v: &mut Self::Buf, h: AdamStep);
    /// Polyak averaging over a whole buffer: `target ← τ·online + (1 − τ)·target`.
    fn polyak(&self, target: &mut Self::Buf, online: &Self::Buf, tau: f32);
    /// [`Backend::adam`] on several flat buffers with the same scalars (every network of a
    /// step), each followed by its Polyak update `target ← τ·p + (1 − τ)·target` of the freshly
    /// updated parameters when given. Bitwise those [`Backend::adam`] / [`Backend::polyak`]
    /// calls in order (the default); a GPU backend records one dispatch.
    fn adam_many(&self, sets: &mut [AdamSet<'_, Self>], h: AdamStep) {
        for s in sets.iter_mut() {
            self.adam(s.p, s.g, s.m, s.v, h);
            if let Some((t, tau)) = s.polyak.as_mut() {
                self.polyak(t, s.p, *tau);
            }
        }
    }
}

/// The buffers of one [`Backend::adam_many`] member: parameters, gradient, Adam moments, and an
/// optional Polyak target `(target, τ)` that follows the updated parameters.
pub struct AdamSet<'a, B: Backend + ?Sized> {
    pub p: &'a mut B::Buf,
    pub g: &'a B::Buf,
    pub m: &'a mut B::Buf,
    pub v: &'a mut B::Buf,
    pub polyak: Option<(&'a mut B::Buf, f32)>,
}

/// The second batch of [`Backend::linear_backward_pair_beside`]: `dx[m] = (dy[m] · W_m) ⊙
/// [relu_input[m] > 0]` for both members.
pub struct DataGradPair<'a, B: Backend + ?Sized> {
    pub dy: [&'a B::Buf; 2],
    pub relu_input: [&'a B::Buf; 2],
    pub dx: [&'a mut B::Buf; 2],
}

/// One destination of [`Backend::sample_and_gather`]: `dst` (row stride `stride`) receives, for
/// each `(src, cols, col_off)`, the gathered rows of `src` in columns `col_off .. col_off + cols`.
pub struct GatherInto<'a, B: Backend + ?Sized> {
    pub dst: &'a mut B::Buf,
    pub stride: usize,
    pub from: Vec<(&'a B::Buf, usize, usize)>,
}

/// Where a draw of normals comes from: `draws::normal(seed, stream, step, elem_offset + i)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NoiseAt {
    pub seed: u64,
    pub stream: u64,
    pub step: u32,
    pub elem_offset: u32,
}

/// A buffer holding `data`.
pub fn buffer_from<B: Backend>(b: &B, data: &[f32]) -> B::Buf {
    let mut buf = b.alloc(data.len());
    b.upload(&mut buf, 0, data);
    buf
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_layout_offsets() {
        let net = MlpLayout::with_hidden(11, &[256, 256], 6);
        let l: Vec<Layer> = net.layers().collect();
        assert_eq!(l[0], Layer { in_dim: 11, out_dim: 256, offset: 0 });
        assert_eq!(l[0].bias_offset(), 256 * 11);
        assert_eq!(l[1].offset, 256 * 12);
        assert_eq!(l[2].offset, 256 * 12 + 256 * 257);
        assert_eq!(net.n_params(), 256 * 12 + 256 * 257 + 6 * 257);
        assert_eq!((net.act(0), net.act(1), net.act(2)), (Act::Relu, Act::Relu, Act::Identity));
    }

    #[test]
    fn init_is_pytorch_default_and_pure() {
        let net = MlpLayout::with_hidden(11, &[256], 1);
        let p = net.init_params(7, draws::NET_V);
        assert_eq!(p, net.init_params(7, draws::NET_V), "init is a pure function of (seed, net)");
        assert_ne!(p, net.init_params(7, draws::NET_PI), "networks use different streams");
        for layer in net.layers() {
            let bound = 1.0 / (layer.in_dim as f64).sqrt();
            let vals = &p[layer.offset..layer.offset + layer.n_params()];
            assert!(vals.iter().all(|&v| (v as f64).abs() <= bound), "uniform within ±1/√fan_in");
            if vals.len() > 1000 {
                let n = vals.len() as f64;
                let mean = vals.iter().map(|&v| v as f64).sum::<f64>() / n;
                let var = vals.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n;
                assert!(mean.abs() < 0.02 * bound, "mean {mean}");
                assert!((var / (bound * bound / 3.0) - 1.0).abs() < 0.05, "variance {var}");
            }
        }
        // The documented mapping, element by element.
        let w = crate::rng::block(7, crate::rng::streams::INIT + draws::NET_V, 1);
        let bound = draws::init_bound(11);
        assert_eq!(p[5], bound * (2.0 * crate::rng::uniform_f32(w[1]) - 1.0));
    }

    #[test]
    fn counter_mapping() {
        assert_eq!(draws::counter(3, 5), (3u64 << 32) | 5);
        let w = crate::rng::block(1, crate::rng::streams::MINIBATCH, draws::counter(2, 1));
        assert_eq!(draws::minibatch_index(1, 2, 6, 1000), crate::rng::below(1000, w[2]));
        let w = crate::rng::block(1, crate::rng::streams::UPDATE_NOISE, draws::counter(4, 2));
        let (c, s) = crate::rng::normal_pair(w[2], w[3]);
        assert_eq!(draws::normal(1, crate::rng::streams::UPDATE_NOISE, 4, 10), c);
        assert_eq!(draws::normal(1, crate::rng::streams::UPDATE_NOISE, 4, 11), s);
        assert_eq!(draws::normal_group(1, crate::rng::streams::UPDATE_NOISE, 4, 2)[2], c);
    }

    #[test]
    fn cpu_backend_suite() {
        // The whole generic suite also runs under `cargo test --lib backend`.
        let b = CpuBackend::new();
        testsuite::buffers_and_elementwise(&b);
        testsuite::linear_forward(&b);
        testsuite::linear_backward_data(&b);
        testsuite::linear_backward_params(&b);
        testsuite::tanh_gaussian_backward(&b);
        testsuite::averaged_value_target(&b);
        testsuite::adam_golden(&b);
    }
}
