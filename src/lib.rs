//! asac-gpu: Soft Actor-Critic and Averaged-SAC on the Gymnasium-v5 MuJoCo tasks.
//! See ARCHITECTURE.md for the code map and the invariants.

pub mod backend;
pub mod bench;
pub mod checkpoint;
pub mod envs;
pub mod gpu;
pub mod learner;
pub mod metrics;
pub mod rng;
pub mod rundir;
pub mod train;
