//! The learner on the wgpu backend with its fused kernels (paired critics, the one-pass K-set
//! target, fused bias gradients, …):
//! * the generic learner tests that hold on any backend (`asac_gpu::learner::testsuite`): full-step
//!   gradients against finite differences, the snapshot schedule, bitwise state round trips and
//!   determinism, acting. (`k1_equals_plain_sac` is CPU-only: its plain SAC draws the noise on
//!   the host, and the WGSL normals agree with the CPU's to a few ulp, not bitwise;
//!   `learns_a_bandit` is minutes on lavapipe.)
//! * fused against unfused: the same learner recorded with `WgpuOptions::fuse` on and off must
//!   agree after many steps — bitwise wherever the fused kernel keeps the summation order of the
//!   chain it replaces, which all of them do.
//!
//! Skips without an adapter.

use asac_gpu::backend::Backend;
use asac_gpu::backend::wgpu::{KGroups, WgpuBackend, WgpuOptions};
use asac_gpu::learner::testsuite as suite;
use asac_gpu::learner::{AlphaMode, Learner, LearnerConfig, Metrics, Tensor, Variant};

fn gpu(fuse: bool) -> Option<WgpuBackend> {
    WgpuBackend::for_tests(WgpuOptions { fuse, ..WgpuOptions::default() })
}

macro_rules! generic {
    ($($name:ident),*) => {$(
        #[test]
        fn $name() {
            if gpu(true).is_none() {
                return;
            }
            suite::$name(|| gpu(true).unwrap());
        }
    )*};
}

generic!(
    snapshot_ring_semantics,
    learner_snapshot_schedule,
    replay_ring,
    gradients_match_finite_differences,
    state_roundtrip_is_bitwise,
    act_semantics,
    update_is_deterministic,
    tape_backwards_side_by_side,
    an_oversized_learner_is_refused
);

/// A learner with learned α and a snapshot every 5 steps.
fn auto_alpha(
    variant: Variant,
    k: usize,
    hidden: Vec<usize>,
    batch_size: usize,
    replay_capacity: usize,
) -> LearnerConfig {
    LearnerConfig {
        variant,
        k,
        alpha_mode: AlphaMode::Auto,
        snapshot_interval: 5,
        hidden,
        batch_size,
        replay_capacity,
        ..LearnerConfig::default()
    }
}

/// A learner's state tensors, its metrics and the dispatches its backend recorded.
type Run = (Vec<Tensor>, Metrics, u64);

/// A learner of `cfg` on `b` after `steps` steps on a random 6-obs, 3-action replay of `replay` rows.
fn train(b: WgpuBackend, cfg: &LearnerConfig, replay: usize, steps: usize) -> Run {
    let mut l = Learner::new(b, cfg.clone(), 6, 3, 11).unwrap();
    let r = suite::random_replay(l.backend(), replay, 6, 3, 2);
    l.update(&r, steps);
    let d = l.backend().dispatch_count().unwrap();
    (l.state_tensors(), l.metrics(), d)
}

/// The two runs' metrics and every state tensor are bitwise equal (`what`: how they differ).
fn assert_same_bits(a: &Run, b: &Run, what: &str) {
    assert_eq!(a.1, b.1, "{what}: metrics");
    assert_eq!(a.0.len(), b.0.len());
    for (x, y) in a.0.iter().zip(&b.0) {
        assert_eq!(x.0, y.0);
        assert!(x.1 == y.1, "{what}: {} differs", x.0);
    }
}

/// Both variants, K = 1 and a full ring of K = 4, learned α: fused and unfused recordings of
/// the same learner give the same state after 60 steps (snapshots pushed every 5 steps).
#[test]
fn fused_kernels_match_unfused() {
    if gpu(true).is_none() {
        return;
    }
    for (variant, k, alpha_mode) in
        [(Variant::V1, 1, AlphaMode::Fixed), (Variant::V1, 4, AlphaMode::Auto), (Variant::V2, 4, AlphaMode::Auto)]
    {
        let cfg = LearnerConfig {
            variant,
            k,
            alpha_mode,
            snapshot_interval: 5,
            hidden: vec![48, 40],
            batch_size: 37,
            replay_capacity: 300,
            ..LearnerConfig::default()
        };
        let (a, b) = (train(gpu(true).unwrap(), &cfg, 300, 60), train(gpu(false).unwrap(), &cfg, 300, 60));
        println!("{variant:?} K={k}: {} dispatches fused, {} unfused", a.2, b.2);
        assert!(a.2 < b.2, "fusion must record fewer dispatches");
        assert_same_bits(&a, &b, &format!("{variant:?} K={k}, fused against unfused kernels"));
        // The critics' heads inside the hidden layer's backward (off by default): one dispatch
        // fewer per step, the same bits.
        let head = WgpuBackend::for_tests(WgpuOptions { head_join: true, ..WgpuOptions::default() }).unwrap();
        let c = train(head, &cfg, 300, 60);
        assert_eq!(c.2 + 60, a.2, "{variant:?} K={k}: the head join saves one dispatch per step");
        assert_same_bits(&c, &b, &format!("{variant:?} K={k}, the head join against unfused kernels"));
    }
}

/// The backward products in the ranged order with their k-group tiling (`WgpuOptions::kgroups`,
/// at a batch and widths of at least 64, so that the weight and data gradients sum in ranges),
/// all of them or only the thin ones (`KGroups::Thin`: the heads' and input layers' weight
/// gradients ranged, the hidden layers' products in k order): fused and unfused recordings still
/// give the same bits (the unfused bias gradient's column sum sums in the same ranges), the head
/// join too; against the default order the state differs, but only by float rounding.
#[test]
fn kgroups_fused_match_unfused() {
    if gpu(true).is_none() {
        return;
    }
    for (kgroups, variant) in [
        (KGroups::All, Variant::V1),
        (KGroups::All, Variant::V2),
        (KGroups::Thin, Variant::V1),
        (KGroups::Thin, Variant::V2),
    ] {
        let opts = |fuse, head_join| WgpuOptions { fuse, head_join, kgroups, ..WgpuOptions::default() };
        let cfg = LearnerConfig {
            variant,
            k: 3,
            alpha_mode: AlphaMode::Auto,
            snapshot_interval: 5,
            hidden: vec![64, 72],
            batch_size: 70,
            replay_capacity: 200,
            ..LearnerConfig::default()
        };
        let run = |o| train(WgpuBackend::for_tests(o).unwrap(), &cfg, 200, 20);
        let (a, b, c) = (run(opts(true, false)), run(opts(false, false)), run(opts(true, true)));
        let what = format!("{variant:?}, {kgroups:?}");
        assert_same_bits(&a, &b, &format!("{what}: k groups, fused against unfused kernels"));
        assert_same_bits(&c, &b, &format!("{what}: k groups and the head join against unfused kernels"));
        let plain = run(WgpuOptions { kgroups: KGroups::Off, ..WgpuOptions::default() });
        let mut worst = 0.0f32;
        for (x, y) in a.0.iter().zip(&plain.0) {
            for (u, v) in x.1.iter().zip(&y.1) {
                worst = worst.max((u - v).abs() / u.abs().max(v.abs()).max(1e-2));
            }
        }
        println!("{what}: k groups against k order after 20 steps: max rel diff {worst:e}");
        assert!(worst > 0.0, "{what}: the ranged order changed nothing: is it applied?");
        assert!(worst < 1e-3, "{what}: the ranged order moved the state by {worst:e}");
    }
}

/// Shaders compiled without runtime checks (`ShaderChecks::Off`, what the CLI uses) give the same
/// learner state, bitwise, as the fully checked ones the rest of the suite runs: no kernel reads
/// or writes out of bounds (a checked access would be clamped and change the result).
#[test]
fn unchecked_shaders_give_the_same_bits() {
    use asac_gpu::gpu::{GpuContext, GpuOptions, ShaderChecks};
    if gpu(true).is_none() {
        return;
    }
    let off = GpuContext::new(&GpuOptions { shader_checks: ShaderChecks::Off, ..GpuOptions::default() }).unwrap();
    let off = std::sync::Arc::new(off);
    for (variant, k) in [(Variant::V1, 4), (Variant::V2, 3)] {
        let cfg = auto_alpha(variant, k, vec![64, 40], 37, 300);
        let a = train(gpu(true).unwrap(), &cfg, 300, 40);
        let b = train(WgpuBackend::new(off.clone(), WgpuOptions::default()), &cfg, 300, 40);
        assert_same_bits(&a, &b, &format!("{variant:?} K={k}, checked against unchecked shaders"));
    }
}

/// The reductions' subgroup tail (`WgpuOptions::subgroups`, `reduce.wgsl` `SG`) gives the same
/// learner state and metrics, bitwise, as the plain tree in workgroup memory: every loss, mean
/// and α gradient of both variants goes through it (a batch wider than the reduction's
/// workgroup, so each invocation also sums several rows first).
#[test]
fn subgroup_reductions_give_the_same_bits() {
    let Some(ctx) = asac_gpu::gpu::context::test_context() else { return };
    let Some(sg) = ctx.subgroup_size() else {
        println!("SKIP: this adapter has no single subgroup size; the reductions use the plain tree");
        return;
    };
    for (variant, k) in [(Variant::V1, 4), (Variant::V2, 3)] {
        let cfg = auto_alpha(variant, k, vec![48, 40], 300, 400);
        let run = |subgroups| {
            let b = WgpuBackend::for_tests(WgpuOptions { subgroups, ..WgpuOptions::default() }).unwrap();
            train(b, &cfg, 400, 30)
        };
        assert_same_bits(&run(true), &run(false), &format!("{variant:?} K={k}, subgroups of {sg} against none"));
    }
}

/// Once the snapshot ring has filled and wrapped, a gradient step — and the metrics read and the
/// action download between updates — makes no storage buffer and no bind group: every dispatch
/// finds its bind group (and pipeline) in the backend's cache and every scratch buffer is kept,
/// so a step's host cost is recording alone (on a card's driver a bind group is a descriptor-set
/// allocation and update, and a buffer an allocation, each far dearer than a dispatch). Both
/// variants, learned α, K = 3 with a snapshot every 5 steps, fused and the unfused chain.
#[test]
fn a_steady_step_makes_no_device_objects() {
    if gpu(true).is_none() {
        return;
    }
    for (variant, fuse) in [(Variant::V1, true), (Variant::V2, true), (Variant::V1, false)] {
        let cfg = auto_alpha(variant, 3, vec![32, 24], 29, 200);
        let mut l = Learner::new(gpu(fuse).unwrap(), cfg, 6, 3, 5).unwrap();
        let r = suite::random_replay(l.backend(), 200, 6, 3, 2);
        let obs = vec![0.25f32; 4 * 6];
        let round = |l: &mut Learner<WgpuBackend>| {
            l.update(&r, 20);
            let _ = (l.metrics(), l.act(&obs, false));
        };
        round(&mut l); // 20 steps: 4 pushes, the ring of K − 1 = 2 full and wrapped
        let warm = l.backend().objects_made();
        for _ in 0..3 {
            round(&mut l);
        }
        let made = l.backend().objects_made();
        assert_eq!(made, warm, "{variant:?} fuse={fuse}: (buffers, bind groups) made after the warm-up round");
        println!("{variant:?} fuse={fuse}: {} buffers and {} bind groups, all in the warm-up", warm.0, warm.1);
    }
}
