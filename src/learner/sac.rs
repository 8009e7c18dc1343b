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
//! * `y = r + γ(1−d)·(1/K)·Σₖ V_ψ̄ₖ(s')`                          ([`averaged_target`])
//! * `J_Q(θᵢ) = ½·mean(Q_θᵢ(s, a) − y)²`
//! * `J_V(ψ) = ½·mean(V_ψ(s) − [minᵢ Q_θᵢ(s, ã) − α log π(ã|s)])²`
//! * `J_π(φ) = mean(α log π(ã|s) − minᵢ Q_θᵢ(s, ã))`
//! * `J(α) = mean(−α(log π(ã|s) + H̄))` (learned α only)
//! * `ψ̄ ← τψ + (1 − τ)ψ̄`
//!
//! SAC-v2: the same without V; `a' ~ π(·|s')` with noise slot 1 and
//! `y = r + γ(1−d)·[(1/K)·Σₖ minᵢ Q̄ₖ,ᵢ(s', a') − α log π(a'|s')]`, `θ̄ᵢ ← τθᵢ + (1 − τ)θ̄ᵢ`.

use super::config::{AlphaMode, LearnerConfig, SnapshotSource, Variant};
use super::nets::Tape;
use super::replay::Replay;
use super::{Learner, slot};
use crate::backend::{AdamStep, Backend, MlpLayout};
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
    pub(crate) dx1: B::Buf,
    pub(crate) dx2: B::Buf,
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
            dx1: b.alloc(n * (obs + act)),
            dx2: b.alloc(n * (obs + act)),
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
        for _ in 0..n_steps {
            self.compute_gradients(replay);
            self.apply_gradients();
        }
        self.b.flush();
    }

    /// Sample the minibatch of step `t` and gather it (`s` also into the first columns of
    /// `sa` and `spa`, `a` into the last columns of `sa`, `s'` into `s2a2` for SAC-v2).
    fn gather_batch(&mut self, replay: &Replay<B>, t: u32) {
        let (b, w) = (&self.b, &mut self.work);
        let (n, o, na) = (self.cfg.batch_size, self.obs_dim, self.act_dim);
        b.sample_indices(self.seed, t, replay.len() as u32, n, &mut w.idx);
        b.gather_rows(&replay.obs, o, &w.idx, n, &mut w.s, o, 0);
        b.gather_rows(&replay.obs, o, &w.idx, n, &mut w.sa, o + na, 0);
        b.gather_rows(&replay.act, na, &w.idx, n, &mut w.sa, o + na, o);
        b.gather_rows(&replay.obs, o, &w.idx, n, &mut w.spa, o + na, 0);
        b.gather_rows(&replay.rew, 1, &w.idx, n, &mut w.r, 1, 0);
        b.gather_rows(&replay.next_obs, o, &w.idx, n, &mut w.s2, o, 0);
        b.gather_rows(&replay.term, 1, &w.idx, n, &mut w.d, 1, 0);
        if self.cfg.variant == Variant::V2 {
            b.gather_rows(&replay.next_obs, o, &w.idx, n, &mut w.s2a2, o + na, 0);
        }
    }

    /// Everything of step `self.step` up to (not including) the parameter updates: the
    /// gradients of every network are left in their `grads` buffers, the losses in `metrics`.
    pub(crate) fn compute_gradients(&mut self, replay: &Replay<B>) {
        let t = u32::try_from(self.step).expect("more than 2³² gradient steps");
        self.gather_batch(replay, t);
        let (n, o, na) = (self.cfg.batch_size, self.obs_dim, self.act_dim);
        let gamma = self.cfg.gamma as f32;
        let b = &self.b;
        let w = &mut self.work;

        // --- The bootstrap target y, averaged over the K parameter sets. ---
        if self.cfg.variant == Variant::V2 {
            // a' ~ π(·|s'), noise slot 1; s2a2 = concat(s', a').
            w.pi_s2.forward(b, &self.pi.layout, &self.pi.params, &w.s2);
            b.fill_normal(self.seed, streams::UPDATE_NOISE, t, (n * na) as u32, n * na, &mut w.eps2);
            b.tanh_gaussian_sample(n, na, w.pi_s2.out(), &w.eps2, &mut w.a2, &mut w.logp2);
            b.copy_cols(n, na, &w.a2, na, 0, &mut w.s2a2, o + na, o);
        }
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

        // --- Critics: J_Q(θᵢ) = ½·mean(Q_θᵢ(s, a) − y)². ---
        for (net, tape, dq, loss_slot) in [
            (&mut self.q1, &mut w.q1_sa, &mut w.dq1, slot::Q1_LOSS),
            (&mut self.q2, &mut w.q2_sa, &mut w.dq2, slot::Q2_LOSS),
        ] {
            tape.forward(b, &net.layout, &net.params, &w.sa);
            b.half_mse_grad(n, tape.out(), &w.y, dq, &mut self.metrics, loss_slot);
            tape.backward(b, &net.layout, &net.params, &w.sa, dq, Some(&mut net.grads), None);
        }

        // --- ã ~ π(·|s) reparameterised (noise slot 0), and Q_θᵢ(s, ã). ---
        w.pi_s.forward(b, &self.pi.layout, &self.pi.params, &w.s);
        b.fill_normal(self.seed, streams::UPDATE_NOISE, t, 0, n * na, &mut w.eps);
        b.tanh_gaussian_sample(n, na, w.pi_s.out(), &w.eps, &mut w.a_pi, &mut w.logp);
        b.copy_cols(n, na, &w.a_pi, na, 0, &mut w.spa, o + na, o);
        w.q1_spa.forward(b, &self.q1.layout, &self.q1.params, &w.spa);
        w.q2_spa.forward(b, &self.q2.layout, &self.q2.params, &w.spa);

        // --- Value (SAC-v1): J_V(ψ) = ½·mean(V_ψ(s) − [min Q(s, ã) − α log π(ã|s)])². ---
        if let Some(v) = &mut self.v {
            b.soft_value_target(n, w.q1_spa.out(), w.q2_spa.out(), &w.logp, &self.alpha, &mut w.vt);
            w.v_s.forward(b, &v.layout, &v.params, &w.s);
            b.half_mse_grad(n, w.v_s.out(), &w.vt, &mut w.dv, &mut self.metrics, slot::V_LOSS);
            w.v_s.backward(b, &v.layout, &v.params, &w.s, &w.dv, Some(&mut v.grads), None);
        }

        // --- Policy: J_π(φ) = mean(α log π(ã|s) − min Q(s, ã)), through ã into both Q nets. ---
        b.policy_loss_grad(
            n,
            w.q1_spa.out(),
            w.q2_spa.out(),
            &w.logp,
            &self.alpha,
            &mut w.g_qp1,
            &mut w.g_qp2,
            &mut w.g_logp,
            &mut self.metrics,
            slot::PI_LOSS,
        );
        w.q1_spa.backward(b, &self.q1.layout, &self.q1.params, &w.spa, &w.g_qp1, None, Some(&mut w.dx1));
        w.q2_spa.backward(b, &self.q2.layout, &self.q2.params, &w.spa, &w.g_qp2, None, Some(&mut w.dx2));
        b.add_assign(n * (o + na), &mut w.dx1, &w.dx2);
        b.copy_cols(n, na, &w.dx1, o + na, o, &mut w.g_a, na, 0);
        b.tanh_gaussian_backward(n, na, w.pi_s.out(), &w.eps, &w.a_pi, &w.g_a, &w.g_logp, &mut w.d_head);
        w.pi_s.backward(b, &self.pi.layout, &self.pi.params, &w.s, &w.d_head, Some(&mut self.pi.grads), None);

        // --- Temperature: J(α) = mean(−α(log π(ã|s) + H̄)), gradient w.r.t. log α. ---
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

        b.mean(n, w.q1_sa.out(), &mut self.metrics, slot::Q_MEAN);
        b.mean(n, &w.y, &mut self.metrics, slot::TARGET_MEAN);
        b.mean(n, &w.logp, &mut self.metrics, slot::LOGP_MEAN);
    }

    /// Adam on every network (and log α), the Polyak update, the snapshot push; `step += 1`.
    pub(crate) fn apply_gradients(&mut self) {
        let b = &self.b;
        let c = &self.cfg;
        let h = AdamStep::new(c.lr, c.adam_beta1, c.adam_beta2, c.adam_eps, self.step + 1);
        self.q1.adam(b, h);
        self.q2.adam(b, h);
        self.pi.adam(b, h);
        if let Some(v) = &mut self.v {
            v.adam(b, h);
        }
        if c.alpha_mode == AlphaMode::Auto {
            self.log_alpha.adam(b, h);
            b.exp(1, &self.log_alpha.params, &mut self.alpha);
        }
        let tau = c.tau as f32;
        match (&mut self.v_target, &mut self.q_targets) {
            // ψ̄ ← τψ + (1 − τ)ψ̄
            (Some(vt), _) => b.polyak(vt, &self.v.as_ref().unwrap().params, tau),
            // θ̄ᵢ ← τθᵢ + (1 − τ)θ̄ᵢ
            (None, Some((t1, t2))) => {
                b.polyak(t1, &self.q1.params, tau);
                b.polyak(t2, &self.q2.params, tau);
            }
            (None, None) => unreachable!("a learner has targets"),
        }
        self.step += 1;
        if self.step % c.snapshot_interval == 0 {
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
            let mut sets: Vec<&B::Buf> = vec![v_target.unwrap()];
            sets.extend(ring.newest_first().map(|s| &s[0]));
            b.averaged_value_target(target_layout, &sets, &w.s2, &w.r, &w.d, gamma, n, &mut w.y);
        }
        Variant::V2 => {
            let (t1, t2) = q_targets.unwrap();
            let mut sets: Vec<(&B::Buf, &B::Buf)> = vec![(t1, t2)];
            sets.extend(ring.newest_first().map(|s| (&s[0], &s[1])));
            b.averaged_twin_q_target(target_layout, &sets, &w.s2a2, &w.logp2, alpha, &w.r, &w.d, gamma, n, &mut w.y);
        }
    }
}
