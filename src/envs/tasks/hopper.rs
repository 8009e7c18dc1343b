//! Hopper-v5 (spec §3.1): obs = [qpos[1..6], clip(qvel, ±10)],
//! reward = x_vel + 1·healthy − 1e-3·Σa², terminate when unhealthy.

use std::sync::Arc;

use mujoco_rs::prelude::*;

use crate::envs::{Outcome, Task, TaskSpec, np_sum_sq};
use crate::rng::Philox;

pub struct Hopper;

const SPEC: TaskSpec = TaskSpec {
    id: "Hopper-v5",
    xml: "hopper.xml",
    xml_sha256: "3ce93a055ffdcd83c0c701d2400768e40d2cbb9532f3c4ae33377c27f8b39f9e",
    frame_skip: 4,
    obs_dim: 11,
    act_dim: 3,
    term_names: &["reward_forward", "reward_ctrl", "reward_survive"],
};

const CTRL_COST_WEIGHT: f64 = 1e-3;
const HEALTHY_REWARD: f64 = 1.0;
const NOISE: f64 = 5e-3;

/// The strict health test: |s| < 100 over (qpos[2..], unclipped qvel), 0.7 < z, |angle| < 0.2.
pub fn is_healthy(qpos: &[f64], qvel: &[f64]) -> bool {
    let state_ok = qpos[2..].iter().chain(qvel).all(|&s| -100.0 < s && s < 100.0);
    let z_ok = 0.7 < qpos[1] && qpos[1] < f64::INFINITY;
    let angle_ok = -0.2 < qpos[2] && qpos[2] < 0.2;
    state_ok && z_ok && angle_ok
}

impl Task for Hopper {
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
        let healthy = is_healthy(data.qpos(), data.qvel());
        let forward = x_vel;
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
        obs[..5].copy_from_slice(&qpos[1..6]);
        for (o, v) in obs[5..11].iter_mut().zip(qvel) {
            *o = v.clamp(-10.0, 10.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::tasks::testutil::{Noise, check_reset, check_static, step_from};

    #[test]
    fn dims_bounds_dt_and_reset() {
        let mut env = check_static(&Hopper, (6, 6, 3), 11, (-1.0, 1.0), 0.008);
        check_reset(&mut env, 300, Noise::Uniform(NOISE), Noise::Uniform(NOISE));
    }

    #[test]
    fn health_boundaries_are_strict() {
        let q = |z: f64, a: f64| [0.0, z, a, 0.0, 0.0, 0.0];
        let v = [0.0; 6];
        assert!(is_healthy(&q(1.25, 0.0), &v));
        assert!(!is_healthy(&q(0.7, 0.0), &v));
        assert!(is_healthy(&q(0.7 + 1e-12, 0.0), &v));
        assert!(!is_healthy(&q(1.25, 0.2), &v));
        assert!(!is_healthy(&q(1.25, -0.2), &v));
        assert!(is_healthy(&q(1.25, 0.2 - 1e-12), &v));
        assert!(!is_healthy(&q(f64::NAN, 0.0), &v));
        let mut qq = q(1.25, 0.0);
        qq[3] = 100.0;
        assert!(!is_healthy(&qq, &v));
        qq[3] = -100.0 + 1e-9;
        assert!(is_healthy(&qq, &v));
        // The state test reads the unclipped qvel (qvel[0] included) but never qpos[0..2].
        let mut vv = v;
        vv[0] = -100.0;
        assert!(!is_healthy(&q(1.25, 0.0), &vv));
        let mut qq = q(1.25, 0.0);
        qq[0] = 1e6;
        assert!(is_healthy(&qq, &v));
    }

    #[test]
    fn unhealthy_state_terminates() {
        let mut env = crate::envs::tasks::testutil::env(&Hopper);
        let ok = step_from(&mut env, |_, _| {});
        assert!(!ok.outcome.terminated);
        assert_eq!(ok.outcome.terms[2], HEALTHY_REWARD);
        let fell = step_from(&mut env, |q, _| q[2] = 0.5);
        assert!(fell.outcome.terminated);
        assert_eq!(fell.outcome.terms[2], 0.0);
        let o = fell.outcome;
        assert_eq!(o.reward, (o.terms[0] + o.terms[2]) + o.terms[1]);
    }
}
