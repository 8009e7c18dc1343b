//! asac-gpu: Soft Actor-Critic and Averaged-SAC on the Gymnasium-v5 MuJoCo tasks.
//! See ARCHITECTURE.md for the code map and the invariants.

pub mod envs;
pub mod rng;
pub mod gpu;
pub mod checkpoint;
pub mod metrics;
pub mod rundir;
pub mod bench;
pub mod backend; pub mod learner;
pub mod train;
