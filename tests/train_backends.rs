//! `asac-gpu train` on the wgpu backend against the CPU backend: the same seed and 200 env steps
//! of InvertedPendulum-v5 (50 of them warm-up, so 150 gradient steps; K = 3 with a snapshot every
//! 20 steps, so the averaged target runs over 1, 2 and 3 sets), every logged loss, statistic and
//! episode return within 1e-3 relative of the CPU run (issue 4's training parity), and two wgpu
//! runs bitwise the same (`scalars.jsonl` byte for byte). Runs the real binary; skips with
//! "SKIP: no wgpu adapter" when there is none.
use std::path::Path;
use std::process::Command;

mod common;
use common::{Scratch, set, tiny_args};

const BIN: &str = env!("CARGO_BIN_EXE_asac-gpu");

fn train(s: &Scratch, backend: &str, out: &str) -> String {
    let d = s.join(out);
    let mut args = tiny_args(&d);
    for (flag, value) in [
        ("--backend", backend),
        ("--k", "3"),
        ("--snapshot-interval", "20"),
        ("--total-steps", "200"),
        ("--warmup-steps", "50"),
        ("--log-every", "10"),
        ("--seed", "3"),
    ] {
        set(&mut args, flag, value);
    }
    let o = Command::new(BIN).current_dir(&s.0).args(&args).output().unwrap();
    assert!(o.status.success(), "train --backend {backend} failed: {}", String::from_utf8_lossy(&o.stderr));
    std::fs::read_to_string(d.join("scalars.jsonl")).unwrap()
}

/// `(step, name, value)` of every line of a `scalars.jsonl`.
fn scalars(text: &str) -> Vec<(u64, String, f64)> {
    text.lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            (v["step"].as_u64().unwrap(), v["name"].as_str().unwrap().to_string(), v["value"].as_f64().unwrap())
        })
        .collect()
}

#[test]
fn wgpu_training_run_matches_cpu() {
    if asac_gpu::gpu::context::test_context().is_none() {
        return;
    }
    let s = Scratch::new("train-backends", "wgpu-vs-cpu");
    let cpu = scalars(&train(&s, "cpu", "cpu"));
    let g1 = train(&s, "wgpu", "gpu1");
    let g2 = train(&s, "wgpu", "gpu2");
    assert!(g1 == g2, "two wgpu runs with the same seed logged different scalars");
    let gpu = scalars(&g1);
    assert_eq!(cpu.len(), gpu.len(), "the runs logged different numbers of scalars");
    let names = ["losses/q", "losses/v", "losses/pi", "charts/episodic_return", "stats/target_mean"];
    for n in names {
        assert!(cpu.iter().any(|c| c.1 == n), "no {n} logged");
    }
    let mut worst = (0.0f64, String::new());
    for (c, g) in cpu.iter().zip(&gpu) {
        assert_eq!((c.0, &c.1), (g.0, &g.1), "the runs logged different scalars");
        let rel = (c.2 - g.2).abs() / c.2.abs().max(g.2.abs()).max(1e-3);
        if rel > worst.0 {
            worst = (rel, format!("{} at step {}: cpu {} wgpu {}", c.1, c.0, c.2, g.2));
        }
    }
    println!("{} scalars compared; worst relative difference {:.2e} ({})", cpu.len(), worst.0, worst.1);
    assert!(worst.0 <= 1e-3, "wgpu differs from cpu by more than 1e-3 relative: {}", worst.1);
    assert!(Path::new(&s.join("gpu1").join("config.json")).exists());
}
