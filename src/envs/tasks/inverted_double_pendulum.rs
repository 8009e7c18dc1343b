//! InvertedDoublePendulum-v5 (spec §3.6): obs = [qpos[0], sin(qpos[1..3]), cos(qpos[1..3]),
//! clip(qvel, ±10), clip(qfrc_constraint[0], ±10)], reward = 10·[not terminated]
//! − (0.01·x_t² + (z_t − 2)²) − (1e-3·qvel[1]² + 5e-3·qvel[2]²) with (x_t, ·, z_t) the stale
//! tip `site_xpos[0]` (§1.3); terminate when z_t ≤ 1.

use std::sync::Arc;

use mujoco_rs::prelude::*;

use crate::envs::{Outcome, Task, TaskSpec};
use crate::rng::Philox;

pub struct InvertedDoublePendulum;

const SPEC: TaskSpec = TaskSpec {
    id: "InvertedDoublePendulum-v5",
    xml: "inverted_double_pendulum.xml",
    xml_sha256: "2b4eadf03bd79a8772abd4c1a626b5755747f841801a694ea9528cc49211ba46",
    frame_skip: 5,
    obs_dim: 9,
    act_dim: 1,
    term_names: &["reward_survive", "distance_penalty", "velocity_penalty"],
};

const HEALTHY_REWARD: f64 = 10.0;
const NOISE: f64 = 0.1;
/// The site `tip` at the free end of pole 2.
const TIP_SITE: usize = 0;

/// Not terminated: Gymnasium's `terminated = tip_z <= 1` negated (so a NaN height counts as
/// healthy, as in Gymnasium).
#[allow(clippy::neg_cmp_op_on_partial_ord)] // the negation is the point: NaN stays healthy
pub fn is_healthy(tip_z: f64) -> bool {
    !(tip_z <= 1.0)
}

/// `x**2` of a NumPy float64 scalar, as Gymnasium writes the penalties: NumPy calls libm's
/// `pow(x, 2.0)`, which is not always the correctly rounded `x*x` (1 ulp apart in ~0.1% of cases).
/// `black_box` keeps LLVM from folding `pow(x, 2.0)` into `x*x`, so this calls the same libm `pow`.
fn py_sq(x: f64) -> f64 {
    x.powf(std::hint::black_box(2.0))
}

impl Task for InvertedDoublePendulum {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    /// qpos = qpos0 + U[−0.1, 0.1)^3, qvel = 0.1·N(0,1)^3.
    fn reset_noise(&self, rng: &mut Philox, qpos: &mut [f64], qvel: &mut [f64]) {
        for q in qpos.iter_mut() {
            *q += rng.uniform_range(-NOISE, NOISE);
        }
        for v in qvel.iter_mut() {
            *v += rng.normal_f64() * NOISE;
        }
    }

    fn before(&self, _data: &MjData<Arc<MjModel>>) -> [f64; 2] {
        [0.0; 2]
    }

    fn outcome(&self, data: &MjData<Arc<MjModel>>, _before: [f64; 2], _action: &[f64], _dt: f64) -> Outcome {
        let tip = data.site_xpos()[TIP_SITE];
        let (x, z) = (tip[0], tip[2]);
        let terminated = !is_healthy(z);
        let (v1, v2) = (data.qvel()[1], data.qvel()[2]);
        let dist_penalty = 0.01 * py_sq(x) + py_sq(z - 2.0);
        let vel_penalty = 1e-3 * py_sq(v1) + 5e-3 * py_sq(v2);
        let survive = if terminated { 0.0 } else { HEALTHY_REWARD };
        Outcome {
            reward: survive - dist_penalty - vel_penalty,
            terminated,
            terms: [survive, -dist_penalty, -vel_penalty, 0.0],
        }
    }

    fn observe(&self, data: &MjData<Arc<MjModel>>, obs: &mut [f64]) {
        let (qpos, qvel) = (data.qpos(), data.qvel());
        obs[0] = qpos[0];
        obs[1] = qpos[1].sin();
        obs[2] = qpos[2].sin();
        obs[3] = qpos[1].cos();
        obs[4] = qpos[2].cos();
        for (o, v) in obs[5..8].iter_mut().zip(qvel) {
            *o = v.clamp(-10.0, 10.0);
        }
        obs[8] = data.qfrc_constraint()[0].clamp(-10.0, 10.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs::tasks::testutil::{Noise, check_reset, check_static, env, step_from};

    #[test]
    fn dims_bounds_dt_and_reset() {
        let mut env = check_static(&InvertedDoublePendulum, (3, 3, 1), 9, (-1.0, 1.0), 0.05);
        assert_eq!(env.data().model().ffi().nsite, 1);
        check_reset(&mut env, 400, Noise::Uniform(NOISE), Noise::Normal(NOISE));
    }

    #[test]
    fn termination_boundary() {
        assert!(is_healthy(1.2));
        assert!(is_healthy(1.0 + 1e-12));
        assert!(!is_healthy(1.0));
        assert!(!is_healthy(0.5));
        assert!(is_healthy(f64::NAN));
    }

    #[test]
    fn step_terms_and_termination() {
        let mut env = env(&InvertedDoublePendulum);
        let ok = step_from(&mut env, |_, _| {});
        let o = ok.outcome;
        assert!(!o.terminated);
        assert_eq!(o.terms[0], HEALTHY_REWARD);
        assert_eq!(o.reward, (o.terms[0] + o.terms[1]) + o.terms[2]);
        // Pole 1 horizontal: the tip is far below z = 1.
        let fell = step_from(&mut env, |q, _| q[1] = std::f64::consts::FRAC_PI_2);
        assert!(fell.outcome.terminated);
        assert_eq!(fell.outcome.terms[0], 0.0);
        assert!(env.data().site_xpos()[0][2] <= 1.0);
    }
}
