//! A network as the learner holds it ([`Net`]: parameters, gradients, Adam moments, all flat in
//! the layout of [`crate::backend`]) and the forward/backward chain of an MLP over backend ops
//! ([`Tape`]).

use crate::backend::{AdamSet, AdamStep, Backend, DataGradPair, MlpLayout};

/// One trained network: flat parameters plus their gradient and Adam moments (same layout).
pub struct Net<B: Backend> {
    pub layout: MlpLayout,
    pub params: B::Buf,
    pub grads: B::Buf,
    /// Adam's first moment.
    pub m: B::Buf,
    /// Adam's second moment.
    pub v: B::Buf,
}

impl<B: Backend> Net<B> {
    /// PyTorch-default initialisation from stream `INIT + net_index`, zero moments.
    pub fn new(b: &B, layout: MlpLayout, seed: u64, net_index: u64) -> Self {
        let n = layout.n_params();
        let p = layout.init_params(seed, net_index);
        let mut params = b.alloc(n);
        b.upload(&mut params, 0, &p);
        Self { params, grads: b.alloc(n), m: b.alloc(n), v: b.alloc(n), layout }
    }

    /// One Adam step on the whole flat buffer.
    pub fn adam(&mut self, b: &B, h: AdamStep) {
        b.adam(&mut self.params, &self.grads, &mut self.m, &mut self.v, h);
    }

    /// This network as a member of [`Backend::adam_many`], with an optional Polyak target.
    pub fn adam_set<'a>(&'a mut self, polyak: Option<(&'a mut B::Buf, f32)>) -> AdamSet<'a, B> {
        AdamSet { p: &mut self.params, g: &self.grads, m: &mut self.m, v: &mut self.v, polyak }
    }
}

/// The activations of one MLP forward pass, kept for its backward pass.
pub struct Tape<B: Backend> {
    /// `outs[l]` = output of layer `l` (post-activation), `rows × sizes[l+1]`. The last one is
    /// the network output.
    pub outs: Vec<B::Buf>,
    /// `deltas[l]` = gradient w.r.t. layer `l`'s pre-activation, for the hidden layers.
    deltas: Vec<B::Buf>,
    rows: usize,
}

/// The floats [`Tape::new`] allocates for `rows` rows of `layout` (saturating): every layer's
/// output and every hidden layer's gradient.
pub(crate) fn tape_floats(layout: &MlpLayout, rows: usize) -> usize {
    let s = &layout.sizes;
    let hidden = s[1..s.len() - 1].iter().fold(0usize, |a, &w| a.saturating_add(w));
    rows.saturating_mul(hidden.saturating_mul(2).saturating_add(layout.out_dim()))
}

impl<B: Backend> Tape<B> {
    pub fn new(b: &B, layout: &MlpLayout, rows: usize) -> Self {
        let nl = layout.n_layers();
        Self {
            outs: (0..nl).map(|l| b.alloc(rows * layout.sizes[l + 1])).collect(),
            deltas: (0..nl - 1).map(|l| b.alloc(rows * layout.sizes[l + 1])).collect(),
            rows,
        }
    }

    /// The network output of the last forward pass.
    pub fn out(&self) -> &B::Buf {
        self.outs.last().unwrap()
    }

    /// `outs = MLP(x)` (one fused op; bitwise the chain of layer forwards).
    pub fn forward(&mut self, b: &B, layout: &MlpLayout, params: &B::Buf, x: &B::Buf) {
        b.mlp_forward(layout, params, x, self.rows, &mut self.outs);
    }

    /// Backward from `dy` (gradient w.r.t. the network output) through the last forward pass:
    /// writes the parameter gradient into `grads` if given and the input gradient into `dx` if
    /// given. `x` must be the forward's input.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &mut self,
        b: &B,
        layout: &MlpLayout,
        params: &B::Buf,
        x: &B::Buf,
        dy: &B::Buf,
        mut grads: Option<&mut B::Buf>,
        dx: Option<&mut B::Buf>,
    ) {
        let nl = layout.n_layers();
        let rows = self.rows;
        let mut dx = dx;
        for l in (0..nl).rev() {
            let layer = layout.layer(l);
            let (lower, upper) = self.deltas.split_at_mut(l);
            let delta: &B::Buf = if l + 1 == nl { dy } else { &upper[0] };
            let input = if l == 0 { x } else { &self.outs[l - 1] };
            match (grads.as_deref_mut(), l > 0) {
                // Both gradients of a hidden layer in one op; the data gradient fuses
                // (δ_l · W_l) ⊙ relu'(out_{l-1}).
                (Some(g), true) => b.linear_backward(layer, params, input, delta, rows, g, &mut lower[l - 1]),
                (g, _) => {
                    if let Some(g) = g {
                        b.linear_backward_params(layer, input, delta, rows, g);
                    }
                    if l > 0 {
                        b.linear_backward_data(layer, params, delta, rows, Some(&self.outs[l - 1]), &mut lower[l - 1]);
                    } else if let Some(dx) = dx.as_deref_mut() {
                        b.linear_backward_data(layer, params, delta, rows, None, dx);
                    }
                }
            }
        }
    }
}

/// A single trained scalar (log α): value, gradient and Adam moments, one element each.
pub struct ScalarParam<B: Backend> {
    pub params: B::Buf,
    pub grads: B::Buf,
    pub m: B::Buf,
    pub v: B::Buf,
}

impl<B: Backend> ScalarParam<B> {
    pub fn new(b: &B, value: f32) -> Self {
        let mut params = b.alloc(1);
        b.upload(&mut params, 0, &[value]);
        Self { params, grads: b.alloc(1), m: b.alloc(1), v: b.alloc(1) }
    }

    pub fn adam(&mut self, b: &B, h: AdamStep) {
        b.adam(&mut self.params, &self.grads, &mut self.m, &mut self.v, h);
    }

    /// This scalar as a member of [`Backend::adam_many`].
    pub fn adam_set(&mut self) -> AdamSet<'_, B> {
        AdamSet { p: &mut self.params, g: &self.grads, m: &mut self.m, v: &mut self.v, polyak: None }
    }
}

/// The twin critics' forward through the paired ops (one ensemble op per layer): tape `t[m]`
/// gets the activations of the network with `params[m]` on the shared input `x`. Bitwise two
/// [`Tape::forward`] calls.
pub fn forward_pair<B: Backend>(b: &B, layout: &MlpLayout, params: [&B::Buf; 2], x: &B::Buf, t: [&mut Tape<B>; 2]) {
    let [t0, t1] = t;
    assert_eq!(t0.rows, t1.rows, "paired tapes of different batch sizes");
    b.mlp_forward_pair(layout, params, x, t0.rows, [&mut t0.outs, &mut t1.outs]);
}

/// Forward tapes of two networks that share the input and hidden shapes (V and π on s), as one
/// backend op ([`Backend::mlp_forward_two`]).
pub fn forward_two<B: Backend>(
    b: &B,
    layouts: [&MlpLayout; 2],
    params: [&B::Buf; 2],
    x: &B::Buf,
    t: [&mut Tape<B>; 2],
) {
    let [t0, t1] = t;
    assert_eq!(t0.rows, t1.rows, "tapes of different batch sizes");
    b.mlp_forward_two(layouts, params, x, t0.rows, [&mut t0.outs, &mut t1.outs]);
}

/// The twin critics' backward through the paired ops, from `dy[m]` through the last
/// [`forward_pair`] on `x`: parameter gradients into `grads[m]` if given and, if `dx_sum =
/// (col_off, cols, out)` is given, the SUM of both networks' input gradients restricted to those
/// columns into `out` (`rows × cols`; how the policy gradient reaches ã through min(Q₁, Q₂)).
/// Bitwise two [`Tape::backward`] calls followed by the sum and the column copy.
#[allow(clippy::too_many_arguments)]
pub fn backward_pair<B: Backend>(
    b: &B,
    layout: &MlpLayout,
    params: [&B::Buf; 2],
    x: &B::Buf,
    dy: [&B::Buf; 2],
    t: [&mut Tape<B>; 2],
    mut grads: Option<[&mut B::Buf; 2]>,
    dx_sum: Option<(usize, usize, &mut B::Buf)>,
) {
    let [t0, t1] = t;
    let nl = layout.n_layers();
    let rows = t0.rows;
    let mut dx_sum = dx_sum;
    for l in (0..nl).rev() {
        let layer = layout.layer(l);
        let (lo0, up0) = t0.deltas.split_at_mut(l);
        let (lo1, up1) = t1.deltas.split_at_mut(l);
        let delta: [&B::Buf; 2] = if l + 1 == nl { dy } else { [&up0[0], &up1[0]] };
        let input: [&B::Buf; 2] = if l == 0 { [x, x] } else { [&t0.outs[l - 1], &t1.outs[l - 1]] };
        match (grads.as_mut(), l > 0) {
            (Some([g0, g1]), true) => {
                b.linear_backward_pair(
                    layer,
                    params,
                    input,
                    delta,
                    rows,
                    [&mut **g0, &mut **g1],
                    [&mut lo0[l - 1], &mut lo1[l - 1]],
                );
            }
            (g, _) => {
                if let Some([g0, g1]) = g {
                    b.linear_backward_params_pair(layer, input, delta, rows, [&mut **g0, &mut **g1]);
                }
                if l > 0 {
                    b.linear_backward_data_pair(
                        layer,
                        params,
                        delta,
                        rows,
                        Some(input),
                        [&mut lo0[l - 1], &mut lo1[l - 1]],
                    );
                } else if let Some((off, cols, out)) = dx_sum.as_mut() {
                    b.linear_backward_data_pair_sum(layer, params, delta, rows, *off, *cols, out);
                }
            }
        }
    }
}

/// Two passes of the twin critics' backward, interleaved layer by layer: on `x` from `dy` with
/// the parameter gradients into `grads` (the critic loss), and beside it, through the tapes `t2`
/// of a second forward pair, from `dy2` with
/// only the summed input gradient's columns into `dx_sum` (the policy gradient through
/// min(Q₁, Q₂)). The two are independent; each layer of both goes through one op
/// ([`Backend::linear_backward_pair_beside`], the input layer
/// [`Backend::linear_backward_params_pair_and_sum`]). Bitwise two [`backward_pair`] calls.
#[allow(clippy::type_complexity)] // two passes of (input, output gradients, tapes, outputs)
pub fn backward_pair_beside<B: Backend>(
    b: &B,
    layout: &MlpLayout,
    params: [&B::Buf; 2],
    (x, dy, t, grads): (&B::Buf, [&B::Buf; 2], [&mut Tape<B>; 2], [&mut B::Buf; 2]),
    (dy2, t2, dx_sum): ([&B::Buf; 2], [&mut Tape<B>; 2], (usize, usize, &mut B::Buf)),
) {
    let ([t0, t1], [u0, u1], [g0, g1]) = (t, t2, grads);
    let rows = t0.rows;
    assert!(
        t1.rows == rows && u0.rows == rows && u1.rows == rows,
        "backward_pair_beside: tapes of different batch sizes"
    );
    let (off, cols, out) = dx_sum;
    for l in (0..layout.n_layers()).rev() {
        let layer = layout.layer(l);
        let top = l + 1 == layout.n_layers();
        let (lo0, up0) = t0.deltas.split_at_mut(l);
        let (lo1, up1) = t1.deltas.split_at_mut(l);
        let (mo0, vp0) = u0.deltas.split_at_mut(l);
        let (mo1, vp1) = u1.deltas.split_at_mut(l);
        let delta: [&B::Buf; 2] = if top { dy } else { [&up0[0], &up1[0]] };
        let delta2: [&B::Buf; 2] = if top { dy2 } else { [&vp0[0], &vp1[0]] };
        if l > 0 {
            let beside = DataGradPair {
                dy: delta2,
                relu_input: [&u0.outs[l - 1], &u1.outs[l - 1]],
                dx: [&mut mo0[l - 1], &mut mo1[l - 1]],
            };
            let input = [&t0.outs[l - 1], &t1.outs[l - 1]];
            b.linear_backward_pair_beside(
                layer,
                params,
                input,
                delta,
                rows,
                [&mut *g0, &mut *g1],
                [&mut lo0[l - 1], &mut lo1[l - 1]],
                beside,
            );
        } else {
            let sum = (delta2, off, cols, &mut *out);
            b.linear_backward_params_pair_and_sum(layer, params, [x, x], delta, rows, [&mut *g0, &mut *g1], sum);
        }
    }
}

/// The backward of two networks that share the input and hidden shapes (π and V on s), each from
/// its own output gradient `dy[m]` through the last [`forward_two`] (or two forwards) on `x`:
/// parameter gradients into `grads[m]`. Layers the two have alike (the hidden layers and the
/// input layer) go through the paired ops, one op for both; the heads, which differ, through
/// [`Backend::linear_backward_two`].
/// Bitwise two [`Tape::backward`] calls.
#[allow(clippy::too_many_arguments)]
pub fn backward_two<B: Backend>(
    b: &B,
    layouts: [&MlpLayout; 2],
    params: [&B::Buf; 2],
    x: &B::Buf,
    dy: [&B::Buf; 2],
    t: [&mut Tape<B>; 2],
    grads: [&mut B::Buf; 2],
) {
    let [t0, t1] = t;
    let [g0, g1] = grads;
    let nl = layouts[0].n_layers();
    assert_eq!(nl, layouts[1].n_layers(), "backward_two: networks of different depths");
    assert_eq!(t0.rows, t1.rows, "tapes of different batch sizes");
    let rows = t0.rows;
    for l in (0..nl).rev() {
        let layer = [layouts[0].layer(l), layouts[1].layer(l)];
        let (lo0, up0) = t0.deltas.split_at_mut(l);
        let (lo1, up1) = t1.deltas.split_at_mut(l);
        let delta: [&B::Buf; 2] = if l + 1 == nl { dy } else { [&up0[0], &up1[0]] };
        let input: [&B::Buf; 2] = if l == 0 { [x, x] } else { [&t0.outs[l - 1], &t1.outs[l - 1]] };
        match (layer[0] == layer[1], l > 0) {
            (true, true) => b.linear_backward_pair(
                layer[0],
                params,
                input,
                delta,
                rows,
                [&mut *g0, &mut *g1],
                [&mut lo0[l - 1], &mut lo1[l - 1]],
            ),
            (true, false) => b.linear_backward_params_pair(layer[0], input, delta, rows, [&mut *g0, &mut *g1]),
            (false, true) => b.linear_backward_two(
                layer,
                params,
                input,
                delta,
                rows,
                [&mut *g0, &mut *g1],
                [&mut lo0[l - 1], &mut lo1[l - 1]],
            ),
            (false, false) => {
                b.linear_backward_params(layer[0], input[0], delta[0], rows, g0);
                b.linear_backward_params(layer[1], input[1], delta[1], rows, g1);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::CpuBackend;

    #[test]
    fn tape_floats_is_what_a_tape_allocates() {
        let b = CpuBackend::new();
        for sizes in [vec![14, 256, 256, 1], vec![11, 64, 6], vec![5, 3]] {
            let layout = MlpLayout::new(sizes);
            let t = Tape::new(&b, &layout, 7);
            let held: usize = t.outs.iter().chain(&t.deltas).map(|x| b.buf_len(x)).sum();
            assert_eq!(tape_floats(&layout, 7), held, "{:?}", layout.sizes);
        }
    }
}
