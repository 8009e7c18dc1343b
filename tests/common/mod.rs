//! Helpers shared by the integration tests that run the `asac-gpu` binary.

use std::fs;
use std::path::PathBuf;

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
