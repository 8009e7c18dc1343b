//! Criterion bench of the learner's gradient step on the CPU backend: gradient steps per second
//! at batch 256, hidden 256×256, obs dim 11 / act dim 3 (Hopper's), for SAC-v1 with K = 1
//! (plain SAC) and K = 10 (the paper's Averaged-SAC), plus SAC-v2 with K = 10.
//! The replay holds 10⁶ random transitions (so minibatch gathers miss the cache as in a real
//! run) and the snapshot ring is full before timing (every target averages K sets).
//! Run: `cargo bench --bench update` (reported "elem/s" = gradient steps/s).
//!
//! Two groups: `update/…` times wall clock with the backend's default two threads (the number to
//! report on an idle machine); `update-1thread-cputime/…` computes on one thread
//! (`cpu::single_threaded`) and times that thread's CPU time (Linux
//! `/proc/thread-self/schedstat`), which stays meaningful when other jobs share the cores.
//! The side-by-side with the JAX anchor on the same cores is `tools/bench_cpu_vs_anchors.py`.

use asac_gpu::backend::CpuBackend;
use asac_gpu::backend::cpu::single_threaded;
use asac_gpu::learner::{Learner, LearnerConfig, Replay, Variant};
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};

const OBS: usize = 11;
const ACT: usize = 3;

fn filled_replay(b: &CpuBackend, n: usize) -> Replay<CpuBackend> {
    let mut r = Replay::new(b, n, OBS, ACT);
    let mut rng = asac_gpu::rng::Philox::new(1, 2);
    let chunk = 10_000;
    for _ in 0..n / chunk {
        let mut v = |k: usize| (0..k).map(|_| rng.uniform_f32() * 2.0 - 1.0).collect::<Vec<f32>>();
        let (o, a, rw, o2) = (v(chunk * OBS), v(chunk * ACT), v(chunk), v(chunk * OBS));
        let term: Vec<bool> = (0..chunk).map(|i| i % 100 == 0).collect();
        r.push(b, &o, &a, &rw, &o2, &term);
    }
    r
}

/// CPU time consumed by the calling thread so far.
fn thread_cpu_time() -> Duration {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").expect("/proc/thread-self/schedstat");
    Duration::from_nanos(s.split_whitespace().next().unwrap().parse().unwrap())
}

const CASES: [(Variant, usize); 3] = [(Variant::V1, 1), (Variant::V1, 10), (Variant::V2, 10)];

fn learner(variant: Variant, k: usize, replay: &mut Option<Replay<CpuBackend>>) -> Learner<CpuBackend> {
    let cfg = LearnerConfig { variant, k, snapshot_interval: 10, ..LearnerConfig::default() };
    let mut l = Learner::new(CpuBackend::new(), cfg, OBS, ACT, 0).unwrap();
    let r = replay.get_or_insert_with(|| filled_replay(l.backend(), 1_000_000));
    l.update(r, 10 * k); // fill the snapshot ring
    assert_eq!(l.snapshots_held(), k - 1);
    l
}

fn run_group(c: &mut Criterion, group: &str, cpu_time: bool) {
    let mut g = c.benchmark_group(group);
    g.sample_size(20);
    g.throughput(Throughput::Elements(1));
    // The CPU backend's buffers are plain memory, so one replay serves every learner.
    let mut replay = None;
    for (variant, k) in CASES {
        let mut l = learner(variant, k, &mut replay);
        let r = replay.as_ref().unwrap();
        let id = BenchmarkId::new(format!("{variant:?}").to_lowercase(), format!("K={k}"));
        g.bench_function(id, |bch| {
            if cpu_time {
                bch.iter_custom(|iters| {
                    single_threaded(|| {
                        let t0 = thread_cpu_time();
                        l.update(r, iters as usize);
                        thread_cpu_time() - t0
                    })
                })
            } else {
                bch.iter(|| l.update(r, 1))
            }
        });
    }
    g.finish();
}

fn update(c: &mut Criterion) {
    run_group(c, "update/cpu/batch256-h256x256", false);
}

fn update_cputime(c: &mut Criterion) {
    run_group(c, "update-1thread-cputime/cpu/batch256-h256x256", true);
}

criterion_group!(benches, update, update_cputime);
criterion_main!(benches);
