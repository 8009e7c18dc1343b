//! TensorBoard round trip: event files written by `metrics::Logger` are read back by the real
//! `tensorboard` package (tools/check_tb.py, run with the reference venv's Python).
//!
//! The venv comes from `tools/setup.sh --venv`; without it these tests fail (CI runs setup
//! first) rather than pass without checking anything.
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use asac_gpu::metrics::{self, Logger};

type Expected = BTreeMap<String, Vec<(u64, u32)>>;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(tag: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("metrics_tb-{tag}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&d);
    d
}

fn venv_python() -> PathBuf {
    let py = root().join(".deps/venv/bin/python");
    assert!(
        py.exists(),
        "{} not found: run `tools/setup.sh --venv` first (it creates the reference venv with tensorboard)",
        py.display()
    );
    let ok = Command::new(&py).args(["-c", "import tensorboard"]).status().map(|s| s.success()).unwrap_or(false);
    assert!(
        ok,
        "{} cannot import tensorboard: run `tools/setup.sh --venv` (it installs tensorboard), or for a venv \
         made before that: `.deps/venv/bin/python -m pip install tensorboard==2.22.0`",
        py.display()
    );
    py
}

/// Runs tools/check_tb.py on `path` expecting exactly `want`; returns its `--json` output.
fn check_tb(path: &Path, want: &Expected, scratch: &Path) -> serde_json::Value {
    let py = venv_python();
    let expect_file = scratch.join("expect.json");
    fs::write(&expect_file, serde_json::to_string(want).unwrap()).unwrap();
    let out = Command::new(py)
        .arg(root().join("tools/check_tb.py"))
        .arg(path)
        .arg("--expect")
        .arg(&expect_file)
        .arg("--json")
        .output()
        .expect("running tools/check_tb.py");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "tools/check_tb.py {} failed:\n{stdout}\n{stderr}", path.display());
    serde_json::from_str(stdout.lines().last().unwrap()).unwrap()
}

#[test]
fn tensorboard_reads_every_logged_scalar() {
    let d = tmp("roundtrip");
    let mut lg = Logger::create(&d).unwrap();
    let mut want = Expected::new();
    let mut put = |lg: &mut Logger, step: u64, name: &str, v: f64| {
        lg.log(step, name, v).unwrap();
        want.entry(name.to_string()).or_default().push((step, (v as f32).to_bits()));
    };
    for (i, name) in metrics::ALL.iter().enumerate() {
        for step in [0u64, 1, 1000, 1 << 40] {
            put(&mut lg, step, name, (i as f64 + 1.0) * 0.1 - step as f64 * 1e-3);
        }
    }
    let specials = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.0, 1e-40, 1e300, 3.5e38, 123456.789];
    for (k, &v) in specials.iter().enumerate() {
        put(&mut lg, 2000 + k as u64, "custom/specials", v);
    }
    put(&mut lg, 7, "custom/ünïcödé, \"quoted\"", 42.0);
    lg.log_f32((1 << 40) + 1, metrics::LOSS_PI, 0.1f32).unwrap();
    want.get_mut(metrics::LOSS_PI).unwrap().push(((1 << 40) + 1, 0.1f32.to_bits()));
    lg.flush().unwrap();
    let ev = lg.event_file().unwrap().to_path_buf();
    let name = ev.file_name().unwrap().to_string_lossy().into_owned();
    assert!(name.starts_with("events.out.tfevents.") && name.contains(&metrics::tfevent::host_name()), "{name}");
    let got = check_tb(&ev, &want, &d);
    let files = got["files"].as_array().unwrap();
    assert_eq!(files.len(), 1);
    let n_scalars: usize = want.values().map(Vec::len).sum();
    assert_eq!(files[0]["scalars"].as_u64().unwrap() as usize, n_scalars);
    assert_eq!(files[0]["records"].as_u64().unwrap() as usize, n_scalars + 1);
    drop(lg);
    // The directory form (what `tensorboard --logdir` gets) reads the same.
    check_tb(&d, &want, &d);
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn resumed_run_shows_in_tensorboard_like_an_uninterrupted_one() {
    let d = tmp("resume");
    let value = |step: u64, tag: usize| 1.0 / (step as f64 + tag as f64 + 1.0);
    let tags = [metrics::LOSS_Q, metrics::LOSS_V, metrics::ENV_SPS];
    let mut want = Expected::new();
    // First session: steps 1..=8, checkpoint after step 5, then a crash.
    let mut lg = Logger::create(&d).unwrap();
    for step in 1..=8u64 {
        for (t, name) in tags.iter().enumerate() {
            let v = value(step, t) + if t == 2 { 100.0 } else { 0.0 };
            lg.log(step, name, v).unwrap();
            if step <= 5 {
                want.entry(name.to_string()).or_default().push((step, (v as f32).to_bits()));
            }
        }
    }
    lg.sync().unwrap();
    let first = lg.event_file().unwrap().to_path_buf();
    drop(lg);
    // Second session resumes at step 5 and goes on to 10 (perf/* values differ per session).
    let mut lg = Logger::resume_at(&d, 5).unwrap();
    let second = lg.event_file().unwrap().to_path_buf();
    assert_ne!(first, second, "a resumed logger starts a new event file");
    assert!(second.file_name() > first.file_name(), "TensorBoard reads files in name order");
    for step in 6..=10u64 {
        for (t, name) in tags.iter().enumerate() {
            let v = value(step, t) + if t == 2 { 200.0 } else { 0.0 };
            lg.log(step, name, v).unwrap();
            want.entry(name.to_string()).or_default().push((step, (v as f32).to_bits()));
        }
    }
    drop(lg);
    // The old file still holds steps 6..=8 of the first session; TensorBoard drops them.
    let got = check_tb(&d, &want, &d);
    let files = got["files"].as_array().unwrap();
    assert_eq!(files.len(), 2);
    assert_eq!(files[0]["scalars"].as_u64(), Some(8 * 3));
    assert_eq!(files[1]["scalars"].as_u64(), Some(5 * 3));
    assert_eq!(files[1]["records"].as_u64(), Some(5 * 3 + 2), "file_version + restart marker + scalars");
    fs::remove_dir_all(&d).unwrap();
}
