//! A network as the learner holds it ([`Net`]: parameters, gradients, Adam moments, all flat in
//! the layout of [`crate::backend`]) and the forward/backward chain of an MLP over backend ops
//! ([`Tape`]).

use crate::backend::{AdamStep, Backend, MlpLayout};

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

    /// `outs = MLP(x)`.
    pub fn forward(&mut self, b: &B, layout: &MlpLayout, params: &B::Buf, x: &B::Buf) {
        for l in 0..layout.n_layers() {
            let (done, rest) = self.outs.split_at_mut(l);
            let input = if l == 0 { x } else { &done[l - 1] };
            b.linear_forward(layout.layer(l), params, input, self.rows, layout.act(l), &mut rest[0]);
        }
    }

    /// Backward from `dy` (gradient w.r.t. the network output) through the last forward pass:
    /// writes the parameter gradient into `grads` if given and the input gradient into `dx` if
    /// given. `x` must be the forward's input.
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
            if let Some(g) = grads.as_deref_mut() {
                b.linear_backward_params(layer, input, delta, rows, g);
            }
            if l > 0 {
                // Fused: (δ_l · W_l) ⊙ relu'(out_{l-1}).
                b.linear_backward_data(layer, params, delta, rows, Some(&self.outs[l - 1]), &mut lower[l - 1]);
            } else if let Some(dx) = dx.as_deref_mut() {
                b.linear_backward_data(layer, params, delta, rows, None, dx);
            }
        }
    }
}
