//! Run directories: creating, refusing to overwrite, resuming; and a whole save/resume cycle
//! of config, logs and checkpoint.
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use asac_gpu::checkpoint;
use asac_gpu::metrics::{self, Logger, LoggerOptions};
use asac_gpu::rundir::{self, CONFIG_FILE, RunDir, Versions};
use serde_json::json;

fn tmp(tag: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("checkpoint_rundir-{tag}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&d);
    d
}

/// Name, length and modification time of every file in `d`.
fn snapshot(d: &Path) -> BTreeMap<String, (u64, SystemTime)> {
    fs::read_dir(d)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            let m = e.metadata().unwrap();
            (e.file_name().to_string_lossy().into_owned(), (m.len(), m.modified().unwrap()))
        })
        .collect()
}

fn config() -> serde_json::Value {
    json!({
        "env": "Hopper-v5", "algo": "asac", "k": 10, "seed": 1, "lr": 3e-4,
        "snapshot": {"source": "target", "interval": 1000},
        "versions": rundir::versions("cpu").to_json(),
    })
}

#[test]
fn create_then_resume_returns_the_saved_config() {
    let d = tmp("create");
    let cfg = config();
    let run = RunDir::create(&d, &cfg).unwrap();
    assert!(!run.is_resumed() && !run.has_checkpoint());
    assert_eq!(run.config(), &cfg);
    let text = fs::read_to_string(d.join(CONFIG_FILE)).unwrap();
    assert!(text.ends_with("}\n") && text.contains("\n  \"algo\": \"asac\""), "pretty JSON: {text}");
    assert_eq!(fs::read_dir(&d).unwrap().count(), 1, "only config.json, no temp file");
    let back = RunDir::resume(&d).unwrap();
    assert!(back.is_resumed());
    assert_eq!(back.config(), &cfg);
    assert!(rundir::config_diff(back.config(), &cfg).is_empty());
    let v: Versions = serde_json::from_value(back.config()["versions"].clone()).unwrap();
    assert_eq!(v, rundir::versions("cpu"));
    assert!(v.mujoco.starts_with("3.17"), "MuJoCo {}", v.mujoco);
    let mut changed = cfg.clone();
    changed["k"] = json!(5);
    assert_eq!(rundir::config_diff(back.config(), &changed), vec!["/k"]);
    assert!(RunDir::open(&d, &cfg, true).unwrap().is_resumed());
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn create_refuses_a_directory_holding_a_run_and_touches_nothing() {
    let d = tmp("refuse");
    RunDir::create(&d, &json!({"seed": 1})).unwrap();
    let before = snapshot(&d);
    let e = RunDir::create(&d, &json!({"seed": 2})).unwrap_err().to_string();
    assert!(e.contains("already holds a run (config.json)") && !e.contains('\n'), "{e}");
    let e = RunDir::open(&d, &json!({"seed": 2}), false).unwrap_err().to_string();
    assert!(e.contains("already holds a run"), "{e}");
    assert_eq!(snapshot(&d), before);
    assert_eq!(RunDir::resume(&d).unwrap().config(), &json!({"seed": 1}));
    fs::remove_dir_all(&d).unwrap();

    // Any run file counts, not only config.json.
    for marker in ["checkpoint.safetensors", "replay.bin", "scalars.csv", "events.out.tfevents.1700000000.host"] {
        fs::create_dir_all(&d).unwrap();
        fs::write(d.join(marker), b"x").unwrap();
        let before = snapshot(&d);
        let e = RunDir::create(&d, &json!({})).unwrap_err().to_string();
        assert!(e.contains("already holds a run") && e.contains(marker), "{e}");
        assert_eq!(snapshot(&d), before);
        assert!(rundir::is_run(&d));
        fs::remove_dir_all(&d).unwrap();
    }

    // Unrelated files are fine; so is a missing directory (created).
    fs::create_dir_all(&d).unwrap();
    fs::write(d.join("notes.txt"), b"ablation 3").unwrap();
    assert!(!rundir::is_run(&d));
    RunDir::create(&d, &json!({})).unwrap();
    fs::remove_dir_all(&d).unwrap();
    RunDir::create(d.join("a/b"), &json!({})).unwrap();
    assert!(d.join("a/b").join(CONFIG_FILE).is_file());
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn resume_errors_say_what_is_wrong() {
    let d = tmp("resume-err");
    let e = RunDir::resume(&d).unwrap_err().to_string();
    assert!(e.contains("does not exist") && e.contains(&*d.to_string_lossy()), "{e}");
    fs::create_dir_all(&d).unwrap();
    let e = RunDir::resume(&d).unwrap_err().to_string();
    assert!(e.contains("is not a run directory: it has no config.json"), "{e}");
    fs::write(d.join(CONFIG_FILE), "{\"seed\": 1,\n").unwrap();
    let e = RunDir::resume(&d).unwrap_err().to_string();
    assert!(e.contains("config.json: malformed JSON") && e.contains("line 2") && !e.contains('\n'), "{e}");
    fs::write(d.join(CONFIG_FILE), "[1, 2]").unwrap();
    let e = RunDir::resume(&d).unwrap_err().to_string();
    assert!(e.contains("expected a JSON object, found an array"), "{e}");
    let file = d.join("file");
    fs::write(&file, b"").unwrap();
    assert!(RunDir::resume(&file).unwrap_err().to_string().contains("is not a directory"));
    assert!(RunDir::create(&file, &json!({})).unwrap_err().to_string().contains("is not a directory"));
    fs::remove_dir_all(&d).unwrap();
}

/// One "training" run: logs steps, checkpoints (flush logs, then save) every 4 steps, and
/// stops after `crash_after` steps; resuming restarts from the last checkpoint.
fn train(d: &Path, total: u64, crash_after: Option<u64>) {
    let opts = LoggerOptions { tensorboard: false };
    let (run, mut step, mut w, mut lg) = if rundir::is_run(d) {
        let run = RunDir::resume(d).unwrap();
        let ck = checkpoint::load(run.path()).unwrap();
        let step = ck.meta_u64("/step").unwrap();
        let w = ck.tensor("w", &[3]).unwrap().to_vec();
        let lg = Logger::open(run.path(), Some(step), &opts).unwrap();
        (run, step, w, lg)
    } else {
        let run = RunDir::create(d, &json!({"total": total})).unwrap();
        let lg = Logger::open(run.path(), None, &opts).unwrap();
        (run, 0, vec![1.0f32, 2.0, 3.0], lg)
    };
    while step < total {
        step += 1;
        for x in w.iter_mut() {
            *x = *x * 0.9 + 0.1 * step as f32;
        }
        lg.log_f32(step, metrics::LOSS_Q, w[0] - w[1]).unwrap();
        lg.log(step, metrics::GRAD_SPS, step as f64 * 1.5).unwrap();
        if step % 4 == 0 {
            lg.sync().unwrap();
            checkpoint::save(run.path(), &[("w", &[3], &w)], &json!({"step": checkpoint::u64_value(step)})).unwrap();
        }
        if Some(step) == crash_after {
            return;
        }
    }
}

#[test]
fn interrupted_and_resumed_run_matches_an_uninterrupted_one() {
    let a = tmp("cycle-a");
    train(&a, 20, None);
    let b = tmp("cycle-b");
    train(&b, 20, Some(10)); // crash after step 10: steps 9, 10 logged past the checkpoint at 8
    train(&b, 20, Some(15));
    train(&b, 20, None);
    for f in [metrics::SCALARS_CSV, metrics::SCALARS_JSONL, metrics::PERF_CSV, CONFIG_FILE] {
        assert_eq!(fs::read(a.join(f)).unwrap(), fs::read(b.join(f)).unwrap(), "{f}");
    }
    let (ca, cb) = (checkpoint::load(&a).unwrap(), checkpoint::load(&b).unwrap());
    assert_eq!((ca.tensors, ca.meta), (cb.tensors, cb.meta));
    fs::remove_dir_all(&a).unwrap();
    fs::remove_dir_all(&b).unwrap();
}
