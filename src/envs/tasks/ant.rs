//! Ant-v5 (spec §3.4): obs = [qpos[2..15], qvel[0..14], clip(cfrc_ext[1..14], ±1) body-major],
//! reward = (x_vel + 1·healthy) − (0.5·Σa² + 5e-4·Σclip(cfrc_ext, ±1)²), where x_vel comes from
//! the torso's stale `xpos[1]` (§1.3); terminate when unhealthy (inclusive 0.2 ≤ z ≤ 1.0).

use std::sync::Arc;

use mujoco_rs::prelude::*;

use crate::envs::{Outcome, Task, TaskSpec, np_sum_sq};
use crate::rng::Philox;

pub struct Ant;

const SPEC: TaskSpec = TaskSpec {
    id: "Ant-v5",
    xml: "ant.xml",
    xml_sha256: "cd5f83ef0ea35b0969e65d360c5bacd5b74ccaef6b27e4433b5168c605e3e2be",
    frame_skip: 5,
    obs_dim: 105,
    act_dim: 8,
    term_names: &["reward_forward", "reward_ctrl", "reward_contact", "reward_survive"],
};

const FORWARD_REWARD_WEIGHT: f64 = 1.0;
const CTRL_COST_WEIGHT: f64 = 0.5;
const CONTACT_COST_WEIGHT: f64 = 5e-4;
const HEALTHY_REWARD: f64 = 1.0;
/// `main_body`: the torso.
const MAIN_BODY: usize = 1;
const CONTACT_FORCE_RANGE: (f64, f64) = (-1.0, 1.0);
const NOISE: f64 = 0.1;
/// nbody × 6 entries of `cfrc_ext`.
const NBODY: usize = 14;

/// The inclusive health test: every element of (qpos, qvel) finite and 0.2 ≤ qpos[2] ≤ 1.0.
pub fn is_healthy(qpos: &[f64], qvel: &[f64]) -> bool {
    let finite = qpos.iter().chain(qvel).all(|s| s.is_finite());
    let z = qpos[2];
    finite && (0.2..=1.0).contains(&z)
}

/// `clip(cfrc_ext, −1, 1)` of all 14 bodies, flattened body-major (world row first).
fn clipped_contact_forces(data: &MjData<Arc<MjModel>>) -> [f64; NBODY * 6] {
    let raw = data.cfrc_ext().as_flattened();
    let mut c = [0.0; NBODY * 6];
    for (o, x) in c.iter_mut().zip(raw) {
        *o = x.clamp(CONTACT_FORCE_RANGE.0, CONTACT_FORCE_RANGE.1);
    }
    c
}

impl Task for Ant {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    /// qpos = qpos0 + U[−0.1, 0.1)^15 (quaternion left unnormalised), qvel = 0.1·N(0,1)^14.
    fn reset_noise(&self, rng: &mut Philox, qpos: &mut [f64], qvel: &mut [f64]) {
        for q in qpos.iter_mut() {
            *q += rng.uniform_range(-NOISE, NOISE);
        }
        for v in qvel.iter_mut() {
            *v += NOISE * rng.normal_f64();
        }
    }

    /// The torso's stale `xpos[1]` (x, y).
    fn before(&self, data: &MjData<Arc<MjModel>>) -> [f64; 2] {
        let p = data.xpos()[MAIN_BODY];
        [p[0], p[1]]
    }

    fn outcome(&self, data: &MjData<Arc<MjModel>>, before: [f64; 2], action: &[f64], dt: f64) -> Outcome {
        let x_vel = (data.xpos()[MAIN_BODY][0] - before[0]) / dt;
        let healthy = is_healthy(data.qpos(), data.qvel());
        let forward = x_vel * FORWARD_REWARD_WEIGHT;
        let survive = if healthy { HEALTHY_REWARD } else { 0.0 };
        let ctrl_cost = CTRL_COST_WEIGHT * np_sum_sq(action);
        let contact_cost = CONTACT_COST_WEIGHT * np_sum_sq(&clipped_contact_forces(data));
        Outcome {
            reward: (forward + survive) - (ctrl_cost + contact_cost),
            terminated: !healthy,
            terms: [forward, -ctrl_cost, -contact_cost, survive],
        }
    }

    fn observe(&self, data: &MjData<Arc<MjModel>>, obs: &mut [f64]) {
        obs[..13].copy_from_slice(&data.qpos()[2..15]);
        obs[13..27].copy_from_slice(&data.qvel()[..14]);
        obs[27..105].copy_from_slice(&clipped_contact_forces(data)[6..]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::tasks::testutil::{Noise, check_reset, check_static, env, step_from};

    #[test]
    fn dims_bounds_dt_and_reset() {
        let mut env = check_static(&Ant, (15, 14, 8), 105, (-1.0, 1.0), 0.05);
        let m = env.data().model().ffi();
        assert_eq!(m.nbody as usize, NBODY);
        check_reset(&mut env, 200, Noise::Uniform(NOISE), Noise::Normal(NOISE));
        // The perturbed quaternion is not renormalised, and the reset obs has no contact forces.
        let mut obs = vec![0.0; SPEC.obs_dim];
        env.reset(&mut obs);
        let q = &env.data().qpos()[3..7];
        assert!((q.iter().map(|x| x * x).sum::<f64>() - 1.0).abs() > 1e-6);
        assert_eq!(&obs[1..5], q);
        assert!(obs[27..].iter().all(|&x| x == 0.0));
    }

    #[test]
    fn health_boundaries_are_inclusive() {
        let q = |z: f64| {
            let mut q = [0.0; 15];
            q[2] = z;
            q[3] = 1.0;
            q
        };
        let v = [0.0; 14];
        assert!(is_healthy(&q(0.75), &v));
        assert!(is_healthy(&q(0.2), &v));
        assert!(is_healthy(&q(1.0), &v));
        assert!(!is_healthy(&q(0.2 - 1e-12), &v));
        assert!(!is_healthy(&q(1.0 + 1e-12), &v));
        assert!(!is_healthy(&q(f64::NAN), &v));
        let mut qq = q(0.75);
        qq[0] = f64::INFINITY;
        assert!(!is_healthy(&qq, &v));
        let mut vv = v;
        vv[13] = f64::NAN;
        assert!(!is_healthy(&q(0.75), &vv));
        vv[13] = 1e6; // no range test on finite values
        assert!(is_healthy(&q(0.75), &vv));
    }

    #[test]
    fn step_terms_and_termination() {
        let mut env = env(&Ant);
        let ok = step_from(&mut env, |_, _| {});
        let o = ok.outcome;
        assert!(!o.terminated);
        assert_eq!(o.terms[3], HEALTHY_REWARD);
        assert_eq!(o.reward, (o.terms[0] + o.terms[3]) - (-o.terms[1] + -o.terms[2]));
        // Contacts after landing: the clipped block of the obs is populated and within ±1.
        let mut obs = vec![0.0; SPEC.obs_dim];
        for _ in 0..5 {
            env.step(&[0.0; 8], &mut obs);
        }
        assert!(obs[27..].iter().any(|&x| x != 0.0));
        assert!(obs[27..].iter().all(|&x| (-1.0..=1.0).contains(&x)));
        // A torso above z = 1 is unhealthy (a jump terminates).
        let high = step_from(&mut env, |q, _| q[2] = 3.0);
        assert!(high.outcome.terminated);
        assert_eq!(high.outcome.terms[3], 0.0);
        // The reference position is the torso's xpos, as left by the last evaluation.
        assert_eq!(Ant.before(env.data()), [env.data().xpos()[1][0], env.data().xpos()[1][1]]);
    }
}
