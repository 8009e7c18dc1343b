//! One file per Gymnasium-v5 task; each implements [`super::Task`]. The behavioural spec is
//! `../shared/reference/gymnasium-mujoco.md` §3 (cited per task).

pub mod ant;
pub mod half_cheetah;
pub mod hopper;
pub mod humanoid;
pub mod inverted_double_pendulum;
pub mod inverted_pendulum;
pub mod walker2d;

/// Helpers shared by the per-task unit tests (real models from `.deps/assets`).
#[cfg(test)]
pub(crate) mod testutil {
    use crate::envs::assets::Assets;
    use crate::envs::{Env, StepInfo, Task, load_model};
    use crate::rng::Philox;

    /// A fresh env of `task` on its real (sha256-checked) model.
    pub fn env(task: &'static dyn Task) -> Env {
        let assets = Assets::resolve(None).expect("assets (run tools/setup.sh)");
        let model = load_model(task, &assets).expect("model");
        Env::new(task, model, Philox::new(0, 0))
    }

    /// Static facts against the model and the spec table (§2): nq/nv/nu, obs and act dims
    /// (every obs entry written by a reset), the ctrl range and dt. Returns the env.
    pub fn check_static(
        task: &'static dyn Task,
        (nq, nv, nu): (usize, usize, usize),
        obs_dim: usize,
        (lo, hi): (f64, f64),
        dt: f64,
    ) -> Env {
        let mut env = env(task);
        let m = env.data().model().ffi();
        assert_eq!((m.nq as usize, m.nv as usize, m.nu as usize), (nq, nv, nu), "nq/nv/nu");
        let spec = env.spec();
        assert_eq!(spec.act_dim, nu, "act_dim");
        assert_eq!(spec.obs_dim, obs_dim, "obs_dim");
        assert!(spec.term_names.len() <= crate::envs::MAX_TERMS);
        let (clo, chi) = env.ctrl_range();
        assert_eq!(clo, vec![lo; nu].as_slice(), "ctrl lo");
        assert_eq!(chi, vec![hi; nu].as_slice(), "ctrl hi");
        assert_eq!(env.dt(), dt, "dt");
        // Every entry is written (a NaN sentinel survives otherwise); a longer layout panics.
        let mut obs = vec![f64::NAN; obs_dim];
        env.reset(&mut obs);
        assert!(obs.iter().all(|x| x.is_finite()), "reset obs not fully written: {obs:?}");
        obs.fill(f64::NAN);
        let info = env.step(&vec![0.0; nu], &mut obs);
        assert!(obs.iter().all(|x| x.is_finite()), "step obs not fully written: {obs:?}");
        assert!(!info.truncated && !info.unstable);
        env
    }

    /// A reset-noise distribution (§3): `U[-s, s)` or `s·N(0, 1)`.
    #[derive(Clone, Copy, Debug)]
    pub enum Noise {
        Uniform(f64),
        Normal(f64),
    }

    fn check_noise(what: &str, d: &[f64], noise: Noise) {
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        let var = d.iter().map(|x| x * x).sum::<f64>() / n - mean * mean;
        match noise {
            Noise::Uniform(s) => {
                let max = d.iter().fold(0.0f64, |a, x| a.max(x.abs()));
                assert!(max <= s * (1.0 + 1e-9), "{what}: |noise| {max} > {s}");
                assert!(max > 0.95 * s, "{what}: noise never near the bound ({max} vs {s})");
                let want = s * s / 3.0;
                assert!((var / want - 1.0).abs() < 0.15, "{what}: var {var}, want {want}");
                assert!(mean.abs() < 4.0 * (want / n).sqrt(), "{what}: mean {mean}");
            }
            Noise::Normal(s) => {
                let std = var.sqrt();
                assert!((std / s - 1.0).abs() < 0.1, "{what}: std {std}, want {s}");
                assert!(mean.abs() < 4.0 * s / n.sqrt(), "{what}: mean {mean}");
            }
        }
    }

    /// Reset `n` times (RNG stream `i` for the i-th reset) and check qpos − qpos0 and qvel
    /// against the two distributions.
    pub fn check_reset(env: &mut Env, n: usize, qpos_noise: Noise, qvel_noise: Noise) {
        let qpos0 = env.data().model().qpos0().to_vec();
        let mut obs = vec![0.0; env.spec().obs_dim];
        let (mut dq, mut dv) = (Vec::new(), Vec::new());
        for i in 0..n {
            env.set_rng(Philox::new(0, i as u64));
            env.reset(&mut obs);
            dq.extend(env.data().qpos().iter().zip(&qpos0).map(|(q, q0)| q - q0));
            dv.extend_from_slice(env.data().qvel());
        }
        check_noise("qpos", &dq, qpos_noise);
        check_noise("qvel", &dv, qvel_noise);
    }

    /// Reset, edit the state, `set_state` it, then one zero-action step.
    pub fn step_from(env: &mut Env, edit: impl FnOnce(&mut [f64], &mut [f64])) -> StepInfo {
        let mut obs = vec![0.0; env.spec().obs_dim];
        env.reset(&mut obs);
        let mut qpos = env.data().qpos().to_vec();
        let mut qvel = env.data().qvel().to_vec();
        edit(&mut qpos, &mut qvel);
        env.set_state(&qpos, &qvel, &mut obs);
        env.step(&vec![0.0; env.spec().act_dim], &mut obs)
    }
}
