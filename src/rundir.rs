//! Run directories: where one training run keeps its config, logs and checkpoints.
//!
//! A run directory holds
//!
//! - `config.json`: the full resolved config of the run plus the [`versions`] it ran with, as
//!   the caller passes it; written once, atomically, when the run is created (pretty-printed
//!   JSON, trailing newline);
//! - `checkpoint.safetensors`, `replay.bin` ([`crate::checkpoint`]);
//! - `scalars.csv`, `scalars.jsonl`, `perf.csv`, `events.out.tfevents.*` ([`crate::metrics`]).
//!
//! A directory "holds a run" when any of these exists. [`RunDir::create`] refuses such a
//! directory (so a new run never mixes its files with an old one) and touches nothing then;
//! [`RunDir::resume`] requires `config.json` and returns the saved config. Other files (notes,
//! plots) are allowed in a new run's directory.
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow, bail};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::checkpoint::{self, CHECKPOINT_FILE, REPLAY_FILE};
use crate::metrics::{PERF_CSV, SCALARS_CSV, SCALARS_JSONL};

/// The config file of a run directory.
pub const CONFIG_FILE: &str = "config.json";

/// The run files present in `path` (empty when it holds no run or does not exist).
pub fn run_files(path: &Path) -> Vec<String> {
    let mut found = Vec::new();
    for f in [CONFIG_FILE, CHECKPOINT_FILE, REPLAY_FILE, SCALARS_CSV, SCALARS_JSONL, PERF_CSV] {
        if path.join(f).exists() {
            found.push(f.to_string());
        }
    }
    if let Ok(rd) = std::fs::read_dir(path) {
        let mut events: Vec<String> = rd
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("events.out.tfevents."))
            .collect();
        events.sort();
        found.extend(events);
    }
    found
}

/// Whether `path` holds a run (any of its files, see the module docs).
pub fn is_run(path: &Path) -> bool {
    !run_files(path).is_empty()
}

/// An open run directory.
#[derive(Clone, Debug)]
pub struct RunDir {
    path: PathBuf,
    config: Value,
    resumed: bool,
}

impl RunDir {
    /// Starts a new run in `path` (created if missing) and writes `config` to `config.json`.
    /// Fails, touching nothing, if `path` is not a directory or already holds a run.
    pub fn create(path: impl AsRef<Path>, config: &Value) -> Result<Self> {
        let path = path.as_ref();
        if path.exists() && !path.is_dir() {
            bail!("run directory {} exists and is not a directory", path.display());
        }
        let found = run_files(path);
        if !found.is_empty() {
            bail!(
                "run directory {} already holds a run ({}): resume it, or choose another directory",
                path.display(),
                found.join(", ")
            );
        }
        let text = serde_json::to_string_pretty(config)? + "\n";
        std::fs::create_dir_all(path).map_err(|e| anyhow!("cannot create run directory {}: {e}", path.display()))?;
        checkpoint::atomic_write_new(&path.join(CONFIG_FILE), |w| w.write_all(text.as_bytes()))
            .map_err(|e| anyhow!("run directory {}: {e:#}", path.display()))?;
        Ok(RunDir { path: path.to_path_buf(), config: config.clone(), resumed: false })
    }

    /// Opens the existing run in `path`, reading its saved `config.json`.
    pub fn resume(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        if !path.exists() {
            bail!("run directory {} does not exist (no run there: check the path)", path.display());
        }
        if !path.is_dir() {
            bail!("run directory {} is not a directory", path.display());
        }
        let cfg = path.join(CONFIG_FILE);
        let text = match std::fs::read_to_string(&cfg) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                bail!("{} is not a run directory: it has no {CONFIG_FILE}", path.display())
            }
            Err(e) => bail!("{}: cannot read: {e}", cfg.display()),
        };
        let config: Value =
            serde_json::from_str(&text).map_err(|e| anyhow!("{}: malformed JSON ({e})", cfg.display()))?;
        if !config.is_object() {
            bail!("{}: expected a JSON object, found {}", cfg.display(), kind(&config));
        }
        Ok(RunDir { path: path.to_path_buf(), config, resumed: true })
    }

    /// [`RunDir::resume`] when `resume`, else [`RunDir::create`] with `config`.
    pub fn open(path: impl AsRef<Path>, config: &Value, resume: bool) -> Result<Self> {
        if resume { Self::resume(path) } else { Self::create(path, config) }
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The run's config: the one written by `create`, or the saved one for `resume`.
    pub fn config(&self) -> &Value {
        &self.config
    }

    /// Whether this run was opened with [`RunDir::resume`].
    pub fn is_resumed(&self) -> bool {
        self.resumed
    }

    /// `path/name`.
    pub fn join(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    /// Whether the run has a checkpoint to resume from.
    pub fn has_checkpoint(&self) -> bool {
        checkpoint::exists(&self.path)
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// The JSON pointers where `a` and `b` differ (`""` for the roots), sorted; empty if equal.
/// For telling a user which settings of a resumed run changed.
pub fn config_diff(a: &Value, b: &Value) -> Vec<String> {
    fn walk(a: &Value, b: &Value, at: &str, out: &mut Vec<String>) {
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                keys.sort();
                keys.dedup();
                for k in keys {
                    let p = format!("{at}/{}", k.replace('~', "~0").replace('/', "~1"));
                    match (x.get(k), y.get(k)) {
                        (Some(u), Some(v)) => walk(u, v, &p, out),
                        _ => out.push(p),
                    }
                }
            }
            (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
                for (i, (u, v)) in x.iter().zip(y).enumerate() {
                    walk(u, v, &format!("{at}/{i}"), out);
                }
            }
            _ if a == b => {}
            _ => out.push(at.to_string()),
        }
    }
    let mut out = Vec::new();
    walk(a, b, "", &mut out);
    out
}

/// Versions a run records in its config.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Versions {
    /// This crate's version (`CARGO_PKG_VERSION`).
    pub asac_gpu: String,
    /// The MuJoCo library actually loaded (`mj_versionString()`).
    pub mujoco: String,
    /// The compilation target: `$ASAC_TARGET` if the build set it, else arch-os-env from cfg.
    pub target: String,
    /// `release` or `debug` (whether debug assertions are on).
    pub profile: String,
    /// The backend and adapter, free-form from the caller (e.g. "wgpu: NVIDIA H100 (Vulkan)").
    pub backend: String,
}

/// Collects the [`Versions`] of this build, with the caller's backend/adapter description.
pub fn versions(backend: &str) -> Versions {
    let target = match option_env!("ASAC_TARGET") {
        Some(t) => t.to_string(),
        None => {
            let env = if cfg!(target_env = "gnu") {
                "gnu"
            } else if cfg!(target_env = "musl") {
                "musl"
            } else if cfg!(target_env = "msvc") {
                "msvc"
            } else {
                ""
            };
            let mut t = format!("{}-{}", std::env::consts::ARCH, std::env::consts::OS);
            if !env.is_empty() {
                t.push('-');
                t.push_str(env);
            }
            t
        }
    };
    Versions {
        asac_gpu: env!("CARGO_PKG_VERSION").to_string(),
        mujoco: mujoco_rs::mujoco_version().to_string(),
        target,
        profile: if cfg!(debug_assertions) { "debug" } else { "release" }.to_string(),
        backend: backend.to_string(),
    }
}

impl Versions {
    /// As a JSON object (for the `versions` entry of a run's config).
    pub fn to_json(&self) -> Value {
        serde_json::to_value(self).expect("Versions serializes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn diff_lists_changed_pointers() {
        let a = json!({"k": 10, "lr": 3e-4, "net": {"hidden": [256, 256]}, "a/b": 1});
        let b = json!({"k": 5, "lr": 3e-4, "net": {"hidden": [256, 128]}, "seed": 1, "a/b": 1});
        assert_eq!(config_diff(&a, &b), vec!["/k", "/net/hidden/1", "/seed"]);
        assert!(config_diff(&a, &a).is_empty());
        assert_eq!(config_diff(&json!([1]), &json!([1, 2])), vec![""]);
    }

    #[test]
    fn versions_are_filled() {
        let v = versions("cpu");
        assert_eq!(v.asac_gpu, env!("CARGO_PKG_VERSION"));
        assert!(v.mujoco.starts_with("3."), "{}", v.mujoco);
        assert!(v.target.starts_with(std::env::consts::ARCH));
        assert_eq!(v.backend, "cpu");
        assert_eq!(v.to_json()["backend"], "cpu");
    }
}
