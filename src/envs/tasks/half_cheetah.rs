//! HalfCheetah-v5 (spec §3.3): obs = [qpos[1..9], qvel[0..9]] (unclipped),
//! reward = x_vel − 0.1·Σa², never terminates.

use std::sync::Arc;

use mujoco_rs::prelude::*;

use crate::envs::{Outcome, Task, TaskSpec, np_sum_sq};
use crate::rng::Philox;

pub struct HalfCheetah;

const SPEC: TaskSpec = TaskSpec {
    id: "HalfCheetah-v5",
    xml: "half_cheetah.xml",
    xml_sha256: "11797a5d69e8ac955e89ca6fdd3a0087f1c990094fda401ac51420de1b6c5494",
    frame_skip: 5,
    obs_dim: 17,
    act_dim: 6,
    term_names: &["reward_forward", "reward_ctrl"],
};

const FORWARD_REWARD_WEIGHT: f64 = 1.0;
const CTRL_COST_WEIGHT: f64 = 0.1;
const NOISE: f64 = 0.1;

impl Task for HalfCheetah {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    /// qpos = qpos0 + U[−0.1, 0.1)^9, qvel = 0.1·N(0,1)^9.
    fn reset_noise(&self, rng: &mut Philox, qpos: &mut [f64], qvel: &mut [f64]) {
        for q in qpos.iter_mut() {
            *q += rng.uniform_range(-NOISE, NOISE);
        }
        for v in qvel.iter_mut() {
            *v += NOISE * rng.normal_f64();
        }
    }

    fn before(&self, data: &MjData<Arc<MjModel>>) -> [f64; 2] {
        [data.qpos()[0], 0.0]
    }

    fn outcome(&self, data: &MjData<Arc<MjModel>>, before: [f64; 2], action: &[f64], dt: f64) -> Outcome {
        let x_vel = (data.qpos()[0] - before[0]) / dt;
        let forward = FORWARD_REWARD_WEIGHT * x_vel;
        let ctrl_cost = CTRL_COST_WEIGHT * np_sum_sq(action);
        Outcome { reward: forward - ctrl_cost, terminated: false, terms: [forward, -ctrl_cost, 0.0, 0.0] }
    }

    fn observe(&self, data: &MjData<Arc<MjModel>>, obs: &mut [f64]) {
        obs[..8].copy_from_slice(&data.qpos()[1..9]);
        obs[8..17].copy_from_slice(&data.qvel()[..9]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::MAX_EPISODE_STEPS;
    use crate::envs::tasks::testutil::{Noise, check_reset, check_static, env};

    #[test]
    fn dims_bounds_dt_and_reset() {
        let mut env = check_static(&HalfCheetah, (9, 9, 6), 17, (-1.0, 1.0), 0.05);
        check_reset(&mut env, 300, Noise::Uniform(NOISE), Noise::Normal(NOISE));
    }

    #[test]
    fn truncates_on_the_1000th_step() {
        let mut env = env(&HalfCheetah);
        let mut obs = vec![0.0; SPEC.obs_dim];
        env.reset(&mut obs);
        let zeros = [0.0; 6];
        for step in 1..=MAX_EPISODE_STEPS {
            let info = env.step(&zeros, &mut obs);
            assert!(!info.outcome.terminated, "step {step}");
            assert!(!info.unstable, "step {step}");
            assert_eq!(info.truncated, step == MAX_EPISODE_STEPS, "step {step}");
            assert_eq!(info.outcome.terms[1], 0.0);
            assert_eq!(info.outcome.reward, info.outcome.terms[0]);
        }
        // The obs is unclipped qvel: equal to the raw state.
        assert_eq!(&obs[8..], env.data().qvel());
    }
}
