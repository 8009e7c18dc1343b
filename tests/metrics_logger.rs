//! The text sinks of `metrics::Logger`: exact formats, round trips, and resume truncation.
use std::fs;
use std::path::{Path, PathBuf};

use asac_gpu::metrics::{self, Logger, LoggerOptions, Scalar};

fn tmp(tag: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("metrics_logger-{tag}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&d);
    d
}

fn read(p: &Path) -> String {
    fs::read_to_string(p).unwrap()
}

#[test]
fn text_formats_are_exact() {
    let d = tmp("formats");
    let mut lg = Logger::open(&d, None, &LoggerOptions { tensorboard: false }).unwrap();
    lg.log(0, metrics::LOSS_Q, 0.1).unwrap();
    lg.log(0, metrics::ALPHA, f64::NAN).unwrap();
    lg.log(1, "odd,name \"q\"", f64::INFINITY).unwrap();
    lg.log(1, metrics::LOSS_PI, f64::NEG_INFINITY).unwrap();
    lg.log(2, metrics::Q_MEAN, -0.0).unwrap();
    lg.log(2, metrics::EPISODIC_LENGTH, 1000.0).unwrap();
    lg.log(3, metrics::TARGET_MEAN, 1e-7).unwrap();
    lg.log(3, metrics::EPISODIC_RETURN, 1e300).unwrap();
    lg.log_f32(4, metrics::LOSS_V, 0.1f32).unwrap();
    lg.log(u64::MAX, metrics::EVAL_RETURN_MEAN, -1234.5).unwrap();
    lg.log(5, metrics::ENV_SPS, 12345.5).unwrap();
    lg.log(5, metrics::GRAD_SPS, f64::NAN).unwrap();
    lg.flush().unwrap();
    assert_eq!(lg.event_file(), None);
    drop(lg);
    assert_eq!(
        read(&d.join(metrics::SCALARS_CSV)),
        "step,name,value\n\
         0,losses/q,0.1\n\
         0,stats/alpha,NaN\n\
         1,\"odd,name \"\"q\"\"\",inf\n\
         1,losses/pi,-inf\n\
         2,stats/q_mean,-0.0\n\
         2,charts/episodic_length,1000.0\n\
         3,stats/target_mean,1e-7\n\
         3,charts/episodic_return,1e300\n\
         4,losses/v,0.1\n\
         18446744073709551615,eval/return_mean,-1234.5\n"
    );
    assert_eq!(
        read(&d.join(metrics::SCALARS_JSONL)),
        "{\"step\":0,\"name\":\"losses/q\",\"value\":0.1}\n\
         {\"step\":0,\"name\":\"stats/alpha\",\"value\":\"NaN\"}\n\
         {\"step\":1,\"name\":\"odd,name \\\"q\\\"\",\"value\":\"inf\"}\n\
         {\"step\":1,\"name\":\"losses/pi\",\"value\":\"-inf\"}\n\
         {\"step\":2,\"name\":\"stats/q_mean\",\"value\":-0.0}\n\
         {\"step\":2,\"name\":\"charts/episodic_length\",\"value\":1000.0}\n\
         {\"step\":3,\"name\":\"stats/target_mean\",\"value\":1e-7}\n\
         {\"step\":3,\"name\":\"charts/episodic_return\",\"value\":1e300}\n\
         {\"step\":4,\"name\":\"losses/v\",\"value\":0.1}\n\
         {\"step\":18446744073709551615,\"name\":\"eval/return_mean\",\"value\":-1234.5}\n"
    );
    assert_eq!(read(&d.join(metrics::PERF_CSV)), "step,name,value\n5,perf/env_sps,12345.5\n5,perf/grad_sps,NaN\n");
    // Every line is valid JSON for a standard parser.
    for line in read(&d.join(metrics::SCALARS_JSONL)).lines() {
        serde_json::from_str::<serde_json::Value>(line).unwrap();
    }
    fs::remove_dir_all(&d).unwrap();
}

/// A deterministic stream of f64 bit patterns covering normals, subnormals, huge and tiny.
fn values(n: usize) -> Vec<f64> {
    let mut s = 0x9E37_79B9_7F4A_7C15u64;
    let mut out = vec![0.0, -0.0, 0.1 + 0.2, f64::MIN_POSITIVE, 5e-324, f64::MAX, f64::MIN, 1.0 / 3.0];
    while out.len() < n {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let v = f64::from_bits(s ^ (s >> 29));
        if v.is_finite() {
            out.push(v);
        }
    }
    out
}

#[test]
fn values_round_trip_bitwise_through_csv_and_jsonl() {
    let d = tmp("roundtrip");
    let vals = values(2000);
    let mut lg = Logger::open(&d, None, &LoggerOptions { tensorboard: false }).unwrap();
    for (i, &v) in vals.iter().enumerate() {
        lg.log(i as u64, metrics::LOSS_Q, v).unwrap();
    }
    lg.log(9999, metrics::LOSS_V, f64::NAN).unwrap();
    drop(lg);
    for got in [
        metrics::read_csv(&d.join(metrics::SCALARS_CSV)).unwrap(),
        metrics::read_jsonl(&d.join(metrics::SCALARS_JSONL)).unwrap(),
    ] {
        assert_eq!(got.len(), vals.len() + 1);
        for (i, (s, &v)) in got.iter().zip(&vals).enumerate() {
            assert_eq!((s.step, s.name.as_str()), (i as u64, metrics::LOSS_Q));
            assert_eq!(s.value.to_bits(), v.to_bits(), "value {v:?} at line {i}");
        }
        let last = got.last().unwrap();
        assert_eq!((last.step, last.name.as_str()), (9999, metrics::LOSS_V));
        assert!(last.value.is_nan());
    }
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn create_refuses_existing_logs_and_bad_names() {
    let d = tmp("refuse");
    let mut lg = Logger::create(&d).unwrap();
    lg.log(1, metrics::LOSS_Q, 1.0).unwrap();
    assert!(lg.log(1, "", 1.0).unwrap_err().to_string().contains("empty metric name"));
    assert!(lg.log(1, "a\nb", 1.0).unwrap_err().to_string().contains("control character"));
    drop(lg);
    let before = read(&d.join(metrics::SCALARS_CSV));
    let e = Logger::create(&d).err().expect("second create must fail").to_string();
    assert!(e.contains("scalars.csv already exists"), "{e}");
    assert_eq!(read(&d.join(metrics::SCALARS_CSV)), before);
    fs::remove_dir_all(&d).unwrap();
}

/// Metrics of one training step: deterministic ones, plus a wall-clock one that differs per
/// session.
fn log_step(lg: &mut Logger, step: u64, session: u32) {
    let x = step as f64;
    lg.log(step, metrics::LOSS_Q, 1.0 / (x + 1.0)).unwrap();
    lg.log(step, metrics::ALPHA, 0.2 * 0.99f64.powf(x)).unwrap();
    if step.is_multiple_of(3) {
        lg.log(step, metrics::EPISODIC_RETURN, x * 10.5 - 7.0).unwrap();
    }
    lg.log(step, metrics::ENV_SPS, 1000.0 + session as f64 + x).unwrap();
}

#[test]
fn resume_truncates_to_the_checkpoint_step() {
    let opts = LoggerOptions { tensorboard: false };
    // Uninterrupted run: steps 1..=10.
    let a = tmp("resume-a");
    let mut lg = Logger::open(&a, None, &opts).unwrap();
    for s in 1..=10 {
        log_step(&mut lg, s, 0);
    }
    drop(lg);
    // Interrupted run: checkpoint after step 6, crash during step 8 (a torn last line).
    let b = tmp("resume-b");
    let mut lg = Logger::open(&b, None, &opts).unwrap();
    for s in 1..=7 {
        log_step(&mut lg, s, 0);
    }
    lg.sync().unwrap();
    drop(lg);
    for f in [metrics::SCALARS_CSV, metrics::SCALARS_JSONL, metrics::PERF_CSV] {
        use std::io::Write;
        fs::OpenOptions::new().append(true).open(b.join(f)).unwrap().write_all(b"8,losses/q,0.11").unwrap();
    }
    let mut lg = Logger::open(&b, Some(6), &opts).unwrap();
    // Truncation happens on open: steps 7 and the torn line are gone already.
    let csv = metrics::read_csv(&b.join(metrics::SCALARS_CSV)).unwrap();
    assert!(csv.iter().all(|s| s.step <= 6) && csv.iter().any(|s| s.step == 6));
    for s in 7..=10 {
        log_step(&mut lg, s, 1);
    }
    drop(lg);
    for f in [metrics::SCALARS_CSV, metrics::SCALARS_JSONL] {
        assert_eq!(fs::read(a.join(f)).unwrap(), fs::read(b.join(f)).unwrap(), "{f} differs after resume");
    }
    // perf.csv: same steps and names, values from the session that logged them.
    let pa = metrics::read_csv(&a.join(metrics::PERF_CSV)).unwrap();
    let pb = metrics::read_csv(&b.join(metrics::PERF_CSV)).unwrap();
    let key = |v: &[Scalar]| v.iter().map(|s| (s.step, s.name.clone())).collect::<Vec<_>>();
    assert_eq!(key(&pa), key(&pb));
    for s in &pb {
        let session = if s.step <= 6 { 0.0 } else { 1.0 };
        assert_eq!(s.value, 1000.0 + session + s.step as f64);
    }
    // Resuming again at the same step changes nothing.
    let before = fs::read(b.join(metrics::SCALARS_CSV)).unwrap();
    drop(Logger::open(&b, Some(10), &opts).unwrap());
    assert_eq!(fs::read(b.join(metrics::SCALARS_CSV)).unwrap(), before);
    fs::remove_dir_all(&a).unwrap();
    fs::remove_dir_all(&b).unwrap();
}

#[test]
fn resume_creates_missing_files_and_reports_malformed_lines() {
    let opts = LoggerOptions { tensorboard: false };
    let d = tmp("resume-missing");
    let mut lg = Logger::open(&d, Some(100), &opts).unwrap();
    lg.log(101, metrics::LOSS_Q, 2.0).unwrap();
    drop(lg);
    assert_eq!(read(&d.join(metrics::SCALARS_CSV)), "step,name,value\n101,losses/q,2.0\n");
    assert_eq!(read(&d.join(metrics::PERF_CSV)), "step,name,value\n");

    fs::write(d.join(metrics::SCALARS_CSV), "step,name,value\n1,losses/q,1.0\nzz,losses/q,1.0\n").unwrap();
    let e = Logger::open(&d, Some(5), &opts).err().expect("malformed line").to_string();
    assert!(e.contains("scalars.csv:3") && e.contains("bad step"), "{e}");
    assert!(!e.contains('\n'));

    fs::write(d.join(metrics::SCALARS_CSV), "time,value\n").unwrap();
    let e = Logger::open(&d, Some(5), &opts).err().expect("bad header").to_string();
    assert!(e.contains("scalars.csv") && e.contains("expected the header"), "{e}");

    fs::write(d.join(metrics::SCALARS_CSV), "step,name,value\n").unwrap();
    fs::write(d.join(metrics::SCALARS_JSONL), "{\"step\":1,\"name\":\"x\",\"value\":1.0}\n{\"step\":2,\n").unwrap();
    // The torn JSON line has a newline, so it is a malformed line, not a torn write.
    let e = Logger::open(&d, Some(5), &opts).err().expect("bad json").to_string();
    assert!(e.contains("scalars.jsonl:2") && e.contains("bad JSON"), "{e}");
    fs::remove_dir_all(&d).unwrap();
}
