//! The env pool's contract (src/envs/pool.rs): thread-count independence, the auto-reset table,
//! bad actions, forced instabilities, episode bookkeeping.

use asac_gpu::envs::assets::Assets;
use asac_gpu::envs::pool::{EnvPool, PoolConfig};
use asac_gpu::rng::Philox;

fn pool(id: &str, n: usize, seed: u64, threads: usize) -> EnvPool {
    let mut cfg = PoolConfig::new(id, n, seed);
    cfg.threads = Some(threads);
    EnvPool::new(&cfg, &Assets::resolve(None).expect("assets: run tools/setup.sh")).unwrap()
}

/// Random actions up to 1.5× the bounds, from a fixed stream.
fn actions(rng: &mut Philox, n: usize, a: usize, bound: f32) -> Vec<f32> {
    (0..n * a).map(|_| (rng.uniform_f32() * 2.0 - 1.0) * 1.5 * bound).collect()
}

/// Everything the pool exposes after a step, as bits.
fn snapshot(p: &EnvPool) -> Vec<u64> {
    let mut v: Vec<u64> = p.obs_f64().iter().map(|x| x.to_bits()).collect();
    v.extend(p.obs().iter().map(|x| x.to_bits() as u64));
    v.extend(p.reward().iter().map(|x| x.to_bits()));
    v.extend(p.terminated().iter().map(|&x| x as u64));
    v.extend(p.truncated().iter().map(|&x| x as u64));
    for i in 0..p.num_envs() {
        if p.done(i) {
            let o = p.obs_dim();
            v.extend(p.final_obs_f64()[i * o..(i + 1) * o].iter().map(|x| x.to_bits()));
        }
    }
    v.extend(p.episode_return().iter().map(|x| x.to_bits()));
    v.extend(p.episode_length().iter().map(|&x| x as u64));
    v
}

#[test]
fn results_are_bitwise_identical_for_any_thread_count() {
    for id in ["Hopper-v5", "HalfCheetah-v5"] {
        let mut runs = Vec::new();
        for threads in [1, 4, 3] {
            let mut p = pool(id, 10, 7, threads);
            let mut rng = Philox::new(99, 0);
            let mut trace = snapshot(&p);
            for _ in 0..300 {
                let act = actions(&mut rng, p.num_envs(), p.act_dim(), 1.0);
                p.step(&act).unwrap();
                trace.extend(snapshot(&p));
            }
            runs.push(trace);
        }
        assert!(runs[0] == runs[1] && runs[0] == runs[2], "{id}: thread count changed the results");
    }
}

#[test]
fn env_i_is_seeded_from_seed_and_i() {
    let a = pool("Hopper-v5", 4, 3, 2);
    let b = pool("Hopper-v5", 6, 3, 1);
    let o = a.obs_dim();
    // The first 4 envs of the bigger pool start exactly like the smaller pool's.
    assert_eq!(a.obs_f64(), &b.obs_f64()[..4 * o]);
    // Different envs and different seeds start differently.
    assert_ne!(a.obs_f64()[..o], a.obs_f64()[o..2 * o]);
    let c = pool("Hopper-v5", 4, 4, 2);
    assert_ne!(a.obs_f64(), c.obs_f64());
}

/// The contract table, row by row: termination, truncation, both, and the continuing case.
#[test]
fn auto_reset_contract() {
    let mut p = pool("Hopper-v5", 3, 11, 2);
    let o = p.obs_dim();
    let mut rng = Philox::new(5, 5);
    let mut terminated_seen = 0;
    let mut prev_len = [0u32; 3];
    let mut prev_ret = [0.0f64; 3];
    for _ in 0..2000 {
        // Strong random actions make Hopper fall within a few dozen steps.
        let act = actions(&mut rng, 3, p.act_dim(), 1.0);
        // What a fresh reset of env i would give: replay its RNG on a twin env.
        let rngs: Vec<_> = (0..3).map(|i| p.env(i).rng().clone()).collect();
        p.step(&act).unwrap();
        for i in 0..3 {
            let done = p.done(i);
            assert!(!p.unstable()[i]);
            if done {
                // obs is the first obs of a new episode: equal to resetting with the RNG state
                // the env had before this step.
                let mut probe = pool("Hopper-v5", 1, 0, 1);
                probe.env_mut(0).set_rng(rngs[i].clone());
                let mut first = vec![0.0; o];
                probe.env_mut(0).reset(&mut first);
                assert_eq!(&p.obs_f64()[i * o..(i + 1) * o], &first[..], "env {i}: obs after reset");
                assert_ne!(&p.final_obs_f64()[i * o..(i + 1) * o], &first[..]);
                let f = p.finished().iter().find(|f| f.env == i).expect("finished episode reported");
                assert_eq!(f.len, prev_len[i] + 1);
                assert_eq!(f.ret, prev_ret[i] + p.reward()[i]);
                assert_eq!(f.terminated, p.terminated()[i]);
                assert_eq!(p.episode_length()[i], 0);
                assert_eq!(p.episode_return()[i], 0.0);
                if p.terminated()[i] {
                    terminated_seen += 1;
                    // The final obs of a terminated Hopper is unhealthy: height or angle.
                    let fo = &p.final_obs_f64()[i * o..(i + 1) * o];
                    assert!(!(fo[0] > 0.7 && fo[1].abs() < 0.2) || fo[1..5].iter().any(|x| x.abs() >= 100.0));
                }
            } else {
                assert_eq!(p.episode_length()[i], prev_len[i] + 1);
                assert!(p.finished().iter().all(|f| f.env != i));
            }
            prev_len[i] = p.episode_length()[i];
            prev_ret[i] = p.episode_return()[i];
        }
    }
    assert!(terminated_seen > 10, "Hopper should fall often under random actions ({terminated_seen})");
}

#[test]
fn truncation_on_the_1000th_step() {
    // HalfCheetah never terminates: every episode is exactly 1000 steps.
    let mut p = pool("HalfCheetah-v5", 2, 1, 2);
    let act = vec![0.1f32; 2 * p.act_dim()];
    for t in 1..=2000u32 {
        p.step(&act).unwrap();
        let want = t % 1000 == 0;
        assert_eq!(p.truncated(), &[want, want], "step {t}");
        assert_eq!(p.terminated(), &[false, false]);
        if want {
            assert_eq!(p.finished().len(), 2);
            assert!(p.finished().iter().all(|f| f.len == 1000 && !f.terminated));
        }
    }
}

#[test]
fn bad_actions_are_errors_and_change_nothing() {
    let mut p = pool("Hopper-v5", 2, 0, 1);
    let before = snapshot(&p);
    let e = p.step(&[0.0; 5]).unwrap_err().to_string();
    assert!(e.contains("expected num_envs × act_dim = 2 × 3 = 6"), "{e}");
    let mut act = vec![0.0f32; 6];
    act[4] = f32::NAN;
    let e = p.step(&act).unwrap_err().to_string();
    assert!(e.contains("env 1 (dim 1) is not finite"), "{e}");
    act[4] = f32::INFINITY;
    assert!(p.step(&act).is_err());
    assert_eq!(snapshot(&p), before);
    act[4] = 0.0;
    p.step(&act).unwrap();
}

#[test]
fn instability_resets_the_env_counts_and_goes_on() {
    let mut p = pool("Hopper-v5", 3, 2, 2);
    let o = p.obs_dim();
    // Blow up env 1: a velocity beyond MuJoCo's mjMAXVAL (1e10) makes mj_step warn and reset.
    let env = p.env_mut(1);
    let qpos = env.data().qpos().to_vec();
    let mut qvel = env.data().qvel().to_vec();
    qvel[2] = 1e12;
    let mut obs = vec![0.0; o];
    env.set_state(&qpos, &qvel, &mut obs);
    let act = vec![0.0f32; 3 * p.act_dim()];
    p.step(&act).unwrap();
    assert_eq!(p.unstable(), &[false, true, false]);
    assert!(p.truncated()[1] && !p.terminated()[1]);
    assert_eq!(p.instabilities(), 1);
    assert_eq!(p.episode_length()[1], 0);
    assert!(p.obs_f64()[o..2 * o].iter().all(|x| x.is_finite() && x.abs() < 1.3)); // a fresh reset state
    for _ in 0..20 {
        p.step(&act).unwrap();
    }
    assert_eq!(p.instabilities(), 1);
    assert!(p.obs().iter().all(|x| x.is_finite()));
}

#[test]
fn bad_configs_are_clear_errors() {
    let assets = Assets::resolve(None).unwrap();
    let e = EnvPool::new(&PoolConfig::new("Hopper-v9", 2, 0), &assets).err().unwrap().to_string();
    assert!(e.contains("unknown env id 'Hopper-v9'") && e.contains("Hopper-v5"), "{e}");
    let e = EnvPool::new(&PoolConfig::new("Hopper-v5", 0, 0), &assets).err().unwrap().to_string();
    assert!(e.contains("--num-envs"), "{e}");
}

/// A pool saved mid-episode and restored into a fresh pool continues bitwise, Ant included
/// (its forward reward reads stale kinematics that no MuJoCo state holds).
#[test]
fn save_and_restore_continue_bitwise() {
    for id in ["Ant-v5", "Hopper-v5", "Humanoid-v5"] {
        let mut a = pool(id, 3, 4, 2);
        let mut rng = Philox::new(1, 1);
        let acts: Vec<Vec<f32>> = (0..80).map(|_| actions(&mut rng, 3, a.act_dim(), 0.5)).collect();
        for act in &acts[..40] {
            a.step(act).unwrap();
        }
        let saved = a.save();
        let mut b = pool(id, 3, 99, 1);
        b.restore(&saved).unwrap();
        assert_eq!(snapshot(&a)[..3 * a.obs_dim()], snapshot(&b)[..3 * a.obs_dim()]);
        for act in &acts[40..] {
            a.step(act).unwrap();
            b.step(act).unwrap();
            assert_eq!(snapshot(&a), snapshot(&b), "{id}: restored pool diverged");
        }
        let e = pool("Hopper-v5", 2, 0, 1).restore(&saved).unwrap_err().to_string();
        assert!(e.contains("does not match"), "{e}");
    }
}
