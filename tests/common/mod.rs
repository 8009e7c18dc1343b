//! Helpers shared by the integration tests that run the `asac-gpu` binary.

use std::fs;
use std::path::{Path, PathBuf};

/// A scratch directory, removed at the end (kept, and named, if the test failed).
pub struct Scratch(pub PathBuf);

impl Scratch {
    /// `asac-gpu-<file>-<pid>-<test>` under the temp dir, created empty.
    pub fn new(file: &str, test: &str) -> Self {
        let d = std::env::temp_dir().join(format!("asac-gpu-{file}-{}-{test}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        Scratch(d)
    }
    pub fn join(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if std::thread::panicking() {
            eprintln!("keeping {} for inspection", self.0.display());
        } else {
            let _ = fs::remove_dir_all(&self.0);
        }
    }
}

/// The arguments of a tiny CPU training run (InvertedPendulum-v5, hidden 32,32, 400 env steps of
/// which 200 warm-up, no eval or checkpoints) into `out`.
#[allow(dead_code)]
pub fn tiny_args(out: &Path) -> Vec<String> {
    [
        "train",
        "--env",
        "InvertedPendulum-v5",
        "--hidden",
        "32,32",
        "--batch-size",
        "32",
        "--total-steps",
        "400",
        "--warmup-steps",
        "200",
        "--eval-episodes",
        "2",
        "--eval-every",
        "0",
        "--log-every",
        "100",
        "--checkpoint-every",
        "0",
        "--replay-capacity",
        "1000",
        "--backend",
        "cpu",
        "--threads",
        "1",
        "--out",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([out.display().to_string()])
    .collect()
}

/// `args` with `flag` set to `value` (replacing its value there, if any), as `flag=value`.
#[allow(dead_code)]
pub fn set(args: &mut Vec<String>, flag: &str, value: &str) {
    if let Some(i) = args.iter().position(|a| a == flag) {
        args.drain(i..i + 2);
    }
    args.push(format!("{flag}={value}"));
}
