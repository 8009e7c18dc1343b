//! Walker2d-v5 (spec §3.2): obs = [qpos[1..9], clip(qvel, ±10)],
//! reward = (x_vel + 1·healthy) − 1e-3·Σa², terminate when unhealthy.

use std::sync::Arc;

use mujoco_rs::prelude::*;

use crate::envs::{Outcome, Task, TaskSpec, np_sum_sq};
use crate::rng::Philox;

pub struct Walker2d;

const SPEC: TaskSpec = TaskSpec {
    id: "Walker2d-v5",
    xml: "walker2d_v5.xml",
    xml_sha256: "6bed53a6cc3ca73c4fe8ac3486d3b4228927264a6454f4ef16d3eed3c58bc09d",
    frame_skip: 4,
    obs_dim: 17,
    act_dim: 6,
    term_names: &["reward_forward", "reward_ctrl", "reward_survive"],
};

const FORWARD_REWARD_WEIGHT: f64 = 1.0;
const CTRL_COST_WEIGHT: f64 = 1e-3;
const HEALTHY_REWARD: f64 = 1.0;
const NOISE: f64 = 5e-3;

/// The strict health test: 0.8 < z = qpos[1] < 2.0 and −1 < angle = qpos[2] < 1 (nothing else;
/// NaN fails both comparisons).
pub fn is_healthy(qpos: &[f64]) -> bool {
    let (z, angle) = (qpos[1], qpos[2]);
    let z_ok = 0.8 < z && z < 2.0;
    let angle_ok = -1.0 < angle && angle < 1.0;
    z_ok && angle_ok
}

impl Task for Walker2d {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn reset_noise(&self, rng: &mut Philox, qpos: &mut [f64], qvel: &mut [f64]) {
        for q in qpos.iter_mut() {
            *q += rng.uniform_range(-NOISE, NOISE);
        }
        for v in qvel.iter_mut() {
            *v += rng.uniform_range(-NOISE, NOISE);
        }
    }

    fn before(&self, data: &MjData<Arc<MjModel>>) -> [f64; 2] {
        [data.qpos()[0], 0.0]
    }

    fn outcome(&self, data: &MjData<Arc<MjModel>>, before: [f64; 2], action: &[f64], dt: f64) -> Outcome {
        let x_vel = (data.qpos()[0] - before[0]) / dt;
        let healthy = is_healthy(data.qpos());
        let forward = FORWARD_REWARD_WEIGHT * x_vel;
        let ctrl_cost = CTRL_COST_WEIGHT * np_sum_sq(action);
        let survive = if healthy { HEALTHY_REWARD } else { 0.0 };
        Outcome {
            reward: (forward + survive) - ctrl_cost,
            terminated: !healthy,
            terms: [forward, -ctrl_cost, survive, 0.0],
        }
    }

    fn observe(&self, data: &MjData<Arc<MjModel>>, obs: &mut [f64]) {
        let (qpos, qvel) = (data.qpos(), data.qvel());
        obs[..8].copy_from_slice(&qpos[1..9]);
        for (o, v) in obs[8..17].iter_mut().zip(qvel) {
            *o = v.clamp(-10.0, 10.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::tasks::testutil::{Noise, check_reset, check_static, env, step_from};

    #[test]
    fn dims_bounds_dt_and_reset() {
        let mut env = check_static(&Walker2d, (9, 9, 6), 17, (-1.0, 1.0), 0.008);
        check_reset(&mut env, 300, Noise::Uniform(NOISE), Noise::Uniform(NOISE));
    }

    #[test]
    fn health_boundaries_are_strict() {
        let q = |z: f64, a: f64| [0.0, z, a, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert!(is_healthy(&q(1.25, 0.0)));
        assert!(!is_healthy(&q(0.8, 0.0)));
        assert!(!is_healthy(&q(2.0, 0.0)));
        assert!(is_healthy(&q(0.8 + 1e-12, 0.0)));
        assert!(is_healthy(&q(2.0 - 1e-12, 0.0)));
        assert!(!is_healthy(&q(1.25, 1.0)));
        assert!(!is_healthy(&q(1.25, -1.0)));
        assert!(is_healthy(&q(1.25, -1.0 + 1e-12)));
        assert!(!is_healthy(&q(f64::NAN, 0.0)));
        // No state-range test: huge joint angles are fine.
        let mut qq = q(1.25, 0.0);
        qq[5] = 1e3;
        assert!(is_healthy(&qq));
    }

    #[test]
    fn unhealthy_state_terminates() {
        let mut env = env(&Walker2d);
        let ok = step_from(&mut env, |_, _| {});
        assert!(!ok.outcome.terminated);
        assert_eq!(ok.outcome.terms[2], HEALTHY_REWARD);
        let fell = step_from(&mut env, |q, _| q[1] = 2.5);
        assert!(fell.outcome.terminated);
        assert_eq!(fell.outcome.terms[2], 0.0);
        let o = fell.outcome;
        assert_eq!(o.reward, (o.terms[0] + o.terms[2]) + o.terms[1]);
    }
}
