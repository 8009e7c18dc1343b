//! Learning, end to end on the CPU backend: plain SAC (K = 1) must balance InvertedPendulum-v5
//! (deterministic eval return ≥ 950 of 1000) within a bounded number of env steps.
//!
//! Measured on the 2-core CI kind of machine: seeds 0 and 1 (and SAC-v2 seed 0) first reach
//! 1000 at the evaluation of env step 22 500; the bound below leaves room for another 17 500.
//! The run stops at the first evaluation ≥ 950 (`--stop-at-return`), about a minute.

use std::process::Command;

use asac_gpu::metrics::read_csv;

#[test]
fn sac_balances_inverted_pendulum() {
    let dir = std::env::temp_dir().join(format!("asac-learning-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new(env!("CARGO_BIN_EXE_asac-gpu"))
        .args(["train", "--env", "InvertedPendulum-v5", "--backend", "cpu", "--k", "1", "--seed", "0"])
        .args(["--hidden", "128,128", "--batch-size", "128", "--warmup-steps", "1000"])
        .args(["--total-steps", "40000", "--eval-every", "2500", "--eval-episodes", "5"])
        .args(["--stop-at-return", "950", "--checkpoint-every", "0", "--out"])
        .arg(&dir)
        .output()
        .expect("run asac-gpu");
    assert!(out.status.success(), "train failed: {}", String::from_utf8_lossy(&out.stderr));
    let evals: Vec<(u64, f64)> = read_csv(&dir.join("scalars.csv"))
        .unwrap()
        .into_iter()
        .filter(|s| s.name == "eval/return_mean")
        .map(|s| (s.step, s.value))
        .collect();
    eprintln!("evaluations (env step, mean return): {evals:?}");
    let best = evals.iter().map(|e| e.1).fold(f64::MIN, f64::max);
    assert!(best >= 950.0, "InvertedPendulum-v5 not solved within 40000 env steps: {evals:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}
