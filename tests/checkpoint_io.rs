//! checkpoint.safetensors and replay.bin: round trips, atomicity, and error messages.
use std::fs;
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use asac_gpu::checkpoint::{self, CHECKPOINT_FILE, REPLAY_FILE, ReplayRef, TensorRef};
use serde_json::json;

fn tmp(tag: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("checkpoint_io-{tag}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&d);
    fs::create_dir_all(&d).unwrap();
    d
}

fn ramp(n: usize, seed: u32) -> Vec<f32> {
    (0..n).map(|i| ((i as u32).wrapping_mul(2654435761) ^ seed) as f32 * 1e-9 - 2.0).collect()
}

fn one_line_naming(e: &anyhow::Error, file: &str, what: &str) {
    let s = format!("{e:#}");
    assert!(!s.contains('\n'), "error is not one line: {s}");
    assert!(s.contains(file), "error does not name {file}: {s}");
    assert!(s.contains(what), "error does not say {what:?}: {s}");
}

#[test]
fn checkpoint_round_trips_bitwise() {
    let d = tmp("roundtrip");
    let w = ramp(17 * 256, 1);
    let b = ramp(256, 2);
    let nan_payload = f32::from_bits(0x7FC0_1234);
    let odd = vec![f32::NAN, nan_payload, f32::INFINITY, f32::NEG_INFINITY, -0.0, f32::MIN_POSITIVE / 4.0];
    let scalar = [0.2f32];
    let empty: [f32; 0] = [];
    let tensors: Vec<TensorRef> = vec![
        ("q1.l0.w", &[17, 256], &w),
        ("q1.l0.b", &[256], &b),
        ("odd", &[2, 3], &odd),
        ("log_alpha", &[], &scalar),
        ("empty", &[0, 4], &empty),
    ];
    let meta = json!({
        "config": {"env": "Hopper-v5", "k": 10, "lr": 3e-4, "hidden": [256, 256]},
        "counters": {"env_steps": checkpoint::u64_value(u64::MAX), "grad_steps": 9007199254740993u64},
        "rng": checkpoint::u64s_value(&[0x0123_4567_89AB_CDEF, u64::MAX, 0]),
        "alpha": checkpoint::f64_value(0.1 + 0.2),
    });
    let path = checkpoint::save(&d, &tensors, &meta).unwrap();
    assert_eq!(path, d.join(CHECKPOINT_FILE));
    assert!(checkpoint::exists(&d));
    let ck = checkpoint::load(&d).unwrap();
    assert_eq!(ck.meta, meta);
    assert_eq!(ck.names(), vec!["empty", "log_alpha", "odd", "q1.l0.b", "q1.l0.w"]);
    for &(name, shape, data) in &tensors {
        let got = ck.tensor(name, shape).unwrap();
        let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(got), bits(data), "tensor {name}");
    }
    ck.expect_names(&["q1.l0.w", "q1.l0.b", "odd", "log_alpha", "empty"]).unwrap();
    assert_eq!(ck.meta_u64("/counters/env_steps").unwrap(), u64::MAX);
    assert_eq!(ck.meta_u64("/counters/grad_steps").unwrap(), 9007199254740993);
    assert_eq!(ck.meta_u64s("/rng").unwrap(), vec![0x0123_4567_89AB_CDEF, u64::MAX, 0]);
    assert_eq!(ck.meta_f64("/alpha").unwrap().to_bits(), (0.1f64 + 0.2).to_bits());
    let mut out = vec![0.0; 256];
    ck.copy_into("q1.l0.b", &[256], &mut out).unwrap();
    assert_eq!(out, b);
    // A standard safetensors reader sees plain F32 tensors.
    let bytes = fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(st.tensor("q1.l0.w").unwrap().shape(), &[17, 256]);
    assert_eq!(st.tensor("q1.l0.w").unwrap().dtype(), safetensors::Dtype::F32);
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn shape_and_name_mismatches_are_clear() {
    let d = tmp("mismatch");
    let w = ramp(6, 3);
    checkpoint::save(&d, &[("pi.w", &[2, 3], &w)], &json!({})).unwrap();
    let ck = checkpoint::load(&d).unwrap();
    one_line_naming(&ck.tensor("pi.w", &[3, 3]).unwrap_err(), CHECKPOINT_FILE, "has shape [2, 3], expected [3, 3]");
    one_line_naming(&ck.tensor("pi.b", &[3]).unwrap_err(), CHECKPOINT_FILE, "no tensor 'pi.b' (it has: pi.w)");
    one_line_naming(&ck.expect_names(&["pi.b"]).unwrap_err(), CHECKPOINT_FILE, "missing: [pi.b]; unexpected: [pi.w]");
    one_line_naming(&ck.meta_u64("/counters/env_steps").unwrap_err(), CHECKPOINT_FILE, "no value at");
    let mut out = vec![0.0; 5];
    one_line_naming(&ck.copy_into("pi.w", &[2, 3], &mut out).unwrap_err(), CHECKPOINT_FILE, "destination 5");
    // Bad input to save is refused before anything is written.
    let e = checkpoint::save(&d, &[("x", &[2, 2], &w)], &json!({})).unwrap_err();
    one_line_naming(&e, CHECKPOINT_FILE, "has shape [2, 2] but 6 values");
    let e = checkpoint::save(&d, &[("x", &[6], &w), ("x", &[6], &w)], &json!({})).unwrap_err();
    one_line_naming(&e, CHECKPOINT_FILE, "given twice");
    assert_eq!(checkpoint::load(&d).unwrap().names(), vec!["pi.w"]);
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn malformed_checkpoints_give_one_line_errors() {
    let d = tmp("malformed");
    let path = d.join(CHECKPOINT_FILE);
    one_line_naming(&checkpoint::load(&d).unwrap_err(), CHECKPOINT_FILE, "file not found");

    fs::write(&path, b"this is not a checkpoint").unwrap();
    one_line_naming(&checkpoint::load(&d).unwrap_err(), CHECKPOINT_FILE, "not a valid safetensors file");

    let w = ramp(1000, 4);
    checkpoint::save(&d, &[("w", &[1000], &w)], &json!({"a": 1})).unwrap();
    let good = fs::read(&path).unwrap();
    fs::write(&path, &good[..good.len() - 10]).unwrap();
    one_line_naming(&checkpoint::load(&d).unwrap_err(), CHECKPOINT_FILE, "not a valid safetensors file");

    let mut flipped = good.clone();
    let i = flipped.len() - 100;
    flipped[i] ^= 0x40;
    fs::write(&path, &flipped).unwrap();
    one_line_naming(&checkpoint::load(&d).unwrap_err(), CHECKPOINT_FILE, "does not match its SHA-256");

    // A valid safetensors file that is not ours.
    let bytes: Vec<u8> = w.iter().flat_map(|x| x.to_le_bytes()).collect();
    let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![1000], &bytes).unwrap();
    fs::write(&path, safetensors::serialize([("w", view)], None).unwrap()).unwrap();
    one_line_naming(&checkpoint::load(&d).unwrap_err(), CHECKPOINT_FILE, "not an asac-gpu checkpoint");

    // Ours in name, but a newer version, a wrong dtype, or broken metadata JSON.
    let ours = |version: &str, meta: &str| {
        let mut m = std::collections::HashMap::new();
        m.insert("asac.format".to_string(), "asac-gpu-checkpoint".to_string());
        m.insert("asac.version".to_string(), version.to_string());
        m.insert("asac.meta".to_string(), meta.to_string());
        m
    };
    let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![1000], &bytes).unwrap();
    fs::write(&path, safetensors::serialize([("w", view)], Some(ours("2", "{}"))).unwrap()).unwrap();
    one_line_naming(
        &checkpoint::load(&d).unwrap_err(),
        CHECKPOINT_FILE,
        "format version 2, this build reads version 1",
    );
    let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![1000], &bytes).unwrap();
    fs::write(&path, safetensors::serialize([("w", view)], Some(ours("1", "{\"a\":"))).unwrap()).unwrap();
    one_line_naming(&checkpoint::load(&d).unwrap_err(), CHECKPOINT_FILE, "asac.meta metadata is not valid JSON");
    let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F64, vec![500], &bytes).unwrap();
    fs::write(&path, safetensors::serialize([("w", view)], Some(ours("1", "{}"))).unwrap()).unwrap();
    one_line_naming(&checkpoint::load(&d).unwrap_err(), CHECKPOINT_FILE, "tensor 'w' has dtype F64, expected F32");
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn failed_write_leaves_the_old_checkpoint_untouched() {
    let d = tmp("failed");
    let path = d.join(CHECKPOINT_FILE);
    let old = ramp(4096, 5);
    checkpoint::save(&d, &[("w", &[4096], &old)], &json!({"step": 100})).unwrap();
    let old_bytes = fs::read(&path).unwrap();

    // The write fails halfway (disk full, I/O error): the old file stays, no temp file stays.
    let e = checkpoint::atomic_write(&path, |w| {
        w.write_all(&old_bytes[..old_bytes.len() / 2])?;
        Err(io::Error::other("simulated disk full"))
    })
    .unwrap_err();
    assert!(format!("{e:#}").contains("simulated disk full"), "{e:#}");
    assert_eq!(fs::read(&path).unwrap(), old_bytes);
    assert_eq!(fs::read_dir(&d).unwrap().count(), 1, "temp file left behind");
    assert_eq!(checkpoint::load(&d).unwrap().meta, json!({"step": 100}));

    // A crash mid-write leaves a stale temp file: readers ignore it, the next save replaces it.
    fs::write(d.join(format!(".{CHECKPOINT_FILE}.tmp")), &old_bytes[..1000]).unwrap();
    assert_eq!(checkpoint::load(&d).unwrap().meta, json!({"step": 100}));
    let new = ramp(4096, 6);
    checkpoint::save(&d, &[("w", &[4096], &new)], &json!({"step": 200})).unwrap();
    let ck = checkpoint::load(&d).unwrap();
    assert_eq!((ck.meta.clone(), ck.tensor("w", &[4096]).unwrap()), (json!({"step": 200}), &new[..]));
    assert_eq!(fs::read_dir(&d).unwrap().count(), 1);
    fs::remove_dir_all(&d).unwrap();
}

const CHILD_ENV: &str = "ASAC_CHECKPOINT_CRASH_CHILD";
const CHILD_N: usize = 1 << 21; // 8 MiB of f32 per checkpoint: each save takes a while

/// Run only as the child of `killed_writer_never_leaves_a_torn_checkpoint`: saves checkpoints
/// with tensor values and metadata both equal to 1, 2, 3, ... until it is killed.
#[test]
#[ignore = "child process of killed_writer_never_leaves_a_torn_checkpoint"]
fn crash_child_writer() {
    let dir = PathBuf::from(std::env::var(CHILD_ENV).expect("run by killed_writer_never_leaves_a_torn_checkpoint"));
    for v in 1u64.. {
        let data = vec![v as f32; CHILD_N];
        checkpoint::save(&dir, &[("w", &[CHILD_N], &data)], &json!({"v": v})).unwrap();
    }
}

#[test]
fn killed_writer_never_leaves_a_torn_checkpoint() {
    let d = tmp("killed");
    let zero = vec![0.0f32; CHILD_N];
    checkpoint::save(&d, &[("w", &[CHILD_N], &zero)], &json!({"v": 0})).unwrap();
    let mut last_seen = 0;
    for (round, ms) in [40u64, 95, 150, 230, 900].into_iter().enumerate() {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args(["--ignored", "--exact", "crash_child_writer", "--test-threads=1"])
            .env(CHILD_ENV, &d)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(ms));
        child.kill().unwrap(); // SIGKILL: no unwinding, no cleanup
        child.wait().unwrap();
        let ck = checkpoint::load(&d).unwrap_or_else(|e| panic!("round {round}: torn checkpoint: {e:#}"));
        let v = ck.meta_u64("/v").unwrap();
        let w = ck.tensor("w", &[CHILD_N]).unwrap();
        assert!(w.iter().all(|&x| x == v as f32), "round {round}: data of two different saves");
        last_seen = last_seen.max(v);
    }
    eprintln!("killed_writer: last complete save seen: v = {last_seen}");
    assert!(last_seen >= 1, "the child never completed a save: it did not run, nothing was tested");
    fs::remove_dir_all(&d).unwrap();
}

struct Ring {
    o: usize,
    a: usize,
    cap: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    rew: Vec<f32>,
    next_obs: Vec<f32>,
    done: Vec<f32>,
}

impl Ring {
    fn new(o: usize, a: usize, cap: usize) -> Self {
        Ring {
            o,
            a,
            cap,
            obs: ramp(cap * o, 10),
            act: ramp(cap * a, 11),
            rew: ramp(cap, 12),
            next_obs: ramp(cap * o, 13),
            done: (0..cap).map(|i| (i % 7 == 0) as u8 as f32).collect(),
        }
    }
    fn view(&self, size: u64, cursor: u64) -> ReplayRef<'_> {
        ReplayRef {
            obs_dim: self.o,
            act_dim: self.a,
            capacity: self.cap as u64,
            size,
            cursor,
            obs: &self.obs,
            act: &self.act,
            rew: &self.rew,
            next_obs: &self.next_obs,
            done: &self.done,
        }
    }
}

#[test]
fn replay_round_trips_and_matches_the_documented_layout() {
    let d = tmp("replay");
    let (o, a, cap) = (11usize, 3usize, 1000usize);
    let mut ring = Ring::new(o, a, cap);
    ring.rew[5] = f32::NAN;
    // Full ring, wrapped (cursor in the middle): every row is stored.
    let path = checkpoint::save_replay(&d, &ring.view(cap as u64, 437)).unwrap();
    assert_eq!(path, d.join(REPLAY_FILE));
    let got = checkpoint::load_replay(&d).unwrap();
    assert_eq!((got.obs_dim, got.act_dim, got.capacity, got.size, got.cursor), (o, a, cap as u64, cap as u64, 437));
    let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&got.obs), bits(&ring.obs));
    assert_eq!(bits(&got.act), bits(&ring.act));
    assert_eq!(bits(&got.rew), bits(&ring.rew));
    assert_eq!(bits(&got.next_obs), bits(&ring.next_obs));
    assert_eq!(bits(&got.done), bits(&ring.done));
    got.check_layout(o, a, cap as u64).unwrap();
    let e = got.check_layout(o, a + 1, cap as u64).unwrap_err().to_string();
    assert!(e.contains("act_dim 3") && e.contains("needs 11, 4, 1000"), "{e}");

    // The bytes are the documented layout.
    let bytes = fs::read(&path).unwrap();
    let n = cap;
    assert_eq!(bytes.len() as u64, checkpoint::replay_file_len(o, a, n as u64).unwrap());
    assert_eq!(bytes.len(), 48 + 4 * n * (2 * o + a + 2) + 32);
    assert_eq!(&bytes[..8], b"ASACRPLY");
    let u32_at = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
    let u64_at = |i: usize| u64::from_le_bytes(bytes[i..i + 8].try_into().unwrap());
    assert_eq!((u32_at(8), u32_at(12), u32_at(16), u32_at(20)), (1, o as u32, a as u32, 0));
    assert_eq!((u64_at(24), u64_at(32), u64_at(40)), (cap as u64, n as u64, 437));
    let f32_at = |i: usize| f32::from_le_bytes(bytes[i..i + 4].try_into().unwrap());
    let act0 = 48 + 4 * n * o;
    let rew0 = act0 + 4 * n * a;
    let next0 = rew0 + 4 * n;
    let done0 = next0 + 4 * n * o;
    assert_eq!(f32_at(48 + 4 * (7 * o + 2)), ring.obs[7 * o + 2]);
    assert_eq!(f32_at(act0 + 4 * (9 * a + 1)), ring.act[9 * a + 1]);
    assert_eq!(f32_at(rew0 + 4 * 999), ring.rew[999]);
    assert_eq!(f32_at(next0), ring.next_obs[0]);
    assert_eq!(f32_at(done0 + 4 * 14), 1.0);
    use sha2::Digest;
    assert_eq!(&bytes[bytes.len() - 32..], sha2::Sha256::digest(&bytes[..bytes.len() - 32]).as_slice());

    // Partly filled: only `size` rows are stored, from ring-sized or size-sized slices alike.
    checkpoint::save_replay(&d, &ring.view(250, 250)).unwrap();
    let part = checkpoint::load_replay(&d).unwrap();
    assert_eq!((part.size, part.cursor, part.obs.len(), part.done.len()), (250, 250, 250 * o, 250));
    assert_eq!(bits(&part.obs), bits(&ring.obs[..250 * o]));
    checkpoint::save_replay(&d, &part.as_ref()).unwrap();
    let again = checkpoint::load_replay(&d).unwrap();
    assert!(again.rew[5].is_nan());
    let key = |r: &checkpoint::ReplayData| {
        let arrays = [&r.obs, &r.act, &r.rew, &r.next_obs, &r.done].map(|a| bits(a));
        (r.obs_dim, r.act_dim, r.capacity, r.size, r.cursor, arrays)
    };
    assert!(key(&again) == key(&part), "re-saved buffer differs");
    // Empty buffer.
    checkpoint::save_replay(&d, &ring.view(0, 0)).unwrap();
    assert_eq!(checkpoint::load_replay(&d).unwrap().size, 0);
    fs::remove_dir_all(&d).unwrap();
}

#[test]
fn replay_errors_are_one_line_and_keep_the_old_file() {
    let d = tmp("replay-err");
    let path = d.join(REPLAY_FILE);
    one_line_naming(&checkpoint::load_replay(&d).unwrap_err(), REPLAY_FILE, "file not found");
    let ring = Ring::new(4, 2, 64);
    checkpoint::save_replay(&d, &ring.view(64, 3)).unwrap();
    let good = fs::read(&path).unwrap();

    // Invalid buffers are refused before writing; the old file stays.
    let mut v = ring.view(64, 3);
    v.act = &ring.act[..10];
    one_line_naming(&checkpoint::save_replay(&d, &v).unwrap_err(), REPLAY_FILE, "act has 10 values");
    one_line_naming(&checkpoint::save_replay(&d, &ring.view(64, 64)).unwrap_err(), REPLAY_FILE, "cursor < capacity");
    one_line_naming(&checkpoint::save_replay(&d, &ring.view(65, 3)).unwrap_err(), REPLAY_FILE, "size <= capacity");
    let e = checkpoint::atomic_write(&path, |w| {
        w.write_all(&good[..100])?;
        Err(io::Error::other("simulated I/O error"))
    });
    assert!(e.is_err());
    assert_eq!(fs::read(&path).unwrap(), good);
    assert_eq!(fs::read_dir(&d).unwrap().count(), 1);

    let cases: Vec<(Vec<u8>, &str)> = vec![
        (good[..20].to_vec(), "shorter than the 48-byte header"),
        ([b"NOTMAGIC".as_slice(), &good[8..]].concat(), "bad magic"),
        (
            [&good[..8], &2u32.to_le_bytes(), &good[12..]].concat(),
            "replay format version 2, this build reads version 1",
        ),
        ([&good[..32], &100u64.to_le_bytes(), &good[40..]].concat(), "malformed replay header"),
        ([&good[..32], &10u64.to_le_bytes(), &good[40..]].concat(), "its header implies"),
        (good[..good.len() - 1].to_vec(), "truncated or corrupt"),
        (
            {
                let mut b = good.clone();
                b[300] ^= 1;
                b
            },
            "do not match the SHA-256 trailer",
        ),
    ];
    for (bytes, what) in cases {
        fs::write(&path, &bytes).unwrap();
        one_line_naming(&checkpoint::load_replay(&d).unwrap_err(), REPLAY_FILE, what);
    }
    fs::remove_dir_all(&d).unwrap();
}
