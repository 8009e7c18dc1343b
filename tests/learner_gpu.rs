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
use asac_gpu::backend::wgpu::{WgpuBackend, WgpuOptions};
use asac_gpu::learner::testsuite as suite;
use asac_gpu::learner::{AlphaMode, Learner, LearnerConfig, Variant};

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
    tape_backwards_side_by_side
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
        let run = |fuse: bool| {
            let mut l = Learner::new(gpu(fuse).unwrap(), cfg.clone(), 6, 3, 11).unwrap();
            let r = suite::random_replay(l.backend(), 300, 6, 3, 2);
            l.update(&r, 60);
            let d = l.backend().dispatch_count().unwrap();
            (l.state_tensors(), l.metrics(), d)
        };
        let ((a, ma, da), (b, mb, db)) = (run(true), run(false));
        println!("{variant:?} K={k}: {da} dispatches fused, {db} unfused");
        assert!(da < db, "fusion must record fewer dispatches");
        assert_eq!(ma, mb, "{variant:?} K={k}: metrics");
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.0, y.0);
            assert!(x.1 == y.1, "{variant:?} K={k}: {} differs between fused and unfused kernels", x.0);
        }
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
        let run = |b: WgpuBackend| {
            let mut l = Learner::new(b, cfg.clone(), 6, 3, 11).unwrap();
            let r = suite::random_replay(l.backend(), 300, 6, 3, 2);
            l.update(&r, 40);
            (l.state_tensors(), l.metrics())
        };
        let (a, ma) = run(gpu(true).unwrap());
        let (b, mb) = run(WgpuBackend::new(off.clone(), WgpuOptions::default()));
        assert_eq!(ma, mb, "{variant:?} K={k}: metrics");
        for (x, y) in a.iter().zip(&b) {
            assert!(x.1 == y.1, "{variant:?} K={k}: {} differs between checked and unchecked shaders", x.0);
        }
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
        let run = |subgroups: bool| {
            let b = WgpuBackend::for_tests(WgpuOptions { subgroups, ..WgpuOptions::default() }).unwrap();
            let mut l = Learner::new(b, cfg.clone(), 6, 3, 11).unwrap();
            let r = suite::random_replay(l.backend(), 400, 6, 3, 2);
            l.update(&r, 30);
            (l.state_tensors(), l.metrics())
        };
        let ((a, ma), (b, mb)) = (run(true), run(false));
        assert_eq!(ma, mb, "{variant:?} K={k}: metrics differ with subgroups of {sg}");
        for (x, y) in a.iter().zip(&b) {
            assert!(x.1 == y.1, "{variant:?} K={k}: {} differs with subgroups of {sg}", x.0);
        }
    }
}
