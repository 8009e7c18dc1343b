//! Humanoid-v5 (spec §3.5): obs = [qpos[2..24], qvel[0..23], cinert[1..14] (13×10),
//! cvel[1..14] (13×6), qfrc_actuator[6..23], cfrc_ext[1..14] (13×6)], nothing clipped, every
//! block after qvel stale (§1.3); reward = (1.25·x_vel + 5·healthy) − (0.1·Σctrl² +
//! min(5e-7·Σcfrc_ext², 10)), x_vel from the stale `xipos`-based centre of mass; terminate when
//! unhealthy (1.0 < z < 2.0).

use std::sync::Arc;

use mujoco_rs::prelude::*;

use crate::envs::{Outcome, Task, TaskSpec, np_sum, np_sum_sq};
use crate::rng::Philox;

pub struct Humanoid;

const SPEC: TaskSpec = TaskSpec {
    id: "Humanoid-v5",
    xml: "humanoid.xml",
    xml_sha256: "85816f372c826d2094b4a598918233bd9c5843b2439119eece2733bdc2e0d073",
    frame_skip: 5,
    obs_dim: 348,
    act_dim: 17,
    term_names: &["reward_forward", "reward_ctrl", "reward_contact", "reward_survive"],
};

const FORWARD_REWARD_WEIGHT: f64 = 1.25;
const CTRL_COST_WEIGHT: f64 = 0.1;
const CONTACT_COST_WEIGHT: f64 = 5e-7;
const CONTACT_COST_MAX: f64 = 10.0;
const HEALTHY_REWARD: f64 = 5.0;
const NOISE: f64 = 1e-2;

/// The strict health test: 1.0 < qpos[2] < 2.0.
pub fn is_healthy(qpos: &[f64]) -> bool {
    let z = qpos[2];
    1.0 < z && z < 2.0
}

/// Gymnasium's `mass_center` (x, y): `Σ_b m_b·xipos_b / Σ_b m_b` over all bodies, from the
/// (stale) `xipos`. NumPy order: the numerator left to right over bodies, the total mass
/// pairwise ([`np_sum`]).
pub fn mass_center(data: &MjData<Arc<MjModel>>) -> [f64; 2] {
    let mass = data.model().body_mass();
    let xipos = data.xipos();
    let mut num = [0.0f64; 2];
    for (m, p) in mass.iter().zip(xipos) {
        num[0] += m * p[0];
        num[1] += m * p[1];
    }
    let total = np_sum(mass.iter().copied());
    [num[0] / total, num[1] / total]
}

impl Task for Humanoid {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    /// qpos = qpos0 + U[−0.01, 0.01)^24 (quaternion left unnormalised), qvel = U[−0.01, 0.01)^23.
    fn reset_noise(&self, rng: &mut Philox, qpos: &mut [f64], qvel: &mut [f64]) {
        for q in qpos.iter_mut() {
            *q += rng.uniform_range(-NOISE, NOISE);
        }
        for v in qvel.iter_mut() {
            *v += rng.uniform_range(-NOISE, NOISE);
        }
    }

    /// The stale centre of mass (x, y).
    fn before(&self, data: &MjData<Arc<MjModel>>) -> [f64; 2] {
        mass_center(data)
    }

    fn outcome(&self, data: &MjData<Arc<MjModel>>, before: [f64; 2], _action: &[f64], dt: f64) -> Outcome {
        let x_vel = (mass_center(data)[0] - before[0]) / dt;
        let healthy = is_healthy(data.qpos());
        let forward = FORWARD_REWARD_WEIGHT * x_vel;
        let survive = if healthy { HEALTHY_REWARD } else { 0.0 };
        // data.ctrl = the raw action widened to f64 (never clamped).
        let ctrl_cost = CTRL_COST_WEIGHT * np_sum_sq(data.ctrl());
        let contact_cost = (CONTACT_COST_WEIGHT * np_sum_sq(data.cfrc_ext().as_flattened()))
            .clamp(f64::NEG_INFINITY, CONTACT_COST_MAX);
        Outcome {
            reward: (forward + survive) - (ctrl_cost + contact_cost),
            terminated: !healthy,
            terms: [forward, -ctrl_cost, -contact_cost, survive],
        }
    }

    fn observe(&self, data: &MjData<Arc<MjModel>>, obs: &mut [f64]) {
        obs[..22].copy_from_slice(&data.qpos()[2..24]);
        obs[22..45].copy_from_slice(&data.qvel()[..23]);
        obs[45..175].copy_from_slice(data.cinert()[1..14].as_flattened());
        obs[175..253].copy_from_slice(data.cvel()[1..14].as_flattened());
        obs[253..270].copy_from_slice(&data.qfrc_actuator()[6..23]);
        obs[270..348].copy_from_slice(data.cfrc_ext()[1..14].as_flattened());
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::tasks::testutil::{Noise, check_reset, check_static, env, step_from};

    #[test]
    fn dims_bounds_dt_and_reset() {
        let mut env = check_static(&Humanoid, (24, 23, 17), 348, (-0.4, 0.4), 0.015);
        assert_eq!(env.data().model().ffi().nbody, 14);
        check_reset(&mut env, 100, Noise::Uniform(NOISE), Noise::Uniform(NOISE));
        // Reset obs: no contact forces, no actuator forces (ctrl = 0).
        let mut obs = vec![0.0; SPEC.obs_dim];
        env.reset(&mut obs);
        assert!(obs[253..270].iter().all(|&x| x == 0.0));
        assert!(obs[270..].iter().all(|&x| x == 0.0));
        assert_eq!(&obs[22..45], env.data().qvel());
    }

    #[test]
    fn health_boundaries_are_strict() {
        let q = |z: f64| {
            let mut q = [0.0; 24];
            q[2] = z;
            q
        };
        assert!(is_healthy(&q(1.4)));
        assert!(!is_healthy(&q(1.0)));
        assert!(!is_healthy(&q(2.0)));
        assert!(is_healthy(&q(1.0 + 1e-12)));
        assert!(is_healthy(&q(2.0 - 1e-12)));
        assert!(!is_healthy(&q(f64::NAN)));
    }

    #[test]
    fn step_terms_com_and_termination() {
        let mut env = env(&Humanoid);
        let mut obs = vec![0.0; SPEC.obs_dim];
        env.reset(&mut obs);
        // The centre of mass matches MuJoCo's subtree_com of the world body after mj_forward.
        let com = mass_center(env.data());
        let sc = env.data().subtree_com()[0];
        assert!((com[0] - sc[0]).abs() < 1e-12 && (com[1] - sc[1]).abs() < 1e-12);
        // ctrl cost from data.ctrl: the raw (out-of-range) action, unclamped.
        let a = [0.8; 17];
        let info = env.step(&a, &mut obs);
        let o = info.outcome;
        assert!(!o.terminated);
        assert_eq!(o.terms[3], HEALTHY_REWARD);
        assert_eq!(o.terms[1], -(CTRL_COST_WEIGHT * np_sum_sq(&a)));
        assert_eq!(o.reward, (o.terms[0] + o.terms[3]) - (-o.terms[1] + -o.terms[2]));
        assert!(-o.terms[2] <= CONTACT_COST_MAX);
        let fell = step_from(&mut env, |q, _| q[2] = 3.0);
        assert!(fell.outcome.terminated);
        assert_eq!(fell.outcome.terms[3], 0.0);
        assert!(obs[270..].iter().all(|x| x.is_finite()));
    }
}
