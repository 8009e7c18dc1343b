//! Criterion bench of the env pool: one lockstep step of N Hopper-v5 envs (N = 64, 256, 1024)
//! on the machine's cores, with the raw `mj_step × frame_skip` bound measured beside it.
//! Run: `cargo bench --bench env_pool`.

use asac_gpu::bench::random_action_sets;
use asac_gpu::envs::assets::Assets;
use asac_gpu::envs::pool::{EnvPool, PoolConfig, RawPhysics};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};

fn pool_step(c: &mut Criterion) {
    let assets = Assets::resolve(None).expect("assets: run tools/setup.sh");
    let mut g = c.benchmark_group("env_pool/Hopper-v5");
    g.sample_size(20);
    for n in [64usize, 256, 1024] {
        let mut pool = EnvPool::new(&PoolConfig::new("Hopper-v5", n, 0), &assets).unwrap();
        let acts = random_action_sets(&pool, 16, 0);
        g.throughput(Throughput::Elements(n as u64));
        let mut k = 0;
        g.bench_with_input(BenchmarkId::new("pool_step", n), &n, |b, _| {
            b.iter(|| {
                pool.step(&acts[k % acts.len()]).unwrap();
                k += 1;
            })
        });
        // Raw bound restored every 30 steps (about a random-action Hopper episode).
        let mut raw = RawPhysics::new(&pool, Some(30));
        g.bench_with_input(BenchmarkId::new("raw_mj_step", n), &n, |b, _| {
            b.iter(|| {
                raw.step(&pool, &acts[k % acts.len()]).unwrap();
                k += 1;
            })
        });
    }
    g.finish();
}

criterion_group!(benches, pool_step);
criterion_main!(benches);
