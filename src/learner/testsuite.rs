//! The learner test suite, generic over [`Backend`]; instantiate with
//! [`crate::learner_testsuite!`] (as `tests/learner_cpu.rs` does for the CPU backend).
//!
//! * [`k1_equals_plain_sac`]: a K = 1 learner is bitwise a separate, straightforward SAC
//!   implementation (host-side minibatch/noise/target, the plain `y = r + γ(1−d)V̄(s')` or
//!   SAC-v2's `y = r + γ(1−d)(min Q̄(s', a') − α log π(a'|s'))`) over 1000 updates.
//! * [`gradients_match_finite_differences`]: one full step's gradients of every network (and of
//!   log α) against f64 finite differences of the losses of design §4, and the averaged target
//!   against an f64 loop over the K sets, for both variants.
//! * ring / replay / state / acting / determinism / a small learning problem.

use super::{AlphaMode, Learner, LearnerConfig, Replay, SnapshotRing, SnapshotSource, Variant};
use crate::backend::testsuite::{TestRng, assert_close, assert_grad, fd_grad, ref_mlp, ref_tanh_gaussian, to64};
use crate::backend::{AdamStep, Backend, MlpLayout, buffer_from, draws};
use crate::rng::streams;

/// Generates one `#[test]` per learner test for the backend built by `$make` (evaluated once
/// per backend instance a test needs). With `skip_unless = cond`, each test first evaluates
/// `cond` and returns early (printing a note) when it is false — e.g. no GPU adapter.
#[macro_export]
macro_rules! learner_testsuite {
    ($make:expr) => {
        $crate::learner_testsuite!($make, skip_unless = true);
    };
    ($make:expr, skip_unless = $cond:expr) => {
        $crate::learner_testsuite!(@each $make; $cond;
            snapshot_ring_semantics, learner_snapshot_schedule, replay_ring,
            k1_equals_plain_sac, gradients_match_finite_differences,
            state_roundtrip_is_bitwise, act_semantics, update_is_deterministic, learns_a_bandit,
            tape_backwards_side_by_side, an_oversized_learner_is_refused);
    };
    (@each $make:expr; $cond:expr; $($name:ident),* $(,)?) => {
        $(
            #[test]
            fn $name() {
                if !$cond {
                    eprintln!("skipped: {} (backend unavailable)", stringify!($name));
                    return;
                }
                $crate::learner::testsuite::$name(|| $make);
            }
        )*
    };
}

/// A replay of `n` random transitions (terminated on every third row).
pub fn random_replay<B: Backend>(b: &B, n: usize, obs: usize, act: usize, seed: u64) -> Replay<B> {
    let mut rng = TestRng::new(seed);
    let mut r = Replay::new(b, n, obs, act);
    let term: Vec<bool> = (0..n).map(|i| i % 3 == 0).collect();
    r.push(
        b,
        &rng.vec(n * obs, -1.0, 1.0),
        &rng.vec(n * act, -1.0, 1.0),
        &rng.vec(n, -1.0, 1.0),
        &rng.vec(n * obs, -1.0, 1.0),
        &term,
    );
    r
}

fn small_cfg(variant: Variant, k: usize) -> LearnerConfig {
    LearnerConfig {
        variant,
        k,
        snapshot_interval: 3,
        hidden: vec![16, 16],
        batch_size: 16,
        replay_capacity: 200,
        ..LearnerConfig::default()
    }
}

// ----- snapshot ring ------------------------------------------------------------------------

/// Push/fill semantics of the ring itself.
pub fn snapshot_ring_semantics<B: Backend>(make: impl Fn() -> B) {
    let b = make();
    let vals = |ring: &SnapshotRing<B>| -> Vec<Vec<f32>> {
        ring.newest_first().map(|s| ring.download_slot(&b, s).iter().map(|x| x[0]).collect()).collect()
    };
    let mut ring = SnapshotRing::new(&b, 3, &[2, 1]);
    assert_eq!((ring.capacity(), ring.len()), (3, 0));
    assert!(vals(&ring).is_empty(), "a fresh ring holds no snapshots");
    for k in 1..=7 {
        let (x, y) = (buffer_from(&b, &[k as f32, -1.0]), buffer_from(&b, &[10.0 * k as f32]));
        ring.push(&b, &[&x, &y]);
        let want: Vec<Vec<f32>> = (0..k.min(3)).map(|i| vec![(k - i) as f32, 10.0 * (k - i) as f32]).collect();
        assert_eq!(vals(&ring), want, "after {k} pushes: newest first, at most K−1");
        assert_eq!(ring.len(), k.min(3));
    }
    // The pushed copy is independent of the source.
    let mut src = buffer_from(&b, &[5.0, 5.0]);
    let one = buffer_from(&b, &[0.0]);
    ring.push(&b, &[&src, &one]);
    b.upload(&mut src, 0, &[6.0, 6.0]);
    assert_eq!(ring.download_slot(&b, ring.newest_first().next().unwrap())[0], vec![5.0, 5.0]);
    // Members are contiguous per member: slot i of member m at i·len_m of one buffer.
    let newest = ring.newest_first().next().unwrap();
    let (buf, off) = ring.at(newest, 0);
    assert_eq!(off, 2 * newest);
    assert_eq!(b.download(buf)[off..off + 2], [5.0, 5.0]);
    // K = 1: no slots, a push does nothing.
    let mut empty = SnapshotRing::new(&b, 0, &[2]);
    empty.push(&b, &[&src]);
    assert_eq!((empty.len(), empty.newest_first().count()), (0, 0));
}

/// In the learner: a snapshot every `snapshot_interval` steps, of the target (or the online
/// network), the averaged target using 1 + min(pushes, K−1) sets.
pub fn learner_snapshot_schedule<B: Backend>(make: impl Fn() -> B) {
    for (variant, source) in [
        (Variant::V1, SnapshotSource::Target),
        (Variant::V1, SnapshotSource::Online),
        (Variant::V2, SnapshotSource::Target),
        (Variant::V2, SnapshotSource::Online),
    ] {
        let b = make();
        let replay = random_replay(&b, 50, 3, 2, 1);
        let cfg = LearnerConfig { snapshot_interval: 2, snapshot_source: source, k: 3, ..small_cfg(variant, 3) };
        let mut l = Learner::new(b, cfg, 3, 2, 9).unwrap();
        let mut pushed: Vec<Vec<Vec<f32>>> = vec![];
        for step in 1..=9u64 {
            l.update(&replay, 1);
            let b = l.backend();
            if step % 2 == 0 {
                pushed.push(match (variant, source) {
                    (Variant::V1, SnapshotSource::Target) => vec![b.download(l.v_target.as_ref().unwrap())],
                    (Variant::V1, SnapshotSource::Online) => vec![b.download(&l.v.as_ref().unwrap().params)],
                    (Variant::V2, SnapshotSource::Target) => {
                        let (t1, t2) = l.q_targets.as_ref().unwrap();
                        vec![b.download(t1), b.download(t2)]
                    }
                    (Variant::V2, SnapshotSource::Online) => vec![b.download(&l.q1.params), b.download(&l.q2.params)],
                });
            }
            let held: Vec<Vec<Vec<f32>>> = l.ring.newest_first().map(|s| l.ring.download_slot(b, s)).collect();
            let want: Vec<Vec<Vec<f32>>> = pushed.iter().rev().take(2).cloned().collect();
            assert_eq!(held, want, "{variant:?}/{source:?} after step {step}");
            assert_eq!(l.metrics().target_sets, 1 + want.len());
        }
    }
}

// ----- replay -------------------------------------------------------------------------------

/// Ring writes with wrap-around, termination flags, oversize pushes, state round trip.
pub fn replay_ring<B: Backend>(make: impl Fn() -> B) {
    let b = make();
    let mut r = Replay::new(&b, 5, 2, 1);
    type Rows = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>, Vec<bool>);
    let rows = |lo: usize, n: usize| -> Rows {
        let ids: Vec<f32> = (lo..lo + n).map(|i| i as f32).collect();
        (
            ids.iter().flat_map(|&i| [i, i + 0.5]).collect(),
            ids.iter().map(|&i| -i).collect(),
            ids.iter().map(|&i| 100.0 + i).collect(),
            ids.iter().flat_map(|&i| [i + 1.0, i + 1.5]).collect(),
            (lo..lo + n).map(|i| i % 2 == 1).collect(),
        )
    };
    let push = |r: &mut Replay<B>, lo: usize, n: usize| {
        let (o, a, rw, o2, t) = rows(lo, n);
        r.push(&b, &o, &a, &rw, &o2, &t);
    };
    push(&mut r, 0, 3);
    assert_eq!((r.len(), r.head(), r.pushed()), (3, 3, 3));
    push(&mut r, 3, 4); // rows 3, 4 at 3, 4; rows 5, 6 wrap to 0, 1
    assert_eq!((r.len(), r.head(), r.pushed()), (5, 2, 7));
    let phys = [5.0, 6.0, 2.0, 3.0, 4.0];
    let rew: Vec<f32> = phys.iter().map(|i| 100.0 + i).collect();
    assert_eq!(b.download(&r.rew), rew);
    assert_eq!(b.download(&r.act), phys.iter().map(|i| -i).collect::<Vec<_>>());
    assert_eq!(b.download(&r.obs), phys.iter().flat_map(|&i| [i, i + 0.5]).collect::<Vec<_>>());
    assert_eq!(b.download(&r.next_obs), phys.iter().flat_map(|&i| [i + 1.0, i + 1.5]).collect::<Vec<_>>());
    let term: Vec<f32> = phys.iter().map(|&i| if (i as usize) % 2 == 1 { 1.0 } else { 0.0 }).collect();
    assert_eq!(b.download(&r.term), term);

    let (tensors, cursor) = r.state_tensors(&b);
    let mut r2 = Replay::new(&b, 5, 2, 1);
    r2.load_state(&b, &tensors, cursor).unwrap();
    assert_eq!((r2.len(), r2.head(), r2.pushed()), (5, 2, 7));
    assert_eq!(b.download(&r2.obs), b.download(&r.obs));
    assert_eq!(b.download(&r2.term), b.download(&r.term));

    push(&mut r, 10, 12); // only the last 5 (rows 17..22) survive, continuing at head
    assert_eq!((r.len(), r.pushed()), (5, 19));
    let mut got = b.download(&r.rew);
    got.sort_by(f32::total_cmp);
    assert_eq!(got, (17..22).map(|i| 100.0 + i as f32).collect::<Vec<_>>());
    assert_eq!(r.head(), (2 + 12) % 5);
}

// ----- K = 1 ≡ plain SAC ------------------------------------------------------------------------

/// A straightforward SAC (v1 or v2) with K = 1 written against the raw backend ops, with
/// minibatches, noise and the bootstrap target computed on the host.
struct PlainSac<B: Backend> {
    variant: Variant,
    cfg: LearnerConfig,
    obs: usize,
    act: usize,
    seed: u64,
    pi: PlainNet<B>,
    q1: PlainNet<B>,
    q2: PlainNet<B>,
    v: Option<PlainNet<B>>,
    v_target: Option<B::Buf>,
    q_targets: Option<(B::Buf, B::Buf)>,
    log_alpha: PlainNet<B>,
    alpha: B::Buf,
    step: u64,
}

struct PlainNet<B: Backend> {
    layout: MlpLayout,
    p: B::Buf,
    g: B::Buf,
    m: B::Buf,
    v: B::Buf,
}

impl<B: Backend> PlainNet<B> {
    fn new(b: &B, layout: MlpLayout, init: Vec<f32>) -> Self {
        let n = init.len();
        Self { p: buffer_from(b, &init), g: b.alloc(n), m: b.alloc(n), v: b.alloc(n), layout }
    }
}

/// Forward: the outputs of every layer.
fn fwd<B: Backend>(b: &B, layout: &MlpLayout, p: &B::Buf, x: &B::Buf, rows: usize) -> Vec<B::Buf> {
    let mut outs: Vec<B::Buf> = vec![];
    for l in 0..layout.n_layers() {
        let layer = layout.layer(l);
        let mut y = b.alloc(rows * layer.out_dim);
        b.linear_forward(layer, p, if l == 0 { x } else { &outs[l - 1] }, rows, layout.act(l), &mut y);
        outs.push(y);
    }
    outs
}

/// Backward: parameter gradient into `g` if given; returns the input gradient.
#[allow(clippy::too_many_arguments)]
fn bwd<B: Backend>(
    b: &B,
    layout: &MlpLayout,
    p: &B::Buf,
    x: &B::Buf,
    outs: &[B::Buf],
    dy: B::Buf,
    rows: usize,
    mut g: Option<&mut B::Buf>,
) -> B::Buf {
    let mut delta = dy;
    for l in (0..layout.n_layers()).rev() {
        let layer = layout.layer(l);
        let input = if l == 0 { x } else { &outs[l - 1] };
        if let Some(g) = g.as_deref_mut() {
            b.linear_backward_params(layer, input, &delta, rows, g);
        }
        let mut dx = b.alloc(rows * layer.in_dim);
        b.linear_backward_data(layer, p, &delta, rows, (l > 0).then_some(input), &mut dx);
        delta = dx;
    }
    delta
}

impl<B: Backend> PlainSac<B> {
    fn new(b: &B, cfg: &LearnerConfig, obs: usize, act: usize, seed: u64) -> Self {
        let h = &cfg.hidden;
        let pl = MlpLayout::with_hidden(obs, h, 2 * act);
        let ql = MlpLayout::with_hidden(obs + act, h, 1);
        let vl = MlpLayout::with_hidden(obs, h, 1);
        let pi = PlainNet::new(b, pl.clone(), pl.init_params(seed, draws::NET_PI));
        let q1 = PlainNet::new(b, ql.clone(), ql.init_params(seed, draws::NET_Q1));
        let q2 = PlainNet::new(b, ql.clone(), ql.init_params(seed, draws::NET_Q2));
        let (v, v_target, q_targets) = match cfg.variant {
            Variant::V1 => {
                let init = vl.init_params(seed, draws::NET_V);
                (Some(PlainNet::new(b, vl, init.clone())), Some(buffer_from(b, &init)), None)
            }
            Variant::V2 => (None, None, Some((buffer_from(b, &b.download(&q1.p)), buffer_from(b, &b.download(&q2.p))))),
        };
        let log_alpha = PlainNet::new(b, MlpLayout::new(vec![1, 1]), vec![cfg.alpha.ln() as f32]);
        let alpha = buffer_from(b, &[cfg.alpha as f32]);
        Self {
            variant: cfg.variant,
            cfg: cfg.clone(),
            obs,
            act,
            seed,
            pi,
            q1,
            q2,
            v,
            v_target,
            q_targets,
            log_alpha,
            alpha,
            step: 0,
        }
    }

    fn step(&mut self, b: &B, host_replay: &[Vec<f32>; 5], len: usize) {
        let (o, na, n) = (self.obs, self.act, self.cfg.batch_size);
        let t = self.step as u32;
        let gamma = self.cfg.gamma as f32;
        let [ro, ra, rr, ro2, rd] = host_replay;
        // Minibatch on the host.
        let idx: Vec<usize> =
            (0..n).map(|r| draws::minibatch_index(self.seed, t, r as u32, len as u32) as usize).collect();
        let rows_of = |src: &[f32], w: usize| -> Vec<f32> {
            idx.iter().flat_map(|&i| src[i * w..(i + 1) * w].to_vec()).collect()
        };
        let (s, a, r, s2, d) = (rows_of(ro, o), rows_of(ra, na), rows_of(rr, 1), rows_of(ro2, o), rows_of(rd, 1));
        let concat = |x: &[f32], y: &[f32]| -> Vec<f32> {
            (0..n)
                .flat_map(|i| x[i * o..(i + 1) * o].iter().chain(&y[i * na..(i + 1) * na]).copied().collect::<Vec<_>>())
                .collect()
        };
        let noise = |slot: usize| -> Vec<f32> {
            (0..n * na)
                .map(|i| draws::normal(self.seed, streams::UPDATE_NOISE, t, (slot * n * na + i) as u32))
                .collect()
        };
        let sb = buffer_from(b, &s);
        let sab = buffer_from(b, &concat(&s, &a));
        let mut met = b.alloc(8);

        // The plain SAC target, computed on the host from one target network.
        let alpha_now = b.download(&self.alpha)[0];
        let y: Vec<f32> = match self.variant {
            Variant::V1 => {
                let vbar = b.download(
                    fwd(b, &self.v.as_ref().unwrap().layout, self.v_target.as_ref().unwrap(), &buffer_from(b, &s2), n)
                        .last()
                        .unwrap(),
                );
                (0..n).map(|i| r[i] + (gamma * (1.0 - d[i])) * vbar[i]).collect()
            }
            Variant::V2 => {
                let head = fwd(b, &self.pi.layout, &self.pi.p, &buffer_from(b, &s2), n);
                let (mut a2, mut lp2) = (b.alloc(n * na), b.alloc(n));
                b.tanh_gaussian_sample(n, na, head.last().unwrap(), &buffer_from(b, &noise(1)), &mut a2, &mut lp2);
                let s2a2 = buffer_from(b, &concat(&s2, &b.download(&a2)));
                let (t1, t2) = self.q_targets.as_ref().unwrap();
                let q1 = b.download(fwd(b, &self.q1.layout, t1, &s2a2, n).last().unwrap());
                let q2 = b.download(fwd(b, &self.q1.layout, t2, &s2a2, n).last().unwrap());
                let lp2 = b.download(&lp2);
                (0..n).map(|i| r[i] + (gamma * (1.0 - d[i])) * (q1[i].min(q2[i]) - alpha_now * lp2[i])).collect()
            }
        };
        let yb = buffer_from(b, &y);

        for (q, slot) in [(&mut self.q1, 0), (&mut self.q2, 1)] {
            let outs = fwd(b, &q.layout, &q.p, &sab, n);
            let mut dq = b.alloc(n);
            b.half_mse_grad(n, outs.last().unwrap(), &yb, &mut dq, &mut met, slot);
            bwd(b, &q.layout, &q.p, &sab, &outs, dq, n, Some(&mut q.g));
        }

        let pi_outs = fwd(b, &self.pi.layout, &self.pi.p, &sb, n);
        let eps = buffer_from(b, &noise(0));
        let (mut a_pi, mut logp) = (b.alloc(n * na), b.alloc(n));
        b.tanh_gaussian_sample(n, na, pi_outs.last().unwrap(), &eps, &mut a_pi, &mut logp);
        let spa = buffer_from(b, &concat(&s, &b.download(&a_pi)));
        let qp1 = fwd(b, &self.q1.layout, &self.q1.p, &spa, n);
        let qp2 = fwd(b, &self.q2.layout, &self.q2.p, &spa, n);

        if let Some(v) = &mut self.v {
            let mut vt = b.alloc(n);
            b.soft_value_target(n, qp1.last().unwrap(), qp2.last().unwrap(), &logp, &self.alpha, &mut vt);
            let outs = fwd(b, &v.layout, &v.p, &sb, n);
            let mut dv = b.alloc(n);
            b.half_mse_grad(n, outs.last().unwrap(), &vt, &mut dv, &mut met, 2);
            bwd(b, &v.layout, &v.p, &sb, &outs, dv, n, Some(&mut v.g));
        }

        let (mut g1, mut g2, mut gl) = (b.alloc(n), b.alloc(n), b.alloc(n));
        b.policy_loss_grad(
            n,
            qp1.last().unwrap(),
            qp2.last().unwrap(),
            &logp,
            &self.alpha,
            &mut g1,
            &mut g2,
            &mut gl,
            &mut met,
            3,
        );
        let dx1 = b.download(&bwd(b, &self.q1.layout, &self.q1.p, &spa, &qp1, g1, n, None));
        let dx2 = b.download(&bwd(b, &self.q2.layout, &self.q2.p, &spa, &qp2, g2, n, None));
        let g_a: Vec<f32> =
            (0..n).flat_map(|i| (0..na).map(move |j| i * (o + na) + o + j)).map(|k| dx1[k] + dx2[k]).collect();
        let mut d_head = b.alloc(n * 2 * na);
        b.tanh_gaussian_backward(n, na, pi_outs.last().unwrap(), &eps, &a_pi, &buffer_from(b, &g_a), &gl, &mut d_head);
        bwd(b, &self.pi.layout, &self.pi.p, &sb, &pi_outs, d_head, n, Some(&mut self.pi.g));

        let auto = self.cfg.alpha_mode == AlphaMode::Auto;
        if auto {
            let h = -(na as f32);
            b.alpha_loss_grad(n, &logp, &self.alpha, h, &mut self.log_alpha.g, &mut met, 4);
        }
        let c = &self.cfg;
        let h = AdamStep::new(c.lr, c.adam_beta1, c.adam_beta2, c.adam_eps, self.step + 1);
        let mut nets: Vec<&mut PlainNet<B>> = vec![&mut self.pi, &mut self.q1, &mut self.q2];
        if let Some(v) = &mut self.v {
            nets.push(v);
        }
        if auto {
            nets.push(&mut self.log_alpha);
        }
        for net in nets {
            b.adam(&mut net.p, &net.g, &mut net.m, &mut net.v, h);
        }
        if auto {
            b.exp(1, &self.log_alpha.p, &mut self.alpha);
        }
        let tau = c.tau as f32;
        if let Some(vt) = &mut self.v_target {
            b.polyak(vt, &self.v.as_ref().unwrap().p, tau);
        }
        if let Some((t1, t2)) = &mut self.q_targets {
            b.polyak(t1, &self.q1.p, tau);
            b.polyak(t2, &self.q2.p, tau);
        }
        self.step += 1;
    }
}

/// K = 1 is exactly standard SAC: bitwise over 1000 updates, for SAC-v1 (fixed α) and SAC-v2
/// (learned α), with snapshot pushes happening (and doing nothing) along the way.
pub fn k1_equals_plain_sac<B: Backend>(make: impl Fn() -> B) {
    for (variant, alpha_mode) in [(Variant::V1, AlphaMode::Fixed), (Variant::V2, AlphaMode::Auto)] {
        let b = make();
        let (obs, act, seed) = (3, 2, 77);
        let cfg = LearnerConfig { k: 1, snapshot_interval: 7, alpha_mode, ..small_cfg(variant, 1) };
        let replay = random_replay(&b, 150, obs, act, 5);
        let host: [Vec<f32>; 5] =
            [&replay.obs, &replay.act, &replay.rew, &replay.next_obs, &replay.term].map(|x| b.download(x));
        let mut plain = PlainSac::new(&b, &cfg, obs, act, seed);
        let mut l = Learner::new(make(), cfg, obs, act, seed).unwrap();
        // The learner owns its own backend instance: move the replay contents over.
        let replay_l = {
            let mut r = Replay::new(l.backend(), 150, obs, act);
            let (t, cur) = replay.state_tensors(&b);
            r.load_state(l.backend(), &t, cur).unwrap();
            r
        };
        for step in 1..=1000u64 {
            // In the backend's arithmetic mode, as `Learner::update` runs (CPU: denormals flushed).
            B::compute_scope(|| plain.step(&b, &host, replay.len()));
            l.update(&replay_l, 1);
            if step == 1 || step % 100 == 0 {
                let lbk = l.backend();
                let same = |what: &str, x: &B::Buf, y: &B::Buf| {
                    assert_eq!(
                        lbk.download(x),
                        b.download(y),
                        "{variant:?} K=1 vs plain SAC: {what} differs at step {step}"
                    );
                };
                same("pi", &l.pi.params, &plain.pi.p);
                same("q1", &l.q1.params, &plain.q1.p);
                same("q2", &l.q2.params, &plain.q2.p);
                same("q1 adam v", &l.q1.v, &plain.q1.v);
                same("pi adam m", &l.pi.m, &plain.pi.m);
                same("alpha", &l.alpha, &plain.alpha);
                if let Some(v) = &l.v {
                    same("v", &v.params, &plain.v.as_ref().unwrap().p);
                    same("v_target", l.v_target.as_ref().unwrap(), plain.v_target.as_ref().unwrap());
                }
                if let Some((t1, t2)) = &l.q_targets {
                    let (p1, p2) = plain.q_targets.as_ref().unwrap();
                    same("q1_target", t1, p1);
                    same("q2_target", t2, p2);
                }
            }
        }
        assert_eq!(l.snapshots_held(), 0);
    }
}

// ----- gradients of a full step against finite differences --------------------------------------

/// `concat(x, y)` row by row.
fn concat64(x: &[f64], xw: usize, y: &[f64], yw: usize, rows: usize) -> Vec<f64> {
    (0..rows)
        .flat_map(|i| x[i * xw..(i + 1) * xw].iter().chain(&y[i * yw..(i + 1) * yw]).copied().collect::<Vec<_>>())
        .collect()
}

fn half_mse64(p: &[f64], t: &[f64]) -> f64 {
    0.5 * p.iter().zip(t).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() / p.len() as f64
}

/// After a few steps (snapshot ring partly filled, K = 3), one step's gradients — J_Q for both
/// critics, J_V, J_π, and J(α) w.r.t. log α — against f64 finite differences of the losses of
/// design §4 evaluated on that step's minibatch and noise; and its target y against an f64 loop
/// over the K sets.
pub fn gradients_match_finite_differences<B: Backend>(make: impl Fn() -> B) {
    for variant in [Variant::V1, Variant::V2] {
        let (obs, act, n) = (3, 2, 32);
        let cfg = LearnerConfig {
            variant,
            k: 3,
            snapshot_interval: 2,
            hidden: vec![8, 8],
            batch_size: n,
            tau: 0.3,
            lr: 1e-2,
            alpha: 0.3,
            alpha_mode: AlphaMode::Auto,
            ..LearnerConfig::default()
        };
        let b0 = make();
        let replay_b = random_replay(&b0, 40, obs, act, 3);
        let mut l = Learner::new(make(), cfg.clone(), obs, act, 21).unwrap();
        let replay = {
            let mut r = Replay::new(l.backend(), 40, obs, act);
            let (t, cur) = replay_b.state_tensors(&b0);
            r.load_state(l.backend(), &t, cur).unwrap();
            r
        };
        l.update(&replay, 3); // one snapshot (after step 2)
        assert_eq!(l.snapshots_held(), 1);
        // Make Q₂ a small perturbation of Q₁ so that min(Q₁, Q₂) takes both branches in the batch.
        let mut q2 = l.backend().download(&l.q1.params);
        let mut noise = TestRng::new(17);
        for x in q2.iter_mut() {
            *x += 0.05 * noise.uniform(-1.0, 1.0) as f32;
        }
        l.b.upload(&mut l.q2.params, 0, &q2);
        l.compute_gradients(&replay, true);
        let b = l.backend();
        let dl = |x: &B::Buf| to64(&b.download(x));
        let w = &l.work;
        let s = dl(&w.s);
        let sa = dl(&w.sa);
        let (r, d, s2) = (dl(&w.r), dl(&w.d), dl(&w.s2));
        let y = dl(&w.y);
        let eps = dl(&w.eps);
        let alpha = dl(&l.alpha)[0];
        let gamma = cfg.gamma;
        let (pl, ql) = (l.pi.layout.clone(), l.q1.layout.clone());
        let (pi_p, q1_p, q2_p) = (dl(&l.pi.params), dl(&l.q1.params), dl(&l.q2.params));
        let hbar = -(act as f64);

        // y against an explicit f64 loop over the K sets that exist (current target + ring).
        let y_ref: Vec<f64> = match variant {
            Variant::V1 => {
                let vl = l.v.as_ref().unwrap().layout.clone();
                let mut sets = vec![dl(l.v_target.as_ref().unwrap())];
                sets.extend(l.ring.newest_first().map(|s| to64(&l.ring.download_slot(b, s)[0])));
                let mut vsum = vec![0.0; n];
                for p in &sets {
                    for (acc, v) in vsum.iter_mut().zip(ref_mlp(&vl, p, &s2, n)) {
                        *acc += v;
                    }
                }
                (0..n).map(|i| r[i] + gamma * (1.0 - d[i]) * vsum[i] / sets.len() as f64).collect()
            }
            Variant::V2 => {
                let eps2 = dl(&w.eps2);
                let (a2, lp2) = ref_tanh_gaussian(n, act, &ref_mlp(&pl, &pi_p, &s2, n), &eps2);
                let s2a2 = concat64(&s2, obs, &a2, act, n);
                let (t1, t2) = l.q_targets.as_ref().unwrap();
                let mut sets = vec![(dl(t1), dl(t2))];
                sets.extend(l.ring.newest_first().map(|s| {
                    let m = l.ring.download_slot(b, s);
                    (to64(&m[0]), to64(&m[1]))
                }));
                let mut qsum = vec![0.0; n];
                for (p1, p2) in &sets {
                    let (q1, q2) = (ref_mlp(&ql, p1, &s2a2, n), ref_mlp(&ql, p2, &s2a2, n));
                    for i in 0..n {
                        qsum[i] += q1[i].min(q2[i]);
                    }
                }
                (0..n).map(|i| r[i] + gamma * (1.0 - d[i]) * (qsum[i] / sets.len() as f64 - alpha * lp2[i])).collect()
            }
        };
        assert_close(&format!("{variant:?} averaged target"), &b.download(&w.y), &y_ref, 1e-5, 1e-5);

        // J_Q(θᵢ) = ½·mean(Q_θᵢ(s, a) − y)², y fixed.
        for (name, p, g) in [("q1", &q1_p, &l.q1.grads), ("q2", &q2_p, &l.q2.grads)] {
            let f = |th: &[f64]| half_mse64(&ref_mlp(&ql, th, &sa, n), &y);
            assert_grad(&format!("{variant:?} dJ_Q/d{name}"), &b.download(g), &fd_grad(f, p));
        }

        // The policy sample ã(φ) and the losses built on it.
        let sample = |phi: &[f64]| ref_tanh_gaussian(n, act, &ref_mlp(&pl, phi, &s, n), &eps);
        let min_q = |a: &[f64]| -> Vec<f64> {
            let spa = concat64(&s, obs, a, act, n);
            let (q1, q2) = (ref_mlp(&ql, &q1_p, &spa, n), ref_mlp(&ql, &q2_p, &spa, n));
            q1.iter().zip(&q2).map(|(x, y)| x.min(*y)).collect()
        };
        let (a_ref, logp_ref) = sample(&pi_p);
        assert_close("ã", &b.download(&w.a_pi), &a_ref, 1e-5, 1e-6);
        // Both branches of min(Q₁, Q₂) must occur, or half of the policy gradient goes untested.
        let (qa, qb) = (dl(w.q1_spa.out()), dl(w.q2_spa.out()));
        let first = (0..n).filter(|&i| qa[i] <= qb[i]).count();
        assert!(first > 0 && first < n, "{variant:?}: min(Q1, Q2) picks Q1 on {first} of {n} rows");

        // J_π(φ) = mean(α log π(ã|s) − min Q(s, ã)).
        let j_pi = |phi: &[f64]| {
            let (a, lp) = sample(phi);
            let mq = min_q(&a);
            (0..n).map(|i| alpha * lp[i] - mq[i]).sum::<f64>() / n as f64
        };
        assert_grad(&format!("{variant:?} dJ_pi/dphi"), &b.download(&l.pi.grads), &fd_grad(j_pi, &pi_p));

        // J_V(ψ) = ½·mean(V(s) − [min Q(s, ã) − α log π(ã|s)])².
        if let Some(v) = &l.v {
            let mq = min_q(&a_ref);
            let vt: Vec<f64> = (0..n).map(|i| mq[i] - alpha * logp_ref[i]).collect();
            let f = |psi: &[f64]| half_mse64(&ref_mlp(&v.layout, psi, &s, n), &vt);
            assert_grad(&format!("{variant:?} dJ_V/dpsi"), &b.download(&v.grads), &fd_grad(f, &dl(&v.params)));
        }

        // J(α) = mean(−α(log π + H̄)) w.r.t. log α.
        let j_alpha = |la: &[f64]| -la[0].exp() * logp_ref.iter().map(|lp| lp + hbar).sum::<f64>() / n as f64;
        assert_grad(
            &format!("{variant:?} dJ_alpha/dlog_alpha"),
            &b.download(&l.log_alpha.grads),
            &fd_grad(j_alpha, &[alpha.ln()]),
        );

        // The metrics read back the same step.
        let m = l.metrics();
        assert!((m.pi_loss as f64 - j_pi(&pi_p)).abs() < 1e-4, "pi loss metric");
        assert_eq!(m.target_sets, 2);
    }
}

// ----- state, acting, determinism, learning -------------------------------------------------------

fn state_eq(a: &[super::Tensor], b: &[super::Tensor]) {
    assert_eq!(a.len(), b.len(), "tensor count");
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.0, y.0);
        assert_eq!(x.2, y.2, "{} shape", x.0);
        assert_eq!(x.1, y.1, "{} differs", x.0);
    }
}

/// Export → import into a fresh learner → both continue bitwise identically (updates, acting).
pub fn state_roundtrip_is_bitwise<B: Backend>(make: impl Fn() -> B) {
    for variant in [Variant::V1, Variant::V2] {
        let (obs, act) = (4, 2);
        let cfg = LearnerConfig { k: 3, snapshot_interval: 4, alpha_mode: AlphaMode::Auto, ..small_cfg(variant, 3) };
        let mut a = Learner::new(make(), cfg.clone(), obs, act, 5).unwrap();
        let ra = random_replay(a.backend(), 100, obs, act, 2);
        a.update(&ra, 30);
        let o = TestRng::new(3).vec(6 * obs, -1.0, 1.0);
        a.act(&o, false);
        let tensors = a.state_tensors();
        let scalars = a.state_scalars();
        assert_eq!((scalars.step, scalars.act_calls, scalars.snapshot_len), (30, 1, 2));
        let find = |name: &str| tensors.iter().find(|t| t.0 == name).unwrap_or_else(|| panic!("no {name}"));
        assert_eq!(find("pi.0.weight").2, vec![16, obs]);
        assert_eq!(find("pi.2.bias").2, vec![2 * act]);
        assert_eq!(find("q1.0.weight.exp_avg_sq").2, vec![16, obs + act]);
        assert_eq!(find("snapshot.1.0.2.weight").2, vec![1, 16]);
        assert_eq!(find("log_alpha").2, vec![1]);
        // JSON round trip of the scalars (what a checkpoint writer stores).
        let scalars: super::LearnerScalars = serde_json::from_str(&serde_json::to_string(&scalars).unwrap()).unwrap();

        let mut bl = Learner::new(make(), cfg.clone(), obs, act, 999).unwrap();
        bl.load_state(&tensors, &scalars).unwrap();
        state_eq(&bl.state_tensors(), &tensors);
        let rb = random_replay(bl.backend(), 100, obs, act, 2);
        a.update(&ra, 20);
        bl.update(&rb, 20);
        state_eq(&a.state_tensors(), &bl.state_tensors());
        assert_eq!(a.act(&o, false), bl.act(&o, false));
        assert_eq!(a.metrics(), bl.metrics());

        // Mismatches are refused.
        let mut other = Learner::new(make(), LearnerConfig { k: 2, ..cfg.clone() }, obs, act, 5).unwrap();
        assert!(other.load_state(&tensors, &scalars).is_err(), "a different config must be refused");
        let mut short = tensors.clone();
        short.pop();
        let mut c = Learner::new(make(), cfg, obs, act, 5).unwrap();
        assert!(c.load_state(&short, &scalars).is_err(), "a missing tensor must be refused");
    }
}

/// Deterministic actions are tanh(μ); stochastic ones use the ACT_NOISE mapping and advance the
/// acting counter; all lie in (−1, 1).
pub fn act_semantics<B: Backend>(make: impl Fn() -> B) {
    let (obs, act, rows, seed) = (5, 3, 7, 123);
    let mut l = Learner::new(make(), small_cfg(Variant::V1, 1), obs, act, seed).unwrap();
    let o = TestRng::new(8).vec(rows * obs, -2.0, 2.0);
    let head = ref_mlp(&l.pi.layout, &to64(&l.backend().download(&l.pi.params)), &to64(&o), rows);
    let mu_tanh: Vec<f64> =
        (0..rows).flat_map(|r| (0..act).map(move |j| (r, j))).map(|(r, j)| head[r * 2 * act + j].tanh()).collect();
    assert_close("deterministic act", &l.act(&o, true), &mu_tanh, 1e-5, 1e-6);
    assert_eq!(l.act_calls, 0, "deterministic acting draws no noise");
    for call in 0..3u32 {
        let eps: Vec<f64> =
            (0..rows * act).map(|i| draws::normal(seed, streams::ACT_NOISE, call, i as u32) as f64).collect();
        let (want, _) = ref_tanh_gaussian(rows, act, &head, &eps);
        let got = l.act(&o, false);
        assert_close(&format!("stochastic act {call}"), &got, &want, 1e-5, 1e-6);
        assert!(got.iter().all(|a| a.abs() <= 1.0));
    }
    assert_eq!(l.act_calls, 3);
    assert_eq!(l.act(&o[..obs], true).len(), act, "a different batch size works");
}

/// A learner whose replay buffer no backend holds (2³² − 1 transitions of 2²⁰ floats: 16 PiB
/// in one buffer) is an error naming the flag to lower, before anything is allocated.
pub fn an_oversized_learner_is_refused<B: Backend>(make: impl Fn() -> B) {
    let cfg = LearnerConfig { replay_capacity: u32::MAX as usize, ..LearnerConfig::default() };
    let e = Learner::new(make(), cfg, 1 << 20, 2, 0).err().expect("the learner must be refused").to_string();
    assert!(e.contains("replay buffer") && e.ends_with("lower --replay-capacity"), "{e}");
}

/// Same seed ⇒ bitwise the same run; another seed ⇒ a different one.
pub fn update_is_deterministic<B: Backend>(make: impl Fn() -> B) {
    let run = |seed: u64| {
        let mut l = Learner::new(make(), small_cfg(Variant::V1, 3), 3, 2, seed).unwrap();
        let r = random_replay(l.backend(), 64, 3, 2, 4);
        l.update(&r, 40);
        l.state_tensors()
    };
    let (a, b, c) = (run(1), run(1), run(2));
    state_eq(&a, &b);
    assert_ne!(a[0].1, c[0].1, "a different seed must give different parameters");
}

/// A one-step bandit (reward 1 − 4(a − 0.5)², continuing with γ = 0.5): both variants learn
/// tanh(μ) ≈ 0.5 from uniformly random off-policy data; learned α moves and stays finite.
pub fn learns_a_bandit<B: Backend>(make: impl Fn() -> B) {
    for (variant, alpha_mode) in [(Variant::V1, AlphaMode::Fixed), (Variant::V2, AlphaMode::Auto)] {
        let (obs, act, n) = (2, 1, 2000);
        let mut rng = TestRng::new(31);
        let cfg = LearnerConfig {
            variant,
            k: 3,
            snapshot_interval: 100,
            gamma: 0.5,
            lr: 3e-3,
            hidden: vec![32, 32],
            batch_size: 64,
            alpha: 0.02,
            alpha_mode,
            ..LearnerConfig::default()
        };
        let mut l = Learner::new(make(), cfg, obs, act, 3).unwrap();
        let mut replay = Replay::new(l.backend(), n, obs, act);
        let a = rng.vec(n, -1.0, 1.0);
        let r: Vec<f32> = a.iter().map(|&x| 1.0 - 4.0 * (x - 0.5) * (x - 0.5)).collect();
        let term: Vec<bool> = (0..n).map(|i| i % 2 == 0).collect();
        replay.push(l.backend(), &rng.vec(n * obs, -1.0, 1.0), &a, &r, &rng.vec(n * obs, -1.0, 1.0), &term);
        l.update(&replay, 1500);
        let probe = rng.vec(8 * obs, -1.0, 1.0);
        let acts = l.act(&probe, true);
        for &x in &acts {
            assert!((x - 0.5).abs() < 0.1, "{variant:?}: learned action {x}, want ≈ 0.5 ({acts:?})");
        }
        let m = l.metrics();
        assert!(m.q_loss.is_finite() && m.pi_loss.is_finite());
        if alpha_mode == AlphaMode::Auto {
            assert!(m.alpha.is_finite() && m.alpha > 0.0 && m.alpha != 0.02, "alpha {}", m.alpha);
            assert!(m.alpha_loss.is_some());
        } else {
            assert_eq!(m.alpha, 0.02);
            assert!(m.v_loss.is_some());
        }
    }
}

/// The interleaved backward passes of a gradient step are bitwise the plain ones:
/// [`nets::backward_pair_beside`] two [`nets::backward_pair`] calls (the critics' backward with
/// parameter gradients on one batch, the action-gradient pass on another), and
/// [`nets::backward_two`] two [`Tape::backward`] calls (π and V: heads of different widths).
pub fn tape_backwards_side_by_side<B: Backend>(make: impl Fn() -> B) {
    use super::nets::{Tape, backward_pair, backward_pair_beside, backward_two, forward_pair, forward_two};
    let b = make();
    let mut rng = TestRng::new(41);
    let (rows, obs, act) = (37, 5, 3);
    let q = MlpLayout::new(vec![obs + act, 24, 20, 1]);
    let pi = MlpLayout::new(vec![obs, 24, 20, 2 * act]);
    let v = MlpLayout::new(vec![obs, 24, 20, 1]);
    let param = |l: &MlpLayout, rng: &mut TestRng| buffer_from(&b, &rng.vec(l.n_params(), -0.4, 0.4));
    let qp = [param(&q, &mut rng), param(&q, &mut rng)];
    let (sa, spa) = (
        buffer_from(&b, &rng.vec(rows * (obs + act), -1.0, 1.0)),
        buffer_from(&b, &rng.vec(rows * (obs + act), -1.0, 1.0)),
    );
    let dq = [buffer_from(&b, &rng.vec(rows, -1.0, 1.0)), buffer_from(&b, &rng.vec(rows, -1.0, 1.0))];
    let gq = [buffer_from(&b, &rng.vec(rows, -1.0, 1.0)), buffer_from(&b, &rng.vec(rows, -1.0, 1.0))];
    let tapes = |x: &B::Buf| {
        let mut t = [Tape::new(&b, &q, rows), Tape::new(&b, &q, rows)];
        let [t0, t1] = &mut t;
        forward_pair(&b, &q, [&qp[0], &qp[1]], x, [t0, t1]);
        t
    };
    let zeros = |n: usize| b.alloc(n);
    // Reference: two backward_pair calls.
    let (mut ta, mut ua) = (tapes(&sa), tapes(&spa));
    let (mut ga, mut aa) = ([zeros(q.n_params()), zeros(q.n_params())], zeros(rows * act));
    {
        let ([t0, t1], [g0, g1]) = (&mut ta, &mut ga);
        backward_pair(&b, &q, [&qp[0], &qp[1]], &sa, [&dq[0], &dq[1]], [t0, t1], Some([g0, g1]), None);
        let [u0, u1] = &mut ua;
        backward_pair(&b, &q, [&qp[0], &qp[1]], &spa, [&gq[0], &gq[1]], [u0, u1], None, Some((obs, act, &mut aa)));
    }
    let (mut tb, mut ub) = (tapes(&sa), tapes(&spa));
    let (mut gb, mut ab) = ([zeros(q.n_params()), zeros(q.n_params())], zeros(rows * act));
    {
        let ([t0, t1], [u0, u1], [g0, g1]) = (&mut tb, &mut ub, &mut gb);
        backward_pair_beside(
            &b,
            &q,
            [&qp[0], &qp[1]],
            (&sa, [&dq[0], &dq[1]], [t0, t1], [g0, g1]),
            ([&gq[0], &gq[1]], [u0, u1], (obs, act, &mut ab)),
        );
    }
    for m in 0..2 {
        assert_eq!(b.download(&ga[m]), b.download(&gb[m]), "backward_pair_beside: critic {m} gradients");
    }
    assert_eq!(b.download(&aa), b.download(&ab), "backward_pair_beside: the action gradient");

    // π and V on s: backward_two against two Tape::backward calls.
    let s = buffer_from(&b, &rng.vec(rows * obs, -1.0, 1.0));
    let (pp, vp) = (param(&pi, &mut rng), param(&v, &mut rng));
    let (dpi, dv) = (buffer_from(&b, &rng.vec(rows * 2 * act, -1.0, 1.0)), buffer_from(&b, &rng.vec(rows, -1.0, 1.0)));
    let run = |two: bool| {
        let (mut tp, mut tv) = (Tape::new(&b, &pi, rows), Tape::new(&b, &v, rows));
        forward_two(&b, [&pi, &v], [&pp, &vp], &s, [&mut tp, &mut tv]);
        let (mut g0, mut g1) = (zeros(pi.n_params()), zeros(v.n_params()));
        if two {
            backward_two(&b, [&pi, &v], [&pp, &vp], &s, [&dpi, &dv], [&mut tp, &mut tv], [&mut g0, &mut g1]);
        } else {
            tp.backward(&b, &pi, &pp, &s, &dpi, Some(&mut g0), None);
            tv.backward(&b, &v, &vp, &s, &dv, Some(&mut g1), None);
        }
        (b.download(&g0), b.download(&g1))
    };
    assert_eq!(run(true), run(false), "backward_two: π's and V's gradients");
}
