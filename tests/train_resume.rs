//! `--resume` continues a run bitwise on the CPU backend: an interrupted-and-resumed run, and a
//! run extended with `--resume --total-steps`, write the same `scalars.csv`, `scalars.jsonl`,
//! checkpoint tensors and metadata, and replay file as one uninterrupted run.
//!
//! Every test runs the real binary on tiny configs (hidden 32,32, batch 32, a few thousand env
//! steps, a replay ring smaller than the run so it wraps) in a fresh directory under the system
//! temp dir. A run is interrupted with SIGKILL at whatever point it has reached once its first
//! checkpoint appeared (possibly mid-write of a later one), which is what a crash does.
use std::fs;
use std::os::unix::process::ExitStatusExt;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use asac_gpu::checkpoint;

const BIN: &str = env!("CARGO_BIN_EXE_asac-gpu");

mod common;
use common::Scratch;

/// The binary, run in the scratch dir (MuJoCo may write MUJOCO_LOG.TXT to the working dir).
fn bin(s: &Scratch) -> Command {
    let mut c = Command::new(BIN);
    c.current_dir(&s.0);
    c
}

fn check(o: Output, what: &str) -> Output {
    assert!(o.status.success(), "{what} failed ({}):\n{}", o.status, String::from_utf8_lossy(&o.stderr));
    o
}

/// One tiny configuration.
struct Spec {
    env: &'static str,
    total: u64,
    checkpoint_every: u64,
    extra: &'static [&'static str],
}

impl Spec {
    fn args(&self, out: &Path, total: u64) -> Vec<String> {
        let mut v: Vec<String> = [
            "train",
            "--env",
            self.env,
            "--hidden",
            "32,32",
            "--batch-size",
            "32",
            "--warmup-steps",
            "300",
            "--eval-episodes",
            "2",
            "--eval-every",
            "1000",
            "--log-every",
            "250",
            "--replay-capacity",
            "1500",
            "--backend",
            "cpu",
            "--threads",
            "1",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        v.extend(self.extra.iter().map(|s| s.to_string()));
        v.extend(["--checkpoint-every".into(), self.checkpoint_every.to_string()]);
        v.extend(["--total-steps".into(), total.to_string()]);
        v.extend(["--out".into(), out.display().to_string()]);
        v
    }

    /// An uninterrupted run to `total`.
    fn run(&self, s: &Scratch, out: &Path, total: u64) {
        check(bin(s).args(self.args(out, total)).output().unwrap(), "train");
    }
}

fn resume(s: &Scratch, dir: &Path, total: Option<u64>) -> Output {
    let mut c = bin(s);
    c.arg("train").arg("--resume").arg(dir);
    if let Some(t) = total {
        c.arg("--total-steps").arg(t.to_string());
    }

    check(c.output().unwrap(), "train --resume")
}

/// The env step of the checkpoint in `dir`, from the replay file it references
/// (`replay-<step>.bin`), checked against its loop counters. `None` while there is none.
fn checkpoint_step(dir: &Path) -> Option<u64> {
    if !checkpoint::exists(dir) {
        return None;
    }
    let ck = checkpoint::load(dir).ok()?;
    let file = ck.meta["replay"]["file"].as_str().expect("replay.file").to_string();
    let step: u64 = file
        .strip_prefix("replay-")
        .and_then(|f| f.strip_suffix(".bin"))
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("unexpected replay file name {file}"));
    assert_eq!(ck.meta["loop"]["env_steps"].as_u64(), Some(step), "{}", dir.display());
    Some(step)
}

/// Starts `args`, SIGKILLs it once a checkpoint in (`lo`, `hi`) exists, and returns the step of
/// the checkpoint it left. Retries (fresh dir, at most 5 times) if the run finished first; if
/// `fresh` is false the run continues an existing dir (`--resume`), which cannot be retried.
fn kill_mid_run(s: &Scratch, dir: &Path, args: &[String], lo: u64, hi: u64, fresh: bool) -> u64 {
    for attempt in 0..5 {
        if fresh {
            let _ = fs::remove_dir_all(dir);
        }
        let log = fs::File::create(s.join(&format!("killed-{attempt}.stderr"))).unwrap();
        let mut child = bin(s).args(args).stdout(Stdio::null()).stderr(log).spawn().unwrap();
        let deadline = Instant::now() + Duration::from_secs(120);
        let seen = loop {
            if let Some(step) = checkpoint_step(dir).filter(|&st| st > lo) {
                break Some(step);
            }
            if child.try_wait().unwrap().is_some() {
                break None;
            }
            assert!(Instant::now() < deadline, "no checkpoint after {lo} appeared in {}", dir.display());
            std::thread::sleep(Duration::from_millis(1));
        };
        if seen.is_some_and(|st| st < hi) {
            child.kill().unwrap();
        }
        let status = child.wait().unwrap();
        if status.signal() == Some(9) {
            let step = checkpoint_step(dir).expect("the killed run's checkpoint");
            assert!(step > lo && step <= hi, "killed run left a checkpoint at {step}");
            eprintln!("{}: interrupted with a checkpoint at env step {step}", dir.display());
            return step;
        }
        let err = fs::read_to_string(s.join(&format!("killed-{attempt}.stderr"))).unwrap();
        assert!(status.success(), "the run to be killed failed ({status}):\n{err}");
        assert!(fresh, "the resumed run finished before it could be interrupted");
        eprintln!("attempt {attempt}: the run finished before it could be interrupted; again");
    }
    panic!("could not interrupt a run mid-way in 5 attempts");
}

fn first_difference(a: &str, b: &str) -> String {
    for (i, (x, y)) in a.lines().zip(b.lines()).enumerate() {
        if x != y {
            return format!("line {}: {x:?} vs {y:?}", i + 1);
        }
    }
    format!("{} lines vs {} lines", a.lines().count(), b.lines().count())
}

/// The checkpoint metadata with the run directory (which differs by construction) blanked.
fn comparable_meta(m: &serde_json::Value) -> serde_json::Value {
    let mut m = m.clone();
    m["config"]["out"] = serde_json::Value::Null;
    m
}

/// The JSON paths where `a` and `b` differ.
fn json_diff(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for k in x.keys().chain(y.keys().filter(|k| !x.contains_key(*k))) {
                let n = Value::Null;
                json_diff(&format!("{path}/{k}"), x.get(k).unwrap_or(&n), y.get(k).unwrap_or(&n), out);
            }
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                json_diff(&format!("{path}/{i}"), p, q, out);
            }
        }
        _ if a != b => out.push(format!("{path}: {a} vs {b}")),
        _ => {}
    }
}

/// `b` holds bitwise the same run as `a`: logs, checkpoint tensors and metadata, replay file.
fn assert_same_run(a: &Path, b: &Path) {
    for f in ["scalars.csv", "scalars.jsonl"] {
        let (x, y) = (fs::read_to_string(a.join(f)).unwrap(), fs::read_to_string(b.join(f)).unwrap());
        assert!(x == y, "{f} of {} and {} differ: {}", a.display(), b.display(), first_difference(&x, &y));
    }
    let (ca, cb) = (checkpoint::load(a).unwrap(), checkpoint::load(b).unwrap());
    assert_eq!(ca.names(), cb.names(), "checkpoint tensor names");
    for (x, y) in ca.tensors.iter().zip(&cb.tensors) {
        assert_eq!(x.shape, y.shape, "shape of {}", x.name);
        let bits = |t: &checkpoint::Tensor| t.data.iter().map(|v| v.to_bits()).collect::<Vec<u32>>();
        assert!(bits(x) == bits(y), "checkpoint tensor {} differs", x.name);
    }
    let mut diff = Vec::new();
    json_diff("", &comparable_meta(&ca.meta), &comparable_meta(&cb.meta), &mut diff);
    assert!(diff.is_empty(), "checkpoint metadata differs: {diff:#?}");
    let replay = ca.meta["replay"]["file"].as_str().unwrap();
    assert!(fs::read(a.join(replay)).unwrap() == fs::read(b.join(replay)).unwrap(), "{replay} differs");
    // The interrupted run's stale replay files are gone.
    for d in [a, b] {
        let replays: Vec<String> = fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("replay-"))
            .collect();
        assert_eq!(replays, [replay], "replay files of {}", d.display());
    }
}

/// A: uninterrupted to T. B: killed after a checkpoint, then `--resume` (no flags) to the end.
/// C: to `x`, then `--resume --total-steps T` (when `kill_extension`, that resumed run is killed
/// too and finished by a plain `--resume`, which must keep the extended total). B = C = A.
fn resume_matches_uninterrupted(test: &str, spec: Spec, x: u64, kill_extension: bool) {
    let s = Scratch::new("train_resume", test);
    let (t, c) = (spec.total, spec.checkpoint_every);
    let a = s.join("a");
    spec.run(&s, &a, t);
    assert_eq!(checkpoint_step(&a), Some(t.next_multiple_of(num_envs(&spec))));

    let b = s.join("b");
    // After half the run, so the replay ring (capacity 1500) has wrapped.
    let at = kill_mid_run(&s, &b, &spec.args(&b, t), t / 2, t - 1, true);
    assert!(at >= c && at < t && at.is_multiple_of(c));
    let o = resume(&s, &b, None);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(&format!("at env step {at}")), "{err}");
    assert_same_run(&a, &b);

    let cdir = s.join("c");
    spec.run(&s, &cdir, x);
    let first = x.next_multiple_of(num_envs(&spec));
    assert_eq!(checkpoint_step(&cdir), Some(first));
    if kill_extension {
        let args: Vec<String> = ["train", "--resume", &cdir.display().to_string(), "--total-steps", &t.to_string()]
            .map(String::from)
            .into();
        let at = kill_mid_run(&s, &cdir, &args, first, t - 1, false);
        assert!(at > first);
        resume(&s, &cdir, None);
    } else {
        resume(&s, &cdir, Some(t));
    }
    assert_same_run(&a, &cdir);

    // Resuming a finished run redoes its final evaluation and changes no file it compares.
    resume(&s, &a, None);
    assert_same_run(&a, &b);
}

fn num_envs(spec: &Spec) -> u64 {
    spec.extra.iter().position(|f| *f == "--num-envs").map_or(1, |i| spec.extra[i + 1].parse().unwrap())
}

#[test]
fn step_schedule_resume_is_bitwise() {
    // x = 1100 is on none of the intervals: the first run's end-of-run losses, evaluation and
    // checkpoint at 1100 must not show in the extended run.
    let spec = Spec { env: "Hopper-v5", total: 3000, checkpoint_every: 500, extra: &[] };
    resume_matches_uninterrupted("step", spec, 1100, false);
}

#[test]
fn extension_from_an_interval_step_is_bitwise() {
    // x = 1000 is on the eval, log and checkpoint intervals: the first run's end is a regular
    // interval step of the uninterrupted run.
    let s = Scratch::new("train_resume", "interval");
    let spec = Spec { env: "InvertedPendulum-v5", total: 2000, checkpoint_every: 500, extra: &[] };
    let (a, c) = (s.join("a"), s.join("c"));
    spec.run(&s, &a, 2000);
    spec.run(&s, &c, 1000);
    resume(&s, &c, Some(2000));
    assert_same_run(&a, &c);
}

#[test]
fn paper_schedule_resume_is_bitwise() {
    let spec = Spec { env: "InvertedPendulum-v5", total: 3000, checkpoint_every: 500, extra: &["--schedule", "paper"] };
    resume_matches_uninterrupted("paper", spec, 1300, false);
}

#[test]
fn vectorised_resume_is_bitwise() {
    // 4 envs: env steps advance by 4, so x = 1102 ends at 1104; the extension is itself
    // interrupted and finished by a plain --resume.
    let spec = Spec { env: "Hopper-v5", total: 3000, checkpoint_every: 500, extra: &["--num-envs", "4"] };
    resume_matches_uninterrupted("vec4", spec, 1102, true);
}
