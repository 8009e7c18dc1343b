//! Checkpoint and replay-buffer files of a run directory, written atomically.
//!
//! # Atomic writes
//!
//! Every file here is written by [`atomic_write`]: the bytes go to a sibling temporary file
//! `.<name>.tmp`, which is flushed and fsynced, then renamed over `<name>`, then the directory
//! is fsynced. A crash or a failed write therefore leaves either the old file or the new one,
//! never a mix; at worst a stale `.<name>.tmp` stays behind, which readers ignore and the next
//! write replaces.
//!
//! # `checkpoint.safetensors`
//!
//! A [safetensors](https://github.com/huggingface/safetensors) file (8-byte little-endian
//! header length, JSON header, raw little-endian tensor data) holding named `F32` tensors
//! (network parameters, Adam moments, target and snapshot sets, ...) and these entries of the
//! header's `__metadata__` string map:
//!
//! | key            | value                                                              |
//! |----------------|--------------------------------------------------------------------|
//! | `asac.format`  | `asac-gpu-checkpoint`                                              |
//! | `asac.version` | format version, `1`                                                |
//! | `asac.meta`    | the caller's metadata, one JSON document (config, counters, RNG states, ...) |
//! | `asac.sha256`  | hex SHA-256 over, for each tensor in name order: name, a 0 byte, the rank and each dimension as u64 LE, the data as f32 LE |
//!
//! Integers in `asac.meta` are written as decimal digits and read back as exact `u64`
//! (serde_json keeps integers integral), so counters and RNG states never pass through a float.
//! For values that must survive any JSON reader (JavaScript, jq) store them as decimal strings
//! with [`u64_value`] / [`u64s_value`]; [`meta_u64`] / [`meta_u64s`] read either form.
//! serde_json's default float parser is not guaranteed bit-exact, so an `f64` that must
//! round-trip bitwise (a learned temperature, say) should be stored with [`f64_value`]
//! (shortest round-trip text as a string) and read with [`meta_f64`].
//!
//! # `replay.bin`
//!
//! The replay buffer, slice-based (the buffer type itself lives in the learner). All integers
//! little-endian:
//!
//! | offset | size | field                                                            |
//! |--------|------|------------------------------------------------------------------|
//! | 0      | 8    | magic `ASACRPLY`                                                 |
//! | 8      | 4    | u32 format version, `1`                                          |
//! | 12     | 4    | u32 `obs_dim` (O)                                                |
//! | 16     | 4    | u32 `act_dim` (A)                                                |
//! | 20     | 4    | u32 flags, `0` (reserved)                                        |
//! | 24     | 8    | u64 `capacity`                                                   |
//! | 32     | 8    | u64 `size` (S, number of valid rows, <= capacity)               |
//! | 40     | 8    | u64 `cursor` (next row to write, < capacity)                     |
//! | 48     | 4·S·O | `obs`, f32 LE, row-major `[S][O]`                                |
//! |        | 4·S·A | `act`, f32 `[S][A]`                                             |
//! |        | 4·S   | `rew`, f32 `[S]`                                                |
//! |        | 4·S·O | `next_obs`, f32 `[S][O]`                                        |
//! |        | 4·S   | `done`, f32 `[S]` (1.0 = terminated, 0.0 otherwise)             |
//! | end−32 | 32   | SHA-256 of every preceding byte                                  |
//!
//! Only the first `size` rows of the ring are stored: while the ring is filling these are
//! the rows written so far; once it is full, `size == capacity` and all rows are. The file
//! length is therefore exactly `48 + 4·S·(2·O + A + 2) + 32`, which the reader checks before
//! allocating anything.
use std::borrow::Cow;
use std::collections::HashMap;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use safetensors::{Dtype, SafeTensors, View};
use serde_json::Value;
use sha2::{Digest, Sha256};

/// File name of the checkpoint in a run directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
/// File name of the replay buffer in a run directory.
pub const REPLAY_FILE: &str = "replay.bin";
/// Value of the `asac.format` metadata entry.
pub const FORMAT_NAME: &str = "asac-gpu-checkpoint";
/// Checkpoint format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// First 8 bytes of `replay.bin`.
pub const REPLAY_MAGIC: [u8; 8] = *b"ASACRPLY";
/// `replay.bin` format version this build writes and reads.
pub const REPLAY_VERSION: u32 = 1;
/// Length of the `replay.bin` header.
pub const REPLAY_HEADER_LEN: usize = 48;

const KEY_FORMAT: &str = "asac.format";
const KEY_VERSION: &str = "asac.version";
const KEY_META: &str = "asac.meta";
const KEY_SHA: &str = "asac.sha256";

// ---------------------------------------------------------------------------------------------
// Atomic writes

/// Removes the temporary file unless disarmed (also on panic inside the writer).
struct TmpGuard<'a>(&'a Path, bool);

impl Drop for TmpGuard<'_> {
    fn drop(&mut self) {
        if !self.1 {
            let _ = fs::remove_file(self.0);
        }
    }
}

fn tmp_path(path: &Path) -> Result<(PathBuf, PathBuf)> {
    let name =
        path.file_name().ok_or_else(|| anyhow!("{}: not a file path", path.display()))?.to_string_lossy().into_owned();
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok((dir.join(format!(".{name}.tmp")), dir))
}

fn write_tmp(tmp: &Path, write: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>) -> io::Result<()> {
    let file = OpenOptions::new().write(true).create(true).truncate(true).open(tmp)?;
    let mut w = BufWriter::with_capacity(1 << 20, file);
    write(&mut w)?;
    let file = w.into_inner().map_err(|e| e.into_error())?;
    file.sync_all()
}

fn sync_dir(dir: &Path) {
    // Makes the rename durable. Best effort: the data itself is already synced.
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Writes `path` atomically (see the module docs): `write` fills a temporary file, which
/// replaces `path` only once it is complete and on disk. If `write` fails (or panics) the
/// temporary file is removed and `path` is untouched.
pub fn atomic_write(path: &Path, write: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>) -> Result<()> {
    let (tmp, dir) = tmp_path(path)?;
    let mut guard = TmpGuard(&tmp, false);
    write_tmp(&tmp, write).map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
    fs::rename(&tmp, path).map_err(|e| anyhow!("writing {}: rename from {}: {e}", path.display(), tmp.display()))?;
    guard.1 = true;
    sync_dir(&dir);
    Ok(())
}

/// Like [`atomic_write`], but fails with `AlreadyExists` in the error chain (and writes
/// nothing) when `path` exists, also against a concurrent writer (hard link, no clobber).
pub fn atomic_write_new(path: &Path, write: impl FnOnce(&mut BufWriter<File>) -> io::Result<()>) -> Result<()> {
    if path.exists() {
        bail!("{} already exists", path.display());
    }
    let (tmp, dir) = tmp_path(path)?;
    let _guard = TmpGuard(&tmp, false); // the tmp name is always removed: the link is the file
    write_tmp(&tmp, write).map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
    match fs::hard_link(&tmp, path) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
            bail!("{} already exists", path.display())
        }
        Err(_) => {
            // File system without hard links: check-then-rename (not race-free).
            if path.exists() {
                bail!("{} already exists", path.display());
            }
            fs::rename(&tmp, path).map_err(|e| anyhow!("writing {}: {e}", path.display()))?;
        }
    }
    sync_dir(&dir);
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Metadata helpers

/// A `u64` as metadata: its decimal string (exact in any JSON reader).
pub fn u64_value(x: u64) -> Value {
    Value::String(x.to_string())
}

/// `u64`s (an RNG state, say) as an array of decimal strings.
pub fn u64s_value(xs: &[u64]) -> Value {
    Value::Array(xs.iter().map(|&x| u64_value(x)).collect())
}

/// An `f64` as metadata: its shortest round-trip text as a string (`"0.1"`, `"NaN"`, `"inf"`).
pub fn f64_value(x: f64) -> Value {
    Value::String(format!("{x:?}"))
}

fn at<'a>(meta: &'a Value, pointer: &str) -> Result<&'a Value> {
    meta.pointer(pointer).ok_or_else(|| anyhow!("metadata has no value at {pointer:?}"))
}

fn as_u64(v: &Value, pointer: &str) -> Result<u64> {
    match v {
        Value::Number(n) if n.as_u64().is_some() => Ok(n.as_u64().unwrap()),
        Value::String(s) if !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()) => {
            s.parse().map_err(|_| anyhow!("metadata value at {pointer:?} ({s:?}) overflows u64"))
        }
        other => {
            bail!("metadata value at {pointer:?} is {other}, not a u64 (integer or decimal string)")
        }
    }
}

/// The `u64` at JSON pointer `pointer` (e.g. `/counters/env_steps`): a JSON integer or a
/// decimal string.
pub fn meta_u64(meta: &Value, pointer: &str) -> Result<u64> {
    as_u64(at(meta, pointer)?, pointer)
}

/// The array of `u64` at `pointer` (each an integer or a decimal string).
pub fn meta_u64s(meta: &Value, pointer: &str) -> Result<Vec<u64>> {
    match at(meta, pointer)? {
        Value::Array(a) => a.iter().map(|v| as_u64(v, pointer)).collect(),
        other => bail!("metadata value at {pointer:?} is {other}, not an array of u64"),
    }
}

/// The `f64` at `pointer`: a string written by [`f64_value`] (exact) or a JSON number.
pub fn meta_f64(meta: &Value, pointer: &str) -> Result<f64> {
    match at(meta, pointer)? {
        Value::String(s) => s.parse().map_err(|_| anyhow!("metadata value at {pointer:?} ({s:?}) is not a number")),
        Value::Number(n) => n.as_f64().ok_or_else(|| anyhow!("metadata value at {pointer:?} is not an f64")),
        other => bail!("metadata value at {pointer:?} is {other}, not an f64"),
    }
}

// ---------------------------------------------------------------------------------------------
// Checkpoint

/// A tensor to save: name, shape, row-major data.
pub type TensorRef<'a> = (&'a str, &'a [usize], &'a [f32]);

/// A loaded tensor.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// A loaded checkpoint: tensors in name order and the caller's metadata.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    /// The file it was read from (named in errors).
    pub path: PathBuf,
    pub tensors: Vec<Tensor>,
    pub meta: Value,
}

struct F32View<'a> {
    shape: &'a [usize],
    data: &'a [f32],
}

impl View for F32View<'_> {
    fn dtype(&self) -> Dtype {
        Dtype::F32
    }
    fn shape(&self) -> &[usize] {
        self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        if cfg!(target_endian = "little") {
            Cow::Borrowed(bytemuck::cast_slice(self.data))
        } else {
            Cow::Owned(self.data.iter().flat_map(|x| x.to_le_bytes()).collect())
        }
    }
    fn data_len(&self) -> usize {
        self.data.len() * 4
    }
}

fn tensor_digest<'a>(tensors: impl Iterator<Item = (&'a str, &'a [usize], &'a [f32])>) -> String {
    let mut h = Sha256::new();
    let mut buf = Vec::with_capacity(1 << 16);
    for (name, shape, data) in tensors {
        h.update(name.as_bytes());
        h.update([0u8]);
        h.update((shape.len() as u64).to_le_bytes());
        for &d in shape {
            h.update((d as u64).to_le_bytes());
        }
        for chunk in data.chunks(1 << 14) {
            buf.clear();
            buf.extend(chunk.iter().flat_map(|x| x.to_le_bytes()));
            h.update(&buf);
        }
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// Saves `dir/checkpoint.safetensors` atomically; returns its path.
pub fn save(dir: &Path, tensors: &[TensorRef<'_>], meta: &Value) -> Result<PathBuf> {
    let path = dir.join(CHECKPOINT_FILE);
    save_file(&path, tensors, meta)?;
    Ok(path)
}

/// Saves a checkpoint to `path` atomically (see [`save`]).
pub fn save_file(path: &Path, tensors: &[TensorRef<'_>], meta: &Value) -> Result<()> {
    let mut sorted: Vec<TensorRef<'_>> = tensors.to_vec();
    sorted.sort_by(|a, b| a.0.cmp(b.0));
    for w in sorted.windows(2) {
        if w[0].0 == w[1].0 {
            bail!("checkpoint {}: tensor name '{}' given twice", path.display(), w[0].0);
        }
    }
    for &(name, shape, data) in &sorted {
        if name.is_empty() {
            bail!("checkpoint {}: empty tensor name", path.display());
        }
        let n = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        if n != Some(data.len()) {
            bail!("checkpoint {}: tensor '{name}' has shape {shape:?} but {} values", path.display(), data.len());
        }
    }
    let mut info = HashMap::new();
    info.insert(KEY_FORMAT.to_string(), FORMAT_NAME.to_string());
    info.insert(KEY_VERSION.to_string(), FORMAT_VERSION.to_string());
    info.insert(KEY_META.to_string(), serde_json::to_string(meta)?);
    info.insert(KEY_SHA.to_string(), tensor_digest(sorted.iter().copied()));
    let views = sorted.iter().map(|&(name, shape, data)| (name, F32View { shape, data }));
    let bytes = safetensors::serialize(views, Some(info))
        .map_err(|e| anyhow!("checkpoint {}: cannot serialize: {e}", path.display()))?;
    atomic_write(path, |w| w.write_all(&bytes))
}

/// Whether `dir` holds a checkpoint file.
pub fn exists(dir: &Path) -> bool {
    dir.join(CHECKPOINT_FILE).is_file()
}

/// Loads `dir/checkpoint.safetensors`.
pub fn load(dir: &Path) -> Result<Checkpoint> {
    load_file(&dir.join(CHECKPOINT_FILE))
}

/// Loads a checkpoint file. Errors are one line naming the file and what is wrong.
pub fn load_file(path: &Path) -> Result<Checkpoint> {
    let p = path.display();
    let bytes = match fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            bail!("{p}: no checkpoint (file not found)")
        }
        Err(e) => bail!("{p}: cannot read checkpoint: {e}"),
    };
    let (_, header) =
        SafeTensors::read_metadata(&bytes).map_err(|e| anyhow!("{p}: not a valid safetensors file ({e})"))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| anyhow!("{p}: not a valid safetensors file ({e})"))?;
    let empty = HashMap::new();
    let md = header.metadata().as_ref().unwrap_or(&empty);
    match md.get(KEY_FORMAT) {
        Some(f) if f == FORMAT_NAME => {}
        Some(f) => bail!("{p}: not an asac-gpu checkpoint ({KEY_FORMAT} is {f:?})"),
        None => bail!("{p}: not an asac-gpu checkpoint (no {KEY_FORMAT} metadata)"),
    }
    match md.get(KEY_VERSION).map(|v| v.parse::<u32>()) {
        Some(Ok(FORMAT_VERSION)) => {}
        Some(Ok(v)) => {
            bail!("{p}: checkpoint format version {v}, this build reads version {FORMAT_VERSION}")
        }
        _ => bail!("{p}: missing or malformed {KEY_VERSION} metadata"),
    }
    let meta_text = md.get(KEY_META).ok_or_else(|| anyhow!("{p}: no {KEY_META} metadata"))?;
    let meta: Value =
        serde_json::from_str(meta_text).map_err(|e| anyhow!("{p}: {KEY_META} metadata is not valid JSON ({e})"))?;
    let mut tensors = Vec::with_capacity(st.len());
    for (name, view) in st.iter() {
        if view.dtype() != Dtype::F32 {
            bail!("{p}: tensor '{name}' has dtype {:?}, expected F32", view.dtype());
        }
        let data = view.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
        tensors.push(Tensor { name: name.to_string(), shape: view.shape().to_vec(), data });
    }
    tensors.sort_by(|a, b| a.name.cmp(&b.name));
    let want = md.get(KEY_SHA).ok_or_else(|| anyhow!("{p}: no {KEY_SHA} metadata"))?;
    let got = tensor_digest(tensors.iter().map(|t| (t.name.as_str(), t.shape.as_slice(), t.data.as_slice())));
    if &got != want {
        bail!("{p}: tensor data does not match its SHA-256 (file corrupted)");
    }
    Ok(Checkpoint { path: path.to_path_buf(), tensors, meta })
}

impl Checkpoint {
    /// The tensor called `name`, if present.
    pub fn get(&self, name: &str) -> Option<&Tensor> {
        self.tensors.binary_search_by(|t| t.name.as_str().cmp(name)).ok().map(|i| &self.tensors[i])
    }

    /// Names of all tensors, sorted.
    pub fn names(&self) -> Vec<&str> {
        self.tensors.iter().map(|t| t.name.as_str()).collect()
    }

    fn missing(&self, name: &str) -> anyhow::Error {
        let names = self.names();
        let shown: Vec<&str> = names.iter().take(8).copied().collect();
        let more = if names.len() > 8 { format!(", ... ({} in all)", names.len()) } else { String::new() };
        anyhow!("{}: no tensor '{name}' (it has: {}{more})", self.path.display(), shown.join(", "))
    }

    /// The data of tensor `name`, checking that its shape is `shape`.
    pub fn tensor(&self, name: &str, shape: &[usize]) -> Result<&[f32]> {
        let t = self.get(name).ok_or_else(|| self.missing(name))?;
        if t.shape != shape {
            bail!("{}: tensor '{name}' has shape {:?}, expected {shape:?}", self.path.display(), t.shape);
        }
        Ok(&t.data)
    }

    /// Copies tensor `name` (checked to have `shape`) into `out` (of the matching length).
    pub fn copy_into(&self, name: &str, shape: &[usize], out: &mut [f32]) -> Result<()> {
        let d = self.tensor(name, shape)?;
        if d.len() != out.len() {
            bail!("{}: tensor '{name}' has {} values, the destination {}", self.path.display(), d.len(), out.len());
        }
        out.copy_from_slice(d);
        Ok(())
    }

    /// Checks that the checkpoint holds exactly the tensors `names` (any order).
    pub fn expect_names(&self, names: &[&str]) -> Result<()> {
        let mut want: Vec<&str> = names.to_vec();
        want.sort_unstable();
        let have = self.names();
        let missing: Vec<&str> = want.iter().filter(|n| self.get(n).is_none()).copied().collect();
        let extra: Vec<&str> = have.iter().filter(|n| want.binary_search(n).is_err()).copied().collect();
        if !missing.is_empty() || !extra.is_empty() {
            bail!(
                "{}: tensors do not match this model (missing: [{}]; unexpected: [{}])",
                self.path.display(),
                missing.join(", "),
                extra.join(", ")
            );
        }
        Ok(())
    }

    /// [`meta_u64`] on this checkpoint's metadata, errors naming the file.
    pub fn meta_u64(&self, pointer: &str) -> Result<u64> {
        meta_u64(&self.meta, pointer).map_err(|e| anyhow!("{}: {e}", self.path.display()))
    }

    /// [`meta_u64s`] on this checkpoint's metadata, errors naming the file.
    pub fn meta_u64s(&self, pointer: &str) -> Result<Vec<u64>> {
        meta_u64s(&self.meta, pointer).map_err(|e| anyhow!("{}: {e}", self.path.display()))
    }

    /// [`meta_f64`] on this checkpoint's metadata, errors naming the file.
    pub fn meta_f64(&self, pointer: &str) -> Result<f64> {
        meta_f64(&self.meta, pointer).map_err(|e| anyhow!("{}: {e}", self.path.display()))
    }
}

// ---------------------------------------------------------------------------------------------
// Replay buffer

/// A replay buffer to save, as plain slices. Each array holds either exactly `size` rows or
/// the whole ring (`capacity` rows); only the first `size` rows are written.
#[derive(Clone, Copy, Debug)]
pub struct ReplayRef<'a> {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub capacity: u64,
    pub size: u64,
    pub cursor: u64,
    pub obs: &'a [f32],
    pub act: &'a [f32],
    pub rew: &'a [f32],
    pub next_obs: &'a [f32],
    pub done: &'a [f32],
}

/// A loaded replay buffer: `size` rows of each array.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayData {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub capacity: u64,
    pub size: u64,
    pub cursor: u64,
    pub obs: Vec<f32>,
    pub act: Vec<f32>,
    pub rew: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub done: Vec<f32>,
}

impl ReplayData {
    /// Borrows it as a [`ReplayRef`] (to save it again).
    pub fn as_ref(&self) -> ReplayRef<'_> {
        ReplayRef {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            capacity: self.capacity,
            size: self.size,
            cursor: self.cursor,
            obs: &self.obs,
            act: &self.act,
            rew: &self.rew,
            next_obs: &self.next_obs,
            done: &self.done,
        }
    }

    /// Checks that the buffer fits the run resuming it.
    pub fn check_layout(&self, obs_dim: usize, act_dim: usize, capacity: u64) -> Result<()> {
        if (self.obs_dim, self.act_dim, self.capacity) != (obs_dim, act_dim, capacity) {
            bail!(
                "replay buffer has obs_dim {}, act_dim {}, capacity {}; this run needs {obs_dim}, {act_dim}, {capacity}",
                self.obs_dim,
                self.act_dim,
                self.capacity
            );
        }
        Ok(())
    }
}

/// Exact length of a `replay.bin` with these dimensions, or None on overflow.
pub fn replay_file_len(obs_dim: usize, act_dim: usize, size: u64) -> Option<u64> {
    let row = (obs_dim as u64).checked_mul(2)?.checked_add(act_dim as u64)?.checked_add(2)?.checked_mul(4)?;
    row.checked_mul(size)?.checked_add((REPLAY_HEADER_LEN + 32) as u64)
}

fn replay_rows<'a>(p: &str, name: &str, a: &'a [f32], dim: usize, r: &ReplayRef<'_>) -> Result<&'a [f32]> {
    let size = usize::try_from(r.size).map_err(|_| anyhow!("replay {p}: size overflows usize"))?;
    let cap = usize::try_from(r.capacity).ok();
    let n = size.checked_mul(dim).ok_or_else(|| anyhow!("replay {p}: size × {name} width overflows"))?;
    if a.len() != n && Some(a.len()) != cap.and_then(|c| c.checked_mul(dim)) {
        bail!("replay {p}: {name} has {} values; expected size × {dim} = {n} or capacity × {dim}", a.len());
    }
    Ok(&a[..n])
}

struct HashWriter<'a, W: Write> {
    inner: &'a mut W,
    hasher: Sha256,
}

impl<W: Write> HashWriter<'_, W> {
    fn put(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.hasher.update(bytes);
        self.inner.write_all(bytes)
    }
    fn put_f32s(&mut self, xs: &[f32]) -> io::Result<()> {
        let mut buf = Vec::with_capacity(1 << 18);
        for chunk in xs.chunks(1 << 16) {
            buf.clear();
            buf.extend(chunk.iter().flat_map(|x| x.to_le_bytes()));
            self.put(&buf)?;
        }
        Ok(())
    }
}

/// Saves `dir/replay.bin` atomically; returns its path.
pub fn save_replay(dir: &Path, r: &ReplayRef<'_>) -> Result<PathBuf> {
    let path = dir.join(REPLAY_FILE);
    write_replay_file(&path, r)?;
    Ok(path)
}

/// Writes a replay buffer to `path` atomically, in the format of the module docs.
pub fn write_replay_file(path: &Path, r: &ReplayRef<'_>) -> Result<()> {
    let p = path.display();
    let (o, a) = (r.obs_dim, r.act_dim);
    if o == 0 || a == 0 || u32::try_from(o).is_err() || u32::try_from(a).is_err() {
        bail!("replay {p}: obs_dim {o} and act_dim {a} must be in 1..=u32::MAX");
    }
    if r.capacity == 0 || r.size > r.capacity || r.cursor >= r.capacity {
        bail!(
            "replay {p}: need 0 <= size <= capacity and cursor < capacity (capacity {}, size {}, cursor {})",
            r.capacity,
            r.size,
            r.cursor
        );
    }
    replay_file_len(o, a, r.size).ok_or_else(|| anyhow!("replay {p}: size overflows"))?;
    let ps = p.to_string();
    let obs = replay_rows(&ps, "obs", r.obs, o, r)?;
    let act = replay_rows(&ps, "act", r.act, a, r)?;
    let rew = replay_rows(&ps, "rew", r.rew, 1, r)?;
    let next_obs = replay_rows(&ps, "next_obs", r.next_obs, o, r)?;
    let done = replay_rows(&ps, "done", r.done, 1, r)?;
    atomic_write(path, |w| {
        let mut h = HashWriter { inner: w, hasher: Sha256::new() };
        h.put(&REPLAY_MAGIC)?;
        h.put(&REPLAY_VERSION.to_le_bytes())?;
        h.put(&(o as u32).to_le_bytes())?;
        h.put(&(a as u32).to_le_bytes())?;
        h.put(&0u32.to_le_bytes())?;
        h.put(&r.capacity.to_le_bytes())?;
        h.put(&r.size.to_le_bytes())?;
        h.put(&r.cursor.to_le_bytes())?;
        for arr in [obs, act, rew, next_obs, done] {
            h.put_f32s(arr)?;
        }
        let digest = h.hasher.finalize();
        h.inner.write_all(&digest)
    })
}

/// Loads `dir/replay.bin`.
pub fn load_replay(dir: &Path) -> Result<ReplayData> {
    read_replay_file(&dir.join(REPLAY_FILE))
}

/// Reads a replay file. Errors are one line naming the file and what is wrong.
pub fn read_replay_file(path: &Path) -> Result<ReplayData> {
    let p = path.display();
    let file = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == io::ErrorKind::NotFound => {
            bail!("{p}: no replay buffer (file not found)")
        }
        Err(e) => bail!("{p}: cannot read replay buffer: {e}"),
    };
    let file_len = file.metadata().with_context(|| format!("{p}: stat"))?.len();
    let mut rd = BufReader::with_capacity(1 << 20, file);
    let mut hdr = [0u8; REPLAY_HEADER_LEN];
    rd.read_exact(&mut hdr)
        .map_err(|_| anyhow!("{p}: not a replay file (shorter than the {REPLAY_HEADER_LEN}-byte header)"))?;
    if hdr[..8] != REPLAY_MAGIC {
        bail!("{p}: not a replay file (bad magic {:?})", String::from_utf8_lossy(&hdr[..8]));
    }
    let u32_at = |i: usize| u32::from_le_bytes(hdr[i..i + 4].try_into().unwrap());
    let u64_at = |i: usize| u64::from_le_bytes(hdr[i..i + 8].try_into().unwrap());
    let version = u32_at(8);
    if version != REPLAY_VERSION {
        bail!("{p}: replay format version {version}, this build reads version {REPLAY_VERSION}");
    }
    let (o, a, flags) = (u32_at(12) as usize, u32_at(16) as usize, u32_at(20));
    let (capacity, size, cursor) = (u64_at(24), u64_at(32), u64_at(40));
    if flags != 0 || o == 0 || a == 0 || capacity == 0 || size > capacity || cursor >= capacity {
        bail!(
            "{p}: malformed replay header (obs_dim {o}, act_dim {a}, flags {flags}, capacity {capacity}, size {size}, cursor {cursor})"
        );
    }
    let want_len =
        replay_file_len(o, a, size).ok_or_else(|| anyhow!("{p}: malformed replay header (size overflows)"))?;
    if file_len != want_len {
        bail!("{p}: file is {file_len} bytes, its header implies {want_len} (truncated or corrupt)");
    }
    let size_us = usize::try_from(size)?;
    let mut hasher = Sha256::new();
    hasher.update(hdr);
    let mut read_f32s = |n: usize| -> Result<Vec<f32>> {
        let mut out = Vec::with_capacity(n);
        let mut buf = vec![0u8; (n * 4).min(1 << 20)];
        let mut left = n * 4;
        while left > 0 {
            let k = left.min(buf.len());
            rd.read_exact(&mut buf[..k]).map_err(|e| anyhow!("{p}: read failed: {e}"))?;
            hasher.update(&buf[..k]);
            out.extend(buf[..k].chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())));
            left -= k;
        }
        Ok(out)
    };
    let obs = read_f32s(size_us * o)?;
    let act = read_f32s(size_us * a)?;
    let rew = read_f32s(size_us)?;
    let next_obs = read_f32s(size_us * o)?;
    let done = read_f32s(size_us)?;
    let mut digest = [0u8; 32];
    rd.read_exact(&mut digest).map_err(|e| anyhow!("{p}: read failed: {e}"))?;
    if hasher.finalize().as_slice() != digest {
        bail!("{p}: contents do not match the SHA-256 trailer (file corrupted)");
    }
    Ok(ReplayData { obs_dim: o, act_dim: a, capacity, size, cursor, obs, act, rew, next_obs, done })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn tmpdir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("asac-ckpt-unit-{tag}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn meta_helpers_round_trip() {
        let meta = json!({
            "a": u64_value(u64::MAX), "b": 12345, "rng": u64s_value(&[0, 1 << 63, u64::MAX]),
            "x": f64_value(0.1 + 0.2), "nan": f64_value(f64::NAN), "bad": "12a", "neg": -3,
        });
        assert_eq!(meta_u64(&meta, "/a").unwrap(), u64::MAX);
        assert_eq!(meta_u64(&meta, "/b").unwrap(), 12345);
        assert_eq!(meta_u64s(&meta, "/rng").unwrap(), vec![0, 1 << 63, u64::MAX]);
        assert_eq!(meta_f64(&meta, "/x").unwrap().to_bits(), (0.1f64 + 0.2).to_bits());
        assert!(meta_f64(&meta, "/nan").unwrap().is_nan());
        assert!(meta_u64(&meta, "/bad").unwrap_err().to_string().contains("not a u64"));
        assert!(meta_u64(&meta, "/neg").is_err());
        assert!(meta_u64(&meta, "/missing").unwrap_err().to_string().contains("no value at"));
    }

    #[test]
    fn atomic_write_new_refuses_existing() {
        let d = tmpdir("new");
        let p = d.join("f.json");
        atomic_write_new(&p, |w| w.write_all(b"one")).unwrap();
        let e = atomic_write_new(&p, |w| w.write_all(b"two")).unwrap_err();
        assert!(e.to_string().contains("already exists"), "{e}");
        assert_eq!(fs::read(&p).unwrap(), b"one");
        assert!(!d.join(".f.json.tmp").exists());
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn atomic_write_cleans_up_after_panic() {
        let d = tmpdir("panic");
        let p = d.join("f.bin");
        atomic_write(&p, |w| w.write_all(b"old")).unwrap();
        let r = std::panic::catch_unwind(|| {
            let _ = atomic_write(&p, |w| {
                w.write_all(b"half")?;
                panic!("simulated crash inside the writer");
            });
        });
        assert!(r.is_err());
        assert_eq!(fs::read(&p).unwrap(), b"old");
        assert!(!d.join(".f.bin.tmp").exists());
        fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn replay_len_formula() {
        assert_eq!(replay_file_len(3, 2, 0), Some(80));
        assert_eq!(replay_file_len(3, 2, 10), Some(80 + 10 * 4 * 10));
        assert_eq!(replay_file_len(usize::MAX, 1, 2), None);
    }
}
