//! The `asac-gpu` command line on failures and its small subcommands: every refused invocation
//! exits non-zero with one line `error: ...` on stderr that says what is wrong, and leaves the
//! files it was pointed at byte-identical. Runs the real binary on tiny runs
//! (InvertedPendulum-v5, hidden 32,32, a few hundred env steps) in fresh temp dirs.
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use asac_gpu::checkpoint;

const BIN: &str = env!("CARGO_BIN_EXE_asac-gpu");

mod common;
use common::{Scratch, set, tiny_args};

/// The binary with `args`, run in the scratch dir (MuJoCo may write MUJOCO_LOG.TXT there).
fn run<S: AsRef<std::ffi::OsStr>>(s: &Scratch, args: &[S]) -> Output {
    Command::new(BIN).current_dir(&s.0).args(args).output().unwrap()
}

/// A finished tiny run in `s/<name>`.
fn tiny_run(s: &Scratch, name: &str) -> PathBuf {
    let d = s.join(name);
    let o = run(s, &tiny_args(&d));
    assert!(o.status.success(), "tiny run failed:\n{}", String::from_utf8_lossy(&o.stderr));
    d
}

/// Every file of `d` (recursively none: run dirs are flat) with its bytes.
fn files(d: &Path) -> BTreeMap<String, Vec<u8>> {
    match fs::read_dir(d) {
        Err(_) => BTreeMap::new(),
        Ok(rd) => rd
            .map(|e| {
                let e = e.unwrap();
                (e.file_name().to_string_lossy().into_owned(), fs::read(e.path()).unwrap())
            })
            .collect(),
    }
}

fn assert_unchanged(before: &BTreeMap<String, Vec<u8>>, d: &Path, what: &str) {
    let after = files(d);
    assert_eq!(before.keys().collect::<Vec<_>>(), after.keys().collect::<Vec<_>>(), "{what}: files of {}", d.display());
    for (name, bytes) in before {
        assert!(after[name] == *bytes, "{what}: {name} in {} changed", d.display());
    }
}

/// The lines of stderr that are not MuJoCo's model-compiler warnings.
fn stderr_lines(o: &Output) -> Vec<String> {
    String::from_utf8_lossy(&o.stderr)
        .lines()
        .filter(|l| !l.starts_with("WARNING: ") && !l.trim().is_empty())
        .map(String::from)
        .collect()
}

/// The invocation failed with exit code 1 and exactly one stderr line, `error: ...`, holding
/// every one of `needles`; returns that line.
fn assert_one_line_error(o: &Output, needles: &[&str]) -> String {
    let lines = stderr_lines(o);
    assert_eq!(o.status.code(), Some(1), "exit status; stderr: {lines:#?}");
    let errors: Vec<&String> = lines.iter().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "one error line expected: {lines:#?}");
    let e = errors[0];
    assert_eq!(lines.last(), Some(e), "the error is the last line: {lines:#?}");
    for n in needles {
        assert!(e.contains(n), "{e:?} should contain {n:?}");
    }
    e.clone()
}

/// The seven task ids, as the binary's library knows them.
fn known_ids() -> Vec<&'static str> {
    let ids: Vec<&'static str> = asac_gpu::envs::REGISTRY.iter().map(|t| t.spec().id).collect();
    assert_eq!(ids.len(), 7);
    ids
}

#[test]
fn unknown_env_id_lists_the_known_ones() {
    let s = Scratch::new("train_cli", "unknown_env");
    let d = s.join("run");
    let mut args = tiny_args(&d);
    set(&mut args, "--env", "Hopper-v4");
    let o = run(&s, &args);
    let mut needles = vec!["unknown env id 'Hopper-v4'", "known ids"];
    needles.extend(known_ids());
    assert_one_line_error(&o, &needles);
    assert!(!d.exists(), "nothing is created for a refused run");
}

#[test]
fn bad_flag_values_are_refused() {
    let s = Scratch::new("train_cli", "bad_flags");
    let d = s.join("run");
    let cases: &[(&str, &str, &[&str])] = &[
        ("--num-envs", "0", &["--num-envs must be at least 1"]),
        ("--alpha", "foo", &["--alpha must be a positive number or 'auto'", "'foo'"]),
        ("--alpha", "-1", &["--alpha must be a positive number or 'auto'", "'-1'"]),
        ("--k", "0", &["k must be at least 1", "got 0"]),
        ("--hidden", "0", &["hidden widths must be positive"]),
        ("--hidden", "32,0", &["hidden widths must be positive"]),
        ("--total-steps", "0", &["--total-steps must be at least 1"]),
        ("--eval-episodes", "0", &["--eval-episodes must be at least 1"]),
        ("--threads", "0", &["--threads must be at least 1"]),
        ("--lr", "-0.1", &["lr must be positive"]),
        ("--gamma", "1.5", &["gamma must be in [0, 1]"]),
    ];
    for (flag, value, needles) in cases {
        let mut args = tiny_args(&d);
        set(&mut args, flag, value);
        let o = run(&s, &args);
        assert_one_line_error(&o, needles);
        assert!(!d.exists(), "{flag} {value}: nothing is created for a refused run");
    }
    // A value clap cannot parse: clap's own error (exit 2), naming the flag on its first line.
    let mut args = tiny_args(&d);
    set(&mut args, "--num-envs", "four");
    let o = run(&s, &args);
    assert_eq!(o.status.code(), Some(2));
    let lines = stderr_lines(&o);
    assert!(lines[0].starts_with("error: invalid value 'four' for '--num-envs"), "{lines:#?}");
    assert!(!d.exists());
}

#[test]
fn a_directory_holding_a_run_is_not_overwritten() {
    let s = Scratch::new("train_cli", "holds_run");
    let d = tiny_run(&s, "run");
    let before = files(&d);
    let o = run(&s, &tiny_args(&d));
    assert_one_line_error(&o, &["already holds a run", &d.display().to_string(), "config.json"]);
    assert_unchanged(&before, &d, "train into a finished run");
    // Also a directory holding only logs of another run.
    let logs = s.join("logs-only");
    fs::create_dir_all(&logs).unwrap();
    fs::write(logs.join("scalars.csv"), "step,name,value\n1,x,1.0\n").unwrap();
    let before = files(&logs);
    let o = run(&s, &tiny_args(&logs));
    assert_one_line_error(&o, &["already holds a run", "scalars.csv"]);
    assert_unchanged(&before, &logs, "train into a dir with logs");
}

#[test]
fn resume_refuses_flags_that_cannot_change() {
    let s = Scratch::new("train_cli", "resume_flags");
    let d = tiny_run(&s, "run");
    let before = files(&d);
    let ds = d.display().to_string();
    let o = run(&s, &["train", "--resume", &ds, "--k", "3"]);
    let e = assert_one_line_error(&o, &["--resume", "cannot change", "--k"]);
    assert!(!e.contains("--total-steps"), "{e}");
    let o = run(&s, &["train", "--resume", &ds, "--hidden", "64,64", "--env", "Hopper-v5", "--total-steps", "800"]);
    assert_one_line_error(&o, &["cannot change", "--hidden", "--env"]);
    assert_unchanged(&before, &d, "refused --resume");
}

#[test]
fn resume_of_something_that_is_not_a_run() {
    let s = Scratch::new("train_cli", "not_a_run");
    let missing = s.join("missing");
    let o = run(&s, &["train".as_ref(), "--resume".as_ref(), missing.as_os_str()]);
    assert_one_line_error(&o, &["does not exist", &missing.display().to_string()]);
    assert!(!missing.exists());

    let empty = s.join("empty");
    fs::create_dir_all(&empty).unwrap();
    fs::write(empty.join("notes.txt"), "mine\n").unwrap();
    let before = files(&empty);
    let o = run(&s, &["train".as_ref(), "--resume".as_ref(), empty.as_os_str()]);
    assert_one_line_error(&o, &["is not a run directory", "config.json"]);
    assert_unchanged(&before, &empty, "--resume of a non-run");
    let o = run(&s, &["eval".as_ref(), "--checkpoint".as_ref(), empty.as_os_str()]);
    assert_one_line_error(&o, &["is not a run directory", "config.json"]);
    assert_unchanged(&before, &empty, "eval of a non-run");

    // Someone else's config.json.
    let other = s.join("other");
    fs::create_dir_all(&other).unwrap();
    fs::write(other.join("config.json"), "{\"model\": \"resnet\"}\n").unwrap();
    let before = files(&other);
    let o = run(&s, &["train".as_ref(), "--resume".as_ref(), other.as_os_str()]);
    assert_one_line_error(&o, &["config.json is not an asac-gpu run config"]);
    assert_unchanged(&before, &other, "--resume of a foreign config");

    // A run that never reached a checkpoint.
    let d = tiny_run(&s, "run");
    let bare = s.join("bare");
    fs::create_dir_all(&bare).unwrap();
    fs::copy(d.join("config.json"), bare.join("config.json")).unwrap();
    let before = files(&bare);
    let o = run(&s, &["train".as_ref(), "--resume".as_ref(), bare.as_os_str()]);
    assert_one_line_error(&o, &["no checkpoint.safetensors"]);
    assert_unchanged(&before, &bare, "--resume without a checkpoint");
}

#[test]
fn malformed_checkpoint_is_named_and_left_alone() {
    let s = Scratch::new("train_cli", "malformed");
    let d = tiny_run(&s, "run");
    let ds = d.display().to_string();
    let ck = d.join("checkpoint.safetensors");
    let bytes = fs::read(&ck).unwrap();
    fs::write(&ck, &bytes[..bytes.len() / 2]).unwrap();
    let before = files(&d);
    let o = run(&s, &["train", "--resume", &ds]);
    assert_one_line_error(&o, &["checkpoint.safetensors"]);
    assert_unchanged(&before, &d, "--resume of a truncated checkpoint");
    let o = run(&s, &["eval", "--checkpoint", &ds]);
    assert_one_line_error(&o, &["checkpoint.safetensors"]);
    assert_unchanged(&before, &d, "eval of a truncated checkpoint");

    // One flipped byte in the tensor data: the checksum names the file.
    let mut flipped = bytes.clone();
    let n = flipped.len();
    flipped[n - 3] ^= 0x40;
    fs::write(&ck, &flipped).unwrap();
    let before = files(&d);
    let o = run(&s, &["train", "--resume", &ds]);
    assert_one_line_error(&o, &["checkpoint.safetensors"]);
    assert_unchanged(&before, &d, "--resume of a corrupted checkpoint");

    // The checkpoint intact, its replay file truncated.
    fs::write(&ck, &bytes).unwrap();
    let replay = fs::read_dir(&d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .find(|n| n.starts_with("replay-"))
        .unwrap();
    let r = fs::read(d.join(&replay)).unwrap();
    fs::write(d.join(&replay), &r[..r.len() - 100]).unwrap();
    let before = files(&d);
    let o = run(&s, &["train", "--resume", &ds]);
    assert_one_line_error(&o, &[&replay]);
    assert_unchanged(&before, &d, "--resume with a truncated replay file");
}

/// Rewrites `config.json` of `d` with `edit` applied to its `config` object.
fn edit_config(d: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let p = d.join("config.json");
    let mut v: serde_json::Value = serde_json::from_str(&fs::read_to_string(&p).unwrap()).unwrap();
    edit(&mut v["config"]);
    fs::write(&p, serde_json::to_string_pretty(&v).unwrap() + "\n").unwrap();
}

#[test]
fn mismatched_checkpoint_is_refused() {
    let s = Scratch::new("train_cli", "mismatched");
    let d = tiny_run(&s, "env");
    let ds = d.display().to_string();
    edit_config(&d, |c| c["env"] = "Hopper-v5".into());
    let before = files(&d);
    let o = run(&s, &["train", "--resume", &ds]);
    assert_one_line_error(&o, &["checkpoint.safetensors", "config.json", "env"]);
    assert_unchanged(&before, &d, "--resume with another env");
    let o = run(&s, &["eval", "--checkpoint", &ds]);
    assert_one_line_error(&o, &["checkpoint.safetensors"]);
    assert_unchanged(&before, &d, "eval with another env");

    let d = tiny_run(&s, "hidden");
    let ds = d.display().to_string();
    edit_config(&d, |c| c["learner"]["hidden"] = serde_json::json!([64, 64]));
    let before = files(&d);
    let o = run(&s, &["train", "--resume", &ds]);
    assert_one_line_error(&o, &["checkpoint.safetensors", "config.json", "hidden"]);
    assert_unchanged(&before, &d, "--resume with other hidden sizes");
    let o = run(&s, &["eval", "--checkpoint", &ds]);
    assert_one_line_error(&o, &["checkpoint.safetensors"]);
    assert_unchanged(&before, &d, "eval with other hidden sizes");
}

/// Three ways a run goes non-finite (seed 0): `--alpha 1e20` overflows losses/v to inf at the
/// first gradient step; `--lr 1e20` makes the policy's actions NaN right after it; `--lr 1e4`
/// overflows Adam's second moments, which only the checkpoint's finiteness check sees. Each
/// time the run stops with one line naming the env step and the quantity, and the checkpoint
/// written before (here: the end of a first run to 400 steps, all warm-up) stays byte for byte.
#[test]
fn non_finite_values_stop_the_run_and_keep_the_checkpoint() {
    let s = Scratch::new("train_cli", "non_finite");
    for (flag, value, what) in
        [("--alpha", "1e20", "losses/"), ("--lr", "1e20", "policy action"), ("--lr", "1e4", "parameter tensor")]
    {
        let d = s.join(&format!("{}{value}", &flag[2..]));
        let mut args = tiny_args(&d);
        set(&mut args, "--warmup-steps", "500");
        set(&mut args, flag, value);
        let o = run(&s, &args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let ck = d.join("checkpoint.safetensors");
        let good = fs::read(&ck).unwrap();
        let ds = d.display().to_string();
        let o = run(&s, &["train", "--resume", &ds, "--total-steps", "3000"]);
        let e = assert_one_line_error(&o, &["non-finite", "at env step", what, "checkpoint", &ds]);
        let step: u64 = e
            .split("at env step ")
            .nth(1)
            .and_then(|r| r.split(|c: char| !c.is_ascii_digit()).next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no step in {e:?}"));
        assert!((500..=3000).contains(&step), "{e}");
        assert!(fs::read(&ck).unwrap() == good, "{flag} {value}: the last good checkpoint changed");
        assert_eq!(checkpoint::load(&d).unwrap().meta["loop"]["env_steps"].as_u64(), Some(400));
    }
    // In one run: the periodic checkpoint before the divergence is the one kept.
    let d = s.join("one-run");
    let mut args = tiny_args(&d);
    for (flag, v) in
        [("--warmup-steps", "500"), ("--total-steps", "3000"), ("--checkpoint-every", "250"), ("--alpha", "1e20")]
    {
        set(&mut args, flag, v);
    }
    let o = run(&s, &args);
    let e = assert_one_line_error(&o, &["non-finite", "at env step", "losses/"]);
    let step: u64 = e.split("at env step ").nth(1).unwrap().split(' ').next().unwrap().parse().unwrap();
    let ck = checkpoint::load(&d).unwrap();
    let at = ck.meta["loop"]["env_steps"].as_u64().unwrap();
    assert!(at.is_multiple_of(250) && at < step && step - at <= 250, "{e} / checkpoint at {at}");
    assert!(ck.tensors.iter().all(|t| t.data.iter().all(|x| x.is_finite())), "the kept checkpoint is finite");
}

#[test]
fn eval_prints_mean_and_std_of_the_final_checkpoint() {
    let s = Scratch::new("train_cli", "eval");
    let d = tiny_run(&s, "run");
    let ds = d.display().to_string();
    let o = run(&s, &["eval", "--checkpoint", &ds]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8(o.stdout).unwrap();
    let line = out.lines().find(|l| l.contains("eval return")).unwrap_or_else(|| panic!("{out}"));
    let rest = line.split("eval return ").nth(1).unwrap();
    let (mean, rest) = rest.split_once(" ± ").unwrap_or_else(|| panic!("{line}"));
    let (std, rest) = rest.split_once(' ').unwrap();
    let (mean, std): (f64, f64) = (mean.parse().unwrap(), std.parse().unwrap());
    assert_eq!(rest, "over 2 episodes", "{line}");
    assert!(mean.is_finite() && std >= 0.0, "{line}");
    // The run's only evaluation (eval_every 0: at the end) used the same policy and the same
    // eval env seeds as the fresh evaluation of its checkpoint.
    let logged: Vec<f64> = fs::read_to_string(d.join("scalars.csv"))
        .unwrap()
        .lines()
        .filter(|l| l.contains(",eval/return_"))
        .map(|l| l.rsplit(',').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(logged.len(), 2, "one evaluation logged");
    assert_eq!((format!("{mean:.2}"), format!("{std:.2}")), (format!("{:.2}", logged[0]), format!("{:.2}", logged[1])));
    let o = run(&s, &["eval", "--checkpoint", &ds, "--episodes", "3"]);
    assert!(String::from_utf8_lossy(&o.stdout).contains("over 3 episodes"));
}

#[test]
fn envs_lists_all_seven_tasks() {
    let s = Scratch::new("train_cli", "envs");
    let o = run(&s, &["envs"]);
    assert!(o.status.success());
    let out = String::from_utf8(o.stdout).unwrap();
    let listed: Vec<&str> = out.lines().skip(1).filter_map(|l| l.split_whitespace().next()).collect();
    let mut want = known_ids();
    let mut got = listed.clone();
    want.sort();
    got.sort();
    assert_eq!(got, want, "{out}");
    for id in [
        "Hopper-v5",
        "Walker2d-v5",
        "HalfCheetah-v5",
        "Ant-v5",
        "Humanoid-v5",
        "InvertedPendulum-v5",
        "InvertedDoublePendulum-v5",
    ] {
        assert!(listed.contains(&id), "{id} missing: {out}");
    }
}

#[test]
fn train_help_shows_the_defaults() {
    let s = Scratch::new("train_cli", "help");
    let o = run(&s, &["train", "--help"]);
    assert!(o.status.success());
    let help = String::from_utf8(o.stdout).unwrap();
    // The text of option `flag` up to the next option.
    let section = |flag: &str| -> String {
        let start = help.find(&format!("      {flag} ")).unwrap_or_else(|| panic!("{flag} not in help:\n{help}"));
        let rest = &help[start + flag.len() + 6..];
        rest[..rest.find("\n      --").unwrap_or(rest.len())].to_string()
    };
    for (flag, default) in [
        ("--k", "[default: 10]"),
        ("--env", "[default: Hopper-v5]"),
        ("--total-steps", "[default: 1000000]"),
        ("--num-envs", "[default: 1]"),
        ("--batch-size", "[default: 256]"),
        ("--lr", "[default: 0.0003]"),
        ("--gamma", "[default: 0.99]"),
        ("--tau", "[default: 0.005]"),
        ("--snapshot-interval", "[default: 1000]"),
        ("--warmup-steps", "[default: 10000]"),
        ("--schedule", "[default: step]"),
    ] {
        let sec = section(flag);
        assert!(sec.contains(default), "{flag}: {default} not in {sec:?}");
    }
    assert!(section("--hidden").contains("256"), "{}", section("--hidden"));
    assert!(help.contains("--resume"));
}

/// `bench-update` with `ASAC_PROFILE` set: a setting it does not know is a one-line error before
/// anything runs; asked for device times where the backend has none (the CPU backend), it runs
/// and says so on stderr, so that a benchmark script never takes the plain rate for a profiled one.
#[test]
fn bench_update_says_when_device_times_cannot_be_had() {
    let s = Scratch::new("train_cli", "bench_profile");
    let args = ["bench-update", "--backend", "cpu", "--batch-size", "16", "--hidden", "16,16", "--k", "1"];
    let args = [&args[..], &["--steps", "2", "--reps", "1"]].concat();
    let with = |v: &str| Command::new(BIN).current_dir(&s.0).args(&args).env("ASAC_PROFILE", v).output().unwrap();
    assert_one_line_error(&with("spam"), &["ASAC_PROFILE=\"spam\" is not a setting"]);
    let o = with("span");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("gradient steps/s"));
    let notes: Vec<String> = stderr_lines(&o).into_iter().filter(|l| l.starts_with("note:")).collect();
    assert_eq!(notes.len(), 1, "{notes:?}");
    assert!(notes[0].contains("ASAC_PROFILE=span gave no device times"), "{notes:?}");
    let o = with("0");
    assert!(o.status.success() && stderr_lines(&o).iter().all(|l| !l.starts_with("note:")));
}
