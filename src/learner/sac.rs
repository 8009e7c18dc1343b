//! One gradient step of SAC-v1 / SAC-v2 with the K averaged estimates — the algorithm of
//! design §4, in the order it runs.
//!
//! Every quantity of a step is computed from the parameters as they were at the start of the
//! step (the simultaneous update of the original TF implementation): all gradients first, then
//! Adam on every network and on log α, then the Polyak update of the target(s), then (every
//! `snapshot_interval` steps) the snapshot push. Nothing is read back to the host: the step is
//! a fixed sequence of backend ops whose scalar arguments the host knows (step number, replay
//! size, hyperparameters).
//!
//! SAC-v1, minibatch `(s, a, r, s', d)`, `ã ~ π(·|s)` reparameterised with noise slot 0:
//! * `y = r + γ(1−d)·(1/K)·Σₖ V_ψ̄ₖ(s')`                          (`averaged_target`, below)
//! * `J_Q(θᵢ) = ½·mean(Q_θᵢ(s, a) − y)²`
//! * `J_V(ψ) = ½·mean(V_ψ(s) − [minᵢ Q_θᵢ(s, ã) − α log π(ã|s)])²`
//! * `J_π(φ) = mean(α log π(ã|s) − minᵢ Q_θᵢ(s, ã))`
//! * `J(α) = mean(−α(log π(ã|s) + H̄))` (learned α only)
//! * `ψ̄ ← τψ + (1 − τ)ψ̄`
//!
//! SAC-v2: the same without V; `a' ~ π(·|s')` with noise slot 1 and
//! `y = r + γ(1−d)·[(1/K)·Σₖ minᵢ Q̄ₖ,ᵢ(s', a') − α log π(a'|s')]`, `θ̄ᵢ ← τθᵢ + (1 − τ)θ̄ᵢ`.

use super::config::{AlphaMode, LearnerConfig, SnapshotSource, Variant};
use super::nets::{Tape, backward_pair_beside, backward_two, forward_pair, forward_two};
use super::replay::Replay;
use super::{Learner, slot};
use crate::backend::{AdamStep, Backend, GatherInto, MlpLayout, NoiseAt};
use crate::rng::streams;

/// Preallocated per-step buffers (batch-sized), so a step allocates nothing.
pub struct Work<B: Backend> {
    pub(crate) idx: B::Idx,
    pub(crate) s: B::Buf,
    pub(crate) r: B::Buf,
    pub(crate) s2: B::Buf,
    pub(crate) d: B::Buf,
    /// concat(s, a) of the replayed actions.
    pub(crate) sa: B::Buf,
    /// concat(s, ã), ã the fresh policy sample.
    pub(crate) spa: B::Buf,
    /// concat(s', a') (SAC-v2).
    pub(crate) s2a2: B::Buf,
    pub(crate) y: B::Buf,
    pub(crate) q1_sa: Tape<B>,
    pub(crate) q2_sa: Tape<B>,
    pub(crate) q1_spa: Tape<B>,
    pub(crate) q2_spa: Tape<B>,
    pub(crate) v_s: Tape<B>,
    pub(crate) pi_s: Tape<B>,
    pub(crate) pi_s2: Tape<B>,
    pub(crate) eps: B::Buf,
    pub(crate) eps2: B::Buf,
    pub(crate) a_pi: B::Buf,
    pub(crate) logp: B::Buf,
    pub(crate) a2: B::Buf,
    pub(crate) logp2: B::Buf,
    pub(crate) dq1: B::Buf,
    pub(crate) dq2: B::Buf,
    pub(crate) vt: B::Buf,
    pub(crate) dv: B::Buf,
    pub(crate) g_qp1: B::Buf,
    pub(crate) g_qp2: B::Buf,
    pub(crate) g_logp: B::Buf,
    pub(crate) g_a: B::Buf,
    pub(crate) d_head: B::Buf,
}

impl<B: Backend> Work<B> {
    pub(crate) fn new(
        b: &B,
        cfg: &LearnerConfig,
        obs: usize,
        act: usize,
        pi_l: &MlpLayout,
        q_l: &MlpLayout,
        v_l: &MlpLayout,
    ) -> Self {
        let n = cfg.batch_size;
        let v2 = cfg.variant == Variant::V2;
        let sized = |len: usize, needed: bool| b.alloc(if needed { len } else { 0 });
        Self {
            idx: b.alloc_idx(n),
            s: b.alloc(n * obs),
            r: b.alloc(n),
            s2: b.alloc(n * obs),
            d: b.alloc(n),
            sa: b.alloc(n * (obs + act)),
            spa: b.alloc(n * (obs + act)),
            s2a2: sized(n * (obs + act), v2),
            y: b.alloc(n),
            q1_sa: Tape::new(b, q_l, n),
            q2_sa: Tape::new(b, q_l, n),
            q1_spa: Tape::new(b, q_l, n),
            q2_spa: Tape::new(b, q_l, n),
            v_s: Tape::new(b, v_l, if v2 { 0 } else { n }),
            pi_s: Tape::new(b, pi_l, n),
            pi_s2: Tape::new(b, pi_l, if v2 { n } else { 0 }),
            eps: b.alloc(n * act),
            eps2: sized(n * act, v2),
            a_pi: b.alloc(n * act),
            logp: b.alloc(n),
            a2: sized(n * act, v2),
            logp2: sized(n, v2),
            dq1: b.alloc(n),
            dq2: b.alloc(n),
            vt: sized(n, !v2),
            dv: sized(n, !v2),
            g_qp1: b.alloc(n),
            g_qp2: b.alloc(n),
            g_logp: b.alloc(n),
            g_a: b.alloc(n * act),
            d_head: b.alloc(n * 2 * act),
        }
    }
}

impl<B: Backend> Learner<B> {
    /// `n_steps` gradient steps on minibatches from `replay`, recorded with no host reads, then
    /// one [`Backend::flush`].
    pub fn update(&mut self, replay: &Replay<B>, n_steps: usize) {
        assert!(!replay.is_empty(), "update: the replay buffer is empty");
        assert!(
            replay.obs_dim() == self.obs_dim && replay.act_dim() == self.act_dim,
            "update: replay dims differ from the learner's"
        );
        B::compute_scope(|| {
            for i in 0..n_steps {
                // The statistics (means) are only read after an update: the last step's are enough.
                self.compute_gradients(replay, i + 1 == n_steps);
                self.apply_gradients();
            }
        });
        self.b.flush();
    }

    /// Sample the minibatch of step `t` and gather it (`s` also into the first columns of
    /// `sa` and `spa`, `a` into the last columns of `sa`, `s'` into `s2a2` for SAC-v2).
    fn gather_batch(&mut self, replay: &Replay<B>, t: u32) {
        let (b, w) = (&self.b, &mut self.work);
        let (n, o, na) = (self.cfg.batch_size, self.obs_dim, self.act_dim);
        let mut outs = vec![
            GatherInto { dst: &mut w.s, stride: o, from: vec![(&replay.obs, o, 0)] },
            GatherInto { dst: &mut w.sa, stride: o + na, from: vec![(&replay.obs, o, 0), (&replay.act, na, o)] },
            GatherInto { dst: &mut w.spa, stride: o + na, from: vec![(&replay.obs, o, 0)] },
            GatherInto { dst: &mut w.r, stride: 1, from: vec![(&replay.rew, 1, 0)] },
            GatherInto { dst: &mut w.s2, stride: o, from: vec![(&replay.next_obs, o, 0)] },
            GatherInto { dst: &mut w.d, stride: 1, from: vec![(&replay.term, 1, 0)] },
        ];
        if self.cfg.variant == Variant::V2 {
            outs.push(GatherInto { dst: &mut w.s2a2, stride: o + na, from: vec![(&replay.next_obs, o, 0)] });
        }
        b.sample_and_gather(self.seed, t, replay.len() as u32, n, &mut w.idx, &mut outs);
    }

    /// Everything of step `self.step` up to (not including) the parameter updates: the
    /// gradients of every network are left in their `grads` buffers, the losses in `metrics`.
    /// One step's gradients (and its losses into the metrics); with `stats`, also the batch means
    /// of Q, the target and log π (`stats/q_mean`, …), which only the last step of an update needs.
    pub(crate) fn compute_gradients(&mut self, replay: &Replay<B>, stats: bool) {
        let t = u32::try_from(self.step).expect("more than 2³² gradient steps");
        self.gather_batch(replay, t);
        let (n, o, na) = (self.cfg.batch_size, self.obs_dim, self.act_dim);
        let gamma = self.cfg.gamma as f32;
        let b = &self.b;
        let w = &mut self.work;

        // --- The forwards that need only the minibatch, one after another: independent ops, which
        // a GPU backend runs as one dispatch. π(·|s) and (SAC-v1) V_ψ(s); SAC-v2: π(·|s'); the
        // critics' Q_θᵢ(s, a) — SAC-v1's here, SAC-v2's below beside Q_θᵢ(s, ã), so that the
        // first dispatch has the output bindings for both of SAC-v2's samples. ---
        let v2 = self.cfg.variant == Variant::V2;
        if v2 {
            w.pi_s2.forward(b, &self.pi.layout, &self.pi.params, &w.s2);
        }
        let qp = [&self.q1.params, &self.q2.params];
        if !v2 {
            forward_pair(b, &self.q1.layout, qp, &w.sa, [&mut w.q1_sa, &mut w.q2_sa]);
        }
        match &self.v {
            Some(v) => forward_two(
                b,
                [&self.pi.layout, &v.layout],
                [&self.pi.params, &v.params],
                &w.s,
                [&mut w.pi_s, &mut w.v_s],
            ),
            None => w.pi_s.forward(b, &self.pi.layout, &self.pi.params, &w.s),
        }

        // --- The policy's samples: SAC-v2's a' ~ π(·|s') (noise slot 1) into s2a2 = concat(s', a'),
        // then ã ~ π(·|s) (noise slot 0) into concat(s, ã), and Q_θᵢ(s, ã). All are independent of
        // the target below (the same values in either order). Recorded first, a GPU backend draws
        // the samples in their heads' forward dispatch and runs Q(s, ã) beside the K target sets,
        // and the critics' loss is followed at once by the soft losses it runs beside. ---
        let noise = NoiseAt { seed: self.seed, stream: streams::UPDATE_NOISE, step: t, elem_offset: 0 };
        if v2 {
            let noise2 = NoiseAt { elem_offset: (n * na) as u32, ..noise };
            let into = (&mut w.s2a2, o + na, o);
            b.sample_policy_into(n, na, w.pi_s2.out(), noise2, &mut w.eps2, &mut w.a2, &mut w.logp2, into);
        }
        let into = (&mut w.spa, o + na, o);
        b.sample_policy_into(n, na, w.pi_s.out(), noise, &mut w.eps, &mut w.a_pi, &mut w.logp, into);
        if v2 {
            forward_pair(b, &self.q1.layout, qp, &w.sa, [&mut w.q1_sa, &mut w.q2_sa]);
        }
        forward_pair(b, &self.q1.layout, qp, &w.spa, [&mut w.q1_spa, &mut w.q2_spa]);

        // --- The bootstrap target y, averaged over the K parameter sets. ---
        averaged_target(
            b,
            &self.cfg,
            self.v.as_ref().map(|v| &v.layout).unwrap_or(&self.q1.layout),
            self.v_target.as_ref(),
            self.q_targets.as_ref(),
            &self.ring,
            w,
            &self.alpha,
            gamma,
        );

        // --- Critics: J_Q(θᵢ) = ½·mean(Q_θᵢ(s, a) − y)², the twins as one paired ensemble (their
        // backward runs beside the policy gradient's pass through them, below; a GPU backend runs
        // this loss beside the soft losses that follow it). ---
        b.half_mse_grad_pair(
            n,
            [w.q1_sa.out(), w.q2_sa.out()],
            &w.y,
            [&mut w.dq1, &mut w.dq2],
            &mut self.metrics,
            [slot::Q1_LOSS, slot::Q2_LOSS],
        );

        // --- Value (SAC-v1): J_V(ψ) = ½·mean(V_ψ(s) − [min Q(s, ã) − α log π(ã|s)])² (its
        // backward runs beside π's, below), and the policy: J_π(φ) = mean(α log π(ã|s) −
        // min Q(s, ã)), through ã into both Q nets. The two read the same soft inputs. ---
        let soft = (w.q1_spa.out(), w.q2_spa.out(), &w.logp, &self.alpha);
        let pi_grads = (&mut w.g_qp1, &mut w.g_qp2, &mut w.g_logp);
        match &self.v {
            Some(_) => b.value_and_policy_loss_grad(
                n,
                w.v_s.out(),
                soft,
                (&mut w.vt, &mut w.dv),
                pi_grads,
                &mut self.metrics,
                [slot::V_LOSS, slot::PI_LOSS],
            ),
            None => {
                let (g1, g2, gl) = pi_grads;
                b.policy_loss_grad(n, soft.0, soft.1, soft.2, soft.3, g1, g2, gl, &mut self.metrics, slot::PI_LOSS)
            }
        }
        // --- Temperature: J(α) = mean(−α(log π(ã|s) + H̄)), gradient w.r.t. log α (it reads what the
        // soft losses read, so a GPU backend runs the two side by side). ---
        if self.cfg.alpha_mode == AlphaMode::Auto {
            b.alpha_loss_grad(
                n,
                &w.logp,
                &self.alpha,
                self.target_entropy,
                &mut self.log_alpha.grads,
                &mut self.metrics,
                slot::ALPHA_LOSS,
            );
        }
        // The critics' backward on (s, a) into their gradients and, beside it, g_a = ∂/∂ã through
        // both critics on (s, ã): the action columns of the summed input gradient.
        let (q1, q2) = (&mut self.q1, &mut self.q2);
        backward_pair_beside(
            b,
            &q1.layout,
            [&q1.params, &q2.params],
            (&w.sa, [&w.dq1, &w.dq2], [&mut w.q1_sa, &mut w.q2_sa], [&mut q1.grads, &mut q2.grads]),
            ([&w.g_qp1, &w.g_qp2], [&mut w.q1_spa, &mut w.q2_spa], (o, na, &mut w.g_a)),
        );
        b.tanh_gaussian_backward(n, na, w.pi_s.out(), &w.eps, &w.a_pi, &w.g_a, &w.g_logp, &mut w.d_head);
        // π's backward, and (SAC-v1) V's beside it: the two share their hidden shapes, so those
        // layers go through the paired ops.
        match &mut self.v {
            Some(v) => backward_two(
                b,
                [&self.pi.layout, &v.layout],
                [&self.pi.params, &v.params],
                &w.s,
                [&w.d_head, &w.dv],
                [&mut w.pi_s, &mut w.v_s],
                [&mut self.pi.grads, &mut v.grads],
            ),
            None => {
                w.pi_s.backward(b, &self.pi.layout, &self.pi.params, &w.s, &w.d_head, Some(&mut self.pi.grads), None)
            }
        }

        if stats {
            let means = [(w.q1_sa.out(), slot::Q_MEAN), (&w.y, slot::TARGET_MEAN), (&w.logp, slot::LOGP_MEAN)];
            b.means(n, &means, &mut self.metrics);
        }
    }

    /// Adam on every network (and log α), the Polyak update, the snapshot push; `step += 1`.
    pub(crate) fn apply_gradients(&mut self) {
        let b = &self.b;
        let c = &self.cfg;
        let h = AdamStep::new(c.lr, c.adam_beta1, c.adam_beta2, c.adam_eps, self.step + 1);
        let tau = c.tau as f32;
        // Adam on every network in one op, each target following its online network right
        // after the update: ψ̄ ← τψ + (1 − τ)ψ̄ (SAC-v1) or θ̄ᵢ ← τθᵢ + (1 − τ)θ̄ᵢ (SAC-v2).
        let (t1, t2) = match &mut self.q_targets {
            Some((t1, t2)) => (Some((t1, tau)), Some((t2, tau))),
            None => (None, None),
        };
        let mut sets = vec![self.q1.adam_set(t1), self.q2.adam_set(t2), self.pi.adam_set(None)];
        if let Some(v) = &mut self.v {
            let vt = self.v_target.as_mut().expect("SAC-v1 has a value target");
            sets.push(v.adam_set(Some((vt, tau))));
        }
        let auto = c.alpha_mode == AlphaMode::Auto;
        if auto {
            sets.push(self.log_alpha.adam_set());
        }
        b.adam_many(&mut sets, h);
        drop(sets);
        if auto {
            b.exp(1, &self.log_alpha.params, &mut self.alpha);
        }
        self.step += 1;
        if self.step.is_multiple_of(c.snapshot_interval) {
            let set: Vec<&B::Buf> = match (c.variant, c.snapshot_source) {
                (Variant::V1, SnapshotSource::Target) => vec![self.v_target.as_ref().unwrap()],
                (Variant::V1, SnapshotSource::Online) => vec![&self.v.as_ref().unwrap().params],
                (Variant::V2, SnapshotSource::Target) => {
                    let (t1, t2) = self.q_targets.as_ref().unwrap();
                    vec![t1, t2]
                }
                (Variant::V2, SnapshotSource::Online) => vec![&self.q1.params, &self.q2.params],
            };
            self.ring.push(b, &set);
        }
    }
}

/// THE K averaged estimates: the current target (ψ̄₁, or the twin Q̄₁,₁/Q̄₁,₂) followed by the
/// ring's snapshots, most recent first — `1 + ring.len()` sets, at most K — averaged by one
/// backend op into `w.y`.
#[allow(clippy::too_many_arguments)]
fn averaged_target<B: Backend>(
    b: &B,
    cfg: &LearnerConfig,
    target_layout: &MlpLayout,
    v_target: Option<&B::Buf>,
    q_targets: Option<&(B::Buf, B::Buf)>,
    ring: &super::SnapshotRing<B>,
    w: &mut Work<B>,
    alpha: &B::Buf,
    gamma: f32,
) {
    let n = cfg.batch_size;
    match cfg.variant {
        Variant::V1 => {
            let mut sets: Vec<(&B::Buf, usize)> = vec![(v_target.unwrap(), 0)];
            sets.extend(ring.newest_first().map(|slot| ring.at(slot, 0)));
            b.averaged_value_target(target_layout, &sets, &w.s2, &w.r, &w.d, gamma, n, &mut w.y);
        }
        Variant::V2 => {
            let (t1, t2) = q_targets.unwrap();
            let mut sets: Vec<[(&B::Buf, usize); 2]> = vec![[(t1, 0), (t2, 0)]];
            sets.extend(ring.newest_first().map(|slot| [ring.at(slot, 0), ring.at(slot, 1)]));
            b.averaged_twin_q_target(target_layout, &sets, &w.s2a2, &w.logp2, alpha, &w.r, &w.d, gamma, n, &mut w.y);
        }
    }
}
