//! InvertedPendulum-v5 (spec §3.7): obs = [qpos[0], qpos[1], qvel[0], qvel[1]] (unclipped),
//! reward = 1 while not terminated, else 0 (Gymnasium's Python int, here f64); terminate when
//! an obs element is non-finite or |qpos[1]| > 0.2.

use std::sync::Arc;

use mujoco_rs::prelude::*;

use crate::envs::{Outcome, Task, TaskSpec};
use crate::rng::Philox;

pub struct InvertedPendulum;

const SPEC: TaskSpec = TaskSpec {
    id: "InvertedPendulum-v5",
    xml: "inverted_pendulum.xml",
    xml_sha256: "80910a9af85cd47072be82d6f92c5e6a115d0eecc3eb464e58542b285c89fb7f",
    frame_skip: 2,
    obs_dim: 4,
    act_dim: 1,
    term_names: &["reward_survive"],
};

const NOISE: f64 = 0.01;

/// Not terminated: every obs element finite and |obs[1]| = |qpos[1]| ≤ 0.2 (Gymnasium's
/// `terminated = not isfinite(obs).all() or |obs[1]| > 0.2`, negated).
#[allow(clippy::neg_cmp_op_on_partial_ord)] // Gymnasium's test negated, NaN included
pub fn is_healthy(obs: &[f64]) -> bool {
    obs.iter().all(|x| x.is_finite()) && !(obs[1].abs() > 0.2)
}

impl Task for InvertedPendulum {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    /// qpos = qpos0 + U[−0.01, 0.01)^2, qvel = U[−0.01, 0.01)^2.
    fn reset_noise(&self, rng: &mut Philox, qpos: &mut [f64], qvel: &mut [f64]) {
        for q in qpos.iter_mut() {
            *q += rng.uniform_range(-NOISE, NOISE);
        }
        for v in qvel.iter_mut() {
            *v += rng.uniform_range(-NOISE, NOISE);
        }
    }

    fn before(&self, _data: &MjData<Arc<MjModel>>) -> [f64; 2] {
        [0.0; 2]
    }

    fn outcome(&self, data: &MjData<Arc<MjModel>>, _before: [f64; 2], _action: &[f64], _dt: f64) -> Outcome {
        let mut obs = [0.0; 4];
        self.observe(data, &mut obs);
        let terminated = !is_healthy(&obs);
        let reward = if terminated { 0.0 } else { 1.0 };
        Outcome { reward, terminated, terms: [reward, 0.0, 0.0, 0.0] }
    }

    fn observe(&self, data: &MjData<Arc<MjModel>>, obs: &mut [f64]) {
        obs[..2].copy_from_slice(&data.qpos()[..2]);
        obs[2..4].copy_from_slice(&data.qvel()[..2]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::tasks::testutil::{Noise, check_reset, check_static, env, step_from};

    #[test]
    fn dims_bounds_dt_and_reset() {
        let mut env = check_static(&InvertedPendulum, (2, 2, 1), 4, (-3.0, 3.0), 0.04);
        check_reset(&mut env, 400, Noise::Uniform(NOISE), Noise::Uniform(NOISE));
    }

    #[test]
    fn termination_boundary() {
        assert!(is_healthy(&[0.0, 0.0, 0.0, 0.0]));
        assert!(is_healthy(&[0.0, 0.2, 0.0, 0.0]));
        assert!(is_healthy(&[0.0, -0.2, 0.0, 0.0]));
        assert!(!is_healthy(&[0.0, 0.2 + 1e-12, 0.0, 0.0]));
        assert!(!is_healthy(&[0.0, -0.2 - 1e-12, 0.0, 0.0]));
        assert!(!is_healthy(&[f64::NAN, 0.0, 0.0, 0.0]));
        assert!(!is_healthy(&[0.0, 0.0, f64::INFINITY, 0.0]));
        assert!(!is_healthy(&[0.0, f64::NAN, 0.0, 0.0]));
    }

    #[test]
    fn step_terms_and_termination() {
        let mut env = env(&InvertedPendulum);
        let ok = step_from(&mut env, |_, _| {});
        assert!(!ok.outcome.terminated);
        assert_eq!((ok.outcome.reward, ok.outcome.terms[0]), (1.0, 1.0));
        let fell = step_from(&mut env, |q, _| q[1] = 0.5);
        assert!(fell.outcome.terminated);
        assert_eq!((fell.outcome.reward, fell.outcome.terms[0]), (0.0, 0.0));
    }
}
