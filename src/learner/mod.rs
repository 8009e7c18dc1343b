//! The SAC / Averaged-SAC learner, written once and generic over [`Backend`].
//!
//! * [`config`]: [`LearnerConfig`], every hyperparameter with its one default.
//! * [`sac`]: one gradient step, in the update order of design §4 (the algorithm lives there:
//!   the averaged target, the losses, Adam, the Polyak line, the snapshot push).
//! * [`snapshots`]: the ring of the K−1 most recent target snapshots.
//! * [`replay`]: the backend-resident replay ring.
//! * [`nets`]: flat-parameter networks and their forward/backward tape.
//! * [`memory`]: what a learner and its replay buffer allocate, checked before they do.
//!
//! The learner's whole state is [`Learner`]: online parameters and Adam moments of every
//! network, the target network(s), the snapshot ring, log α with its Adam moments, α, the
//! gradient-step counter (which is also the RNG counter of minibatch indices and update noise)
//! and the acting-call counter (the RNG counter of exploration noise). [`Learner::state_tensors`]
//! / [`Learner::state_scalars`] export all of it and [`Learner::load_state`] restores it, so a
//! resumed run continues bitwise.
//!
//! Networks (sizes `[in, hidden…, out]`, see [`crate::backend`] for the flat layout):
//! policy `[obs, hidden…, 2·act]` (μ then raw log σ), Q₁ and Q₂ `[obs + act, hidden…, 1]` on
//! `concat(s, a)`, V `[obs, hidden…, 1]` (SAC-v1 only). Initialisation streams: policy
//! `INIT + 0`, Q₁ `INIT + 1`, Q₂ `INIT + 2`, V `INIT + 3`; targets start as copies.

pub mod config;
mod memory;
pub mod nets;
pub mod replay;
pub mod sac;
pub mod snapshots;
#[doc(hidden)]
pub mod testsuite;

use std::collections::HashMap;

use anyhow::{Context, Result, bail, ensure};
use serde::{Deserialize, Serialize};

pub use config::{AlphaMode, LearnerConfig, SnapshotSource, Variant};
pub use replay::Replay;
pub use snapshots::SnapshotRing;

use crate::backend::{Backend, MlpLayout, buffer_from, draws};
use crate::rng::streams;
use nets::{Net, ScalarParam, Tape};
use sac::Work;

/// The networks' shapes: π `[obs, hidden…, 2·act]`, Q `[obs + act, hidden…, 1]`, V
/// `[obs, hidden…, 1]`.
pub(crate) fn layouts(hidden: &[usize], obs: usize, act: usize) -> [MlpLayout; 3] {
    [
        MlpLayout::with_hidden(obs, hidden, 2 * act),
        MlpLayout::with_hidden(obs + act, hidden, 1),
        MlpLayout::with_hidden(obs, hidden, 1),
    ]
}

/// A named tensor: `(name, row-major data, shape)`.
pub type Tensor = (String, Vec<f32>, Vec<usize>);

/// Slots of the on-device metrics buffer (each written by the step that computes it).
pub(crate) mod slot {
    pub const Q1_LOSS: usize = 0;
    pub const Q2_LOSS: usize = 1;
    pub const V_LOSS: usize = 2;
    pub const PI_LOSS: usize = 3;
    pub const ALPHA_LOSS: usize = 4;
    pub const Q_MEAN: usize = 5;
    pub const TARGET_MEAN: usize = 6;
    pub const LOGP_MEAN: usize = 7;
    pub const COUNT: usize = 8;
}

/// The last gradient step's diagnostics ([`Learner::metrics`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Gradient steps taken so far.
    pub step: u64,
    /// `J_Q(θ₁) + J_Q(θ₂)`.
    pub q_loss: f32,
    /// `J_V(ψ)` (SAC-v1 only).
    pub v_loss: Option<f32>,
    /// `J_π(φ)`.
    pub pi_loss: f32,
    /// `J(α)` (learned α only).
    pub alpha_loss: Option<f32>,
    /// The temperature in effect after the step.
    pub alpha: f32,
    /// Mean of Q₁(s, a) over the minibatch.
    pub q_mean: f32,
    /// Mean of the bootstrap target y over the minibatch.
    pub target_mean: f32,
    /// Mean of log π(ã|s) over the minibatch (minus the policy entropy estimate).
    pub logp_mean: f32,
    /// Parameter sets averaged in the last target (1 + snapshots held).
    pub target_sets: usize,
}

/// The non-tensor part of the learner state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LearnerScalars {
    pub config: LearnerConfig,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub seed: u64,
    /// Gradient steps taken (the next step's number; RNG counter of the update).
    pub step: u64,
    /// Stochastic acting calls made (RNG counter of exploration noise).
    pub act_calls: u64,
    /// Snapshot ring cursor: next slot to write, and filled slots.
    pub snapshot_head: usize,
    pub snapshot_len: usize,
}

/// The per-batch-size buffers of [`Learner::act`].
struct ActWork<B: Backend> {
    rows: usize,
    obs: B::Buf,
    tape: Tape<B>,
    eps: B::Buf,
    zeros: B::Buf,
    a: B::Buf,
    logp: B::Buf,
}

/// The SAC / Averaged-SAC learner on backend `B`.
pub struct Learner<B: Backend> {
    pub(crate) b: B,
    pub(crate) cfg: LearnerConfig,
    pub(crate) obs_dim: usize,
    pub(crate) act_dim: usize,
    pub(crate) seed: u64,
    pub(crate) pi: Net<B>,
    pub(crate) q1: Net<B>,
    pub(crate) q2: Net<B>,
    /// SAC-v1: V and its target ψ̄.
    pub(crate) v: Option<Net<B>>,
    pub(crate) v_target: Option<B::Buf>,
    /// SAC-v2: the twin target Q̄₁, Q̄₂.
    pub(crate) q_targets: Option<(B::Buf, B::Buf)>,
    pub(crate) ring: SnapshotRing<B>,
    /// Learned temperature: log α with its gradient and Adam moments (1 element each).
    pub(crate) log_alpha: ScalarParam<B>,
    /// α itself (1 element), read by the losses on the device.
    pub(crate) alpha: B::Buf,
    pub(crate) target_entropy: f32,
    pub(crate) step: u64,
    pub(crate) act_calls: u64,
    pub(crate) work: Work<B>,
    pub(crate) metrics: B::Buf,
    act_work: Option<ActWork<B>>,
}

impl<B: Backend> Learner<B> {
    /// A freshly initialised learner for `obs_dim`-dimensional observations and
    /// `act_dim`-dimensional actions in `[−1, 1]`.
    pub fn new(b: B, cfg: LearnerConfig, obs_dim: usize, act_dim: usize, seed: u64) -> Result<Self> {
        cfg.validate()?;
        ensure!(obs_dim > 0 && act_dim > 0, "obs_dim and act_dim must be positive");
        let [pi_l, q_l, v_l] = layouts(&cfg.hidden, obs_dim, act_dim);
        memory::check_fits(&cfg, obs_dim, act_dim, &b.capacity())?;
        let pi = Net::new(&b, pi_l, seed, draws::NET_PI);
        let q1 = Net::new(&b, q_l.clone(), seed, draws::NET_Q1);
        let q2 = Net::new(&b, q_l.clone(), seed, draws::NET_Q2);
        let copy_of = |p: &B::Buf, n: usize| {
            let mut t = b.alloc(n);
            b.copy(p, &mut t);
            t
        };
        let (v, v_target, q_targets, set_lens) = match cfg.variant {
            Variant::V1 => {
                let v = Net::new(&b, v_l.clone(), seed, draws::NET_V);
                let vt = copy_of(&v.params, v_l.n_params());
                (Some(v), Some(vt), None, vec![v_l.n_params()])
            }
            Variant::V2 => {
                let t1 = copy_of(&q1.params, q_l.n_params());
                let t2 = copy_of(&q2.params, q_l.n_params());
                (None, None, Some((t1, t2)), vec![q_l.n_params(); 2])
            }
        };
        let ring = SnapshotRing::new(&b, cfg.k - 1, &set_lens);
        let log_alpha = ScalarParam::new(&b, cfg.alpha.ln() as f32);
        let alpha = buffer_from(&b, &[cfg.alpha as f32]);
        let target_entropy = cfg.target_entropy.unwrap_or(-(act_dim as f64)) as f32;
        let work = Work::new(&b, &cfg, obs_dim, act_dim, &pi.layout, &q_l, &v_l);
        let metrics = b.alloc(slot::COUNT);
        Ok(Self {
            b,
            cfg,
            obs_dim,
            act_dim,
            seed,
            pi,
            q1,
            q2,
            v,
            v_target,
            q_targets,
            ring,
            log_alpha,
            alpha,
            target_entropy,
            step: 0,
            act_calls: 0,
            work,
            metrics,
            act_work: None,
        })
    }

    pub fn backend(&self) -> &B {
        &self.b
    }
    pub fn config(&self) -> &LearnerConfig {
        &self.cfg
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// Gradient steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }
    /// Snapshots currently in the ring (the last target averaged over `1 + this` sets).
    pub fn snapshots_held(&self) -> usize {
        self.ring.len()
    }

    /// A replay buffer on this learner's backend, sized by `replay_capacity`.
    pub fn new_replay(&self) -> Replay<B> {
        Replay::new(&self.b, self.cfg.replay_capacity, self.obs_dim, self.act_dim)
    }

    /// Actions for a batch of observations (`rows × obs_dim`, row-major): policy forward and
    /// tanh-Gaussian sample on the backend, then one download. `deterministic` gives
    /// `tanh(μ)`; otherwise the noise is drawn from stream `ACT_NOISE` at counter step
    /// `act_calls` (see [`crate::backend::draws`]), and `act_calls` advances by one.
    pub fn act(&mut self, obs: &[f32], deterministic: bool) -> Vec<f32> {
        assert!(obs.len().is_multiple_of(self.obs_dim), "act: obs length is not a multiple of obs_dim");
        let rows = obs.len() / self.obs_dim;
        if rows == 0 {
            return vec![];
        }
        let (b, na) = (&self.b, self.act_dim);
        if self.act_work.as_ref().is_none_or(|w| w.rows != rows) {
            self.act_work = Some(ActWork {
                rows,
                obs: b.alloc(rows * self.obs_dim),
                tape: Tape::new(b, &self.pi.layout, rows),
                eps: b.alloc(rows * na),
                zeros: b.alloc(rows * na),
                a: b.alloc(rows * na),
                logp: b.alloc(rows),
            });
        }
        let w = self.act_work.as_mut().unwrap();
        b.upload(&mut w.obs, 0, obs);
        let (pi, seed, act_calls) = (&self.pi, self.seed, &mut self.act_calls);
        B::compute_scope(|| {
            w.tape.forward(b, &pi.layout, &pi.params, &w.obs);
            let eps = if deterministic {
                &w.zeros
            } else {
                let n = u32::try_from(*act_calls).expect("more than 2³² acting calls");
                b.fill_normal(seed, streams::ACT_NOISE, n, 0, rows * na, &mut w.eps);
                *act_calls += 1;
                &w.eps
            };
            b.tanh_gaussian_sample(rows, na, w.tape.out(), eps, &mut w.a, &mut w.logp);
        });
        let mut a = b.download(&w.a);
        a.truncate(rows * na);
        a
    }

    /// Read back the last step's losses and statistics (one download; call rarely).
    pub fn metrics(&self) -> Metrics {
        let m = self.b.download(&self.metrics);
        let alpha = self.b.download(&self.alpha)[0];
        Metrics {
            step: self.step,
            q_loss: m[slot::Q1_LOSS] + m[slot::Q2_LOSS],
            v_loss: self.v.is_some().then_some(m[slot::V_LOSS]),
            pi_loss: m[slot::PI_LOSS],
            alpha_loss: (self.cfg.alpha_mode == AlphaMode::Auto).then_some(m[slot::ALPHA_LOSS]),
            alpha,
            q_mean: m[slot::Q_MEAN],
            target_mean: m[slot::TARGET_MEAN],
            logp_mean: m[slot::LOGP_MEAN],
            target_sets: 1 + self.ring.len(),
        }
    }

    // ----- state ---------------------------------------------------------------------------

    /// Every buffer that is part of the state, by name, with the element range it occupies
    /// (`(offset, len)`: snapshots share one buffer per member) and its layout (export/import).
    #[allow(clippy::type_complexity)]
    fn state_buffers(&self) -> Vec<(String, &B::Buf, (usize, usize), Option<&MlpLayout>)> {
        let mut out: Vec<(String, &B::Buf, (usize, usize), Option<&MlpLayout>)> = vec![];
        let whole = |buf: &B::Buf| (0, self.b.buf_len(buf));
        let nets =
            [("pi", &self.pi), ("q1", &self.q1), ("q2", &self.q2)].into_iter().chain(self.v.as_ref().map(|v| ("v", v)));
        for (name, n) in nets {
            out.push((name.to_string(), &n.params, whole(&n.params), Some(&n.layout)));
            out.push((format!("{name}#exp_avg"), &n.m, whole(&n.m), Some(&n.layout)));
            out.push((format!("{name}#exp_avg_sq"), &n.v, whole(&n.v), Some(&n.layout)));
        }
        if let (Some(vt), Some(v)) = (&self.v_target, &self.v) {
            out.push(("v_target".into(), vt, whole(vt), Some(&v.layout)));
        }
        if let Some((t1, t2)) = &self.q_targets {
            out.push(("q1_target".into(), t1, whole(t1), Some(&self.q1.layout)));
            out.push(("q2_target".into(), t2, whole(t2), Some(&self.q1.layout)));
        }
        let member_layout = self.v.as_ref().map_or(&self.q1.layout, |v| &v.layout);
        for i in 0..self.ring.len() {
            for m in 0..self.ring.members() {
                let (buf, off) = self.ring.at(i, m);
                out.push((format!("snapshot.{i}.{m}"), buf, (off, self.ring.member_len(m)), Some(member_layout)));
            }
        }
        for (name, buf) in [
            ("log_alpha", &self.log_alpha.params),
            ("log_alpha#exp_avg", &self.log_alpha.m),
            ("log_alpha#exp_avg_sq", &self.log_alpha.v),
            ("alpha", &self.alpha),
        ] {
            out.push((name.into(), buf, whole(buf), None));
        }
        out
    }

    /// All tensors of the learner state. Networks are split per layer in PyTorch naming:
    /// `{net}.{l}.weight` `[out, in]` and `{net}.{l}.bias` `[out]` for the online parameters of
    /// `pi`, `q1`, `q2`, `v`; the same names with `.exp_avg` / `.exp_avg_sq` appended for Adam's
    /// moments; `v_target.*` (SAC-v1) or `q1_target.*`, `q2_target.*` (SAC-v2); ring slot `i`'s
    /// member `m` (0 = V̄, or 0 = Q̄₁ and 1 = Q̄₂) as `snapshot.{i}.{m}.*` for the filled slots;
    /// `log_alpha`, `log_alpha.exp_avg`, `log_alpha.exp_avg_sq` and `alpha`, each `[1]`.
    pub fn state_tensors(&self) -> Vec<Tensor> {
        let mut out = vec![];
        for (name, buf, (off, len), layout) in self.state_buffers() {
            let data = self.b.download(buf)[off..off + len].to_vec();
            let (base, suffix) = split_name(&name);
            match layout {
                Some(layout) => {
                    for (l, layer) in layout.layers().enumerate() {
                        let w = data[layer.offset..layer.bias_offset()].to_vec();
                        let bias = data[layer.bias_offset()..layer.offset + layer.n_params()].to_vec();
                        out.push((format!("{base}.{l}.weight{suffix}"), w, vec![layer.out_dim, layer.in_dim]));
                        out.push((format!("{base}.{l}.bias{suffix}"), bias, vec![layer.out_dim]));
                    }
                }
                None => out.push((format!("{base}{suffix}"), data[..1].to_vec(), vec![1])),
            }
        }
        out
    }

    /// The scalar part of the state.
    pub fn state_scalars(&self) -> LearnerScalars {
        let (snapshot_head, snapshot_len) = self.ring.cursor();
        LearnerScalars {
            config: self.cfg.clone(),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            seed: self.seed,
            step: self.step,
            act_calls: self.act_calls,
            snapshot_head,
            snapshot_len,
        }
    }

    /// Restore a state exported by [`Learner::state_tensors`] / [`Learner::state_scalars`] into
    /// a learner built with the same config and dimensions.
    /// On error the learner is left unchanged.
    pub fn load_state(&mut self, tensors: &[Tensor], scalars: &LearnerScalars) -> Result<()> {
        let (head, len) = self.ring.cursor();
        let r = self.load_state_inner(tensors, scalars);
        if r.is_err() {
            self.ring.set_cursor(head, len);
        }
        r
    }

    fn load_state_inner(&mut self, tensors: &[Tensor], scalars: &LearnerScalars) -> Result<()> {
        ensure!(scalars.config == self.cfg, "checkpoint config differs from this learner's config");
        ensure!(
            scalars.obs_dim == self.obs_dim && scalars.act_dim == self.act_dim,
            "checkpoint dims ({}, {}) differ from ({}, {})",
            scalars.obs_dim,
            scalars.act_dim,
            self.obs_dim,
            self.act_dim
        );
        let cap = self.ring.capacity();
        ensure!(
            scalars.snapshot_len <= cap && (scalars.snapshot_head < cap || cap == 0 && scalars.snapshot_head == 0),
            "snapshot cursor ({}, {}) out of range for a ring of {cap}",
            scalars.snapshot_head,
            scalars.snapshot_len
        );
        ensure!(scalars.step < u32::MAX as u64, "step counter out of range");
        self.ring.set_cursor(scalars.snapshot_head, scalars.snapshot_len);
        let by_name: HashMap<&str, &Tensor> = tensors.iter().map(|t| (t.0.as_str(), t)).collect();
        // Assemble each flat buffer on the host, then upload it.
        let plan: Vec<(String, usize, Option<MlpLayout>)> =
            self.state_buffers().into_iter().map(|(name, _, (_, len), layout)| (name, len, layout.cloned())).collect();
        let mut flats = Vec::with_capacity(plan.len());
        for (name, len, layout) in &plan {
            let (base, suffix) = split_name(name);
            let mut flat = vec![0.0f32; *len];
            let fetch = |tname: String, shape: Vec<usize>, dst: &mut [f32]| -> Result<()> {
                let t = by_name.get(tname.as_str()).with_context(|| format!("missing tensor {tname}"))?;
                if t.2 != shape || t.1.len() != dst.len() {
                    bail!("tensor {tname}: shape {:?}, expected {shape:?}", t.2);
                }
                dst.copy_from_slice(&t.1);
                Ok(())
            };
            match layout {
                Some(layout) => {
                    for (l, layer) in layout.layers().enumerate() {
                        let (w, rest) = flat[layer.offset..layer.offset + layer.n_params()]
                            .split_at_mut(layer.bias_offset() - layer.offset);
                        fetch(format!("{base}.{l}.weight{suffix}"), vec![layer.out_dim, layer.in_dim], w)?;
                        fetch(format!("{base}.{l}.bias{suffix}"), vec![layer.out_dim], rest)?;
                    }
                }
                None => fetch(format!("{base}{suffix}"), vec![1], &mut flat[..1])?,
            }
            flats.push(flat);
        }
        let n_expected: usize = plan.iter().map(|(_, _, l)| l.as_ref().map_or(1, |l| 2 * l.n_layers())).sum();
        ensure!(tensors.len() == n_expected, "checkpoint has {} tensors, expected {n_expected}", tensors.len());
        // Upload in the same order as `state_buffers` lists them.
        let mut it = flats.into_iter();
        let b = &self.b;
        let mut next = || it.next().unwrap();
        for n in [&mut self.pi, &mut self.q1, &mut self.q2] {
            b.upload(&mut n.params, 0, &next());
            b.upload(&mut n.m, 0, &next());
            b.upload(&mut n.v, 0, &next());
        }
        if let Some(v) = &mut self.v {
            b.upload(&mut v.params, 0, &next());
            b.upload(&mut v.m, 0, &next());
            b.upload(&mut v.v, 0, &next());
        }
        if let Some(vt) = &mut self.v_target {
            b.upload(vt, 0, &next());
        }
        if let Some((t1, t2)) = &mut self.q_targets {
            b.upload(t1, 0, &next());
            b.upload(t2, 0, &next());
        }
        for i in 0..self.ring.len() {
            for m in 0..self.ring.members() {
                self.ring.upload_member(b, i, m, &next());
            }
        }
        b.upload(&mut self.log_alpha.params, 0, &next());
        b.upload(&mut self.log_alpha.m, 0, &next());
        b.upload(&mut self.log_alpha.v, 0, &next());
        b.upload(&mut self.alpha, 0, &next());
        self.seed = scalars.seed;
        self.step = scalars.step;
        self.act_calls = scalars.act_calls;
        Ok(())
    }
}

/// `"pi#exp_avg"` → `("pi", ".exp_avg")`; `"pi"` → `("pi", "")`.
fn split_name(name: &str) -> (&str, String) {
    match name.split_once('#') {
        Some((base, suffix)) => (base, format!(".{suffix}")),
        None => (name, String::new()),
    }
}

impl<B: Backend> Learner<B> {
    /// The gradients the last gradient step computed (what its Adam step consumed), for
    /// reference checks (the Python bridge, `tools/pybridge`): `{net}.{l}.weight.grad`
    /// `[out, in]` and `{net}.{l}.bias.grad` `[out]` for `pi`, `q1`, `q2` (and `v`, SAC-v1) in the
    /// naming of [`Learner::state_tensors`], and `log_alpha.grad` `[1]` (learned α only).
    /// Zeros before the first step. One download per network.
    pub fn grad_tensors(&self) -> Vec<Tensor> {
        let mut out = vec![];
        let nets =
            [("pi", &self.pi), ("q1", &self.q1), ("q2", &self.q2)].into_iter().chain(self.v.as_ref().map(|v| ("v", v)));
        for (name, n) in nets {
            let g = self.b.download(&n.grads);
            for (l, layer) in n.layout.layers().enumerate() {
                let (w, b) = (layer.offset..layer.bias_offset(), layer.bias_offset()..layer.offset + layer.n_params());
                out.push((format!("{name}.{l}.weight.grad"), g[w].to_vec(), vec![layer.out_dim, layer.in_dim]));
                out.push((format!("{name}.{l}.bias.grad"), g[b].to_vec(), vec![layer.out_dim]));
            }
        }
        if self.cfg.alpha_mode == AlphaMode::Auto {
            out.push(("log_alpha.grad".into(), self.b.download(&self.log_alpha.grads)[..1].to_vec(), vec![1]));
        }
        out
    }
}
