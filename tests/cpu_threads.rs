//! The CPU backend computes with two threads where it can (the partner thread, see
//! `src/backend/partner.rs`); its results must be bitwise those of one thread.

use asac_gpu::backend::CpuBackend;
use asac_gpu::backend::cpu::{cpu_threads, single_threaded, split_count};
use asac_gpu::learner::testsuite::random_replay;
use asac_gpu::learner::{Learner, LearnerConfig, Variant};

fn run(variant: Variant) -> Vec<(String, Vec<f32>)> {
    // Large enough that the products, Adam and the epilogues all split.
    let cfg = LearnerConfig { variant, k: 3, snapshot_interval: 4, batch_size: 256, ..LearnerConfig::default() };
    let mut l = Learner::new(CpuBackend::new(), cfg, 11, 3, 5).unwrap();
    let r = random_replay(l.backend(), 2000, 11, 3, 6);
    l.update(&r, 12);
    l.state_tensors().into_iter().map(|t| (t.0, t.1)).collect()
}

#[test]
fn two_threads_give_the_bits_of_one() {
    if cpu_threads() < 2 {
        eprintln!("SKIP: one core (or ASAC_CPU_THREADS=1): nothing to compare");
        return;
    }
    for variant in [Variant::V1, Variant::V2] {
        let s0 = split_count();
        let two = run(variant);
        let s1 = split_count();
        let one = single_threaded(|| run(variant));
        let s2 = split_count();
        assert!(s1 > s0, "the two-thread run split no work");
        assert_eq!(s2, s1, "the single-threaded run split work");
        assert_eq!(two.len(), one.len());
        for ((name, x), (_, y)) in two.iter().zip(&one) {
            let same = x.len() == y.len() && x.iter().zip(y).all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(same, "{variant:?}: tensor {name} differs between two threads and one");
        }
    }
}
