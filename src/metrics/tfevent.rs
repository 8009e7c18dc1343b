//! TensorBoard event files, written without TensorFlow or a protobuf library.
//!
//! # File format
//!
//! An event file (`events.out.tfevents.<unix seconds>.<host>`, TensorBoard picks up any file
//! whose name contains `tfevents`) is a sequence of TFRecord records, each framed as
//!
//! ```text
//! u64 LE   length of data
//! u32 LE   masked_crc32c(the 8 length bytes)
//! [u8]     data: one serialized `tensorflow.Event` protobuf message
//! u32 LE   masked_crc32c(data)
//! ```
//!
//! with `masked_crc32c(x) = rotate_right(crc32c(x), 15) + 0xa282ead8` (wrapping) and crc32c
//! the Castagnoli CRC (polynomial 0x1EDC6F41, reflected 0x82F63B78), as TensorFlow's
//! `tensorflow/core/lib/hash/crc32c.h` defines it.
//!
//! The messages written here use these fields of `tensorflow/core/util/event.proto` and
//! `tensorflow/core/framework/summary.proto` (protobuf field number, wire type):
//!
//! ```text
//! Event      { double wall_time = 1 (fixed64); int64 step = 2 (varint);
//!              string file_version = 3; Summary summary = 5; SessionLog session_log = 7; }
//! Summary    { repeated Value value = 1; }
//! Value      { string tag = 1; float simple_value = 2 (fixed32); }
//! SessionLog { SessionStatus status = 1 (varint, START = 1); }
//! ```
//!
//! The first record of every file is `Event{wall_time, file_version: "brain.Event:2"}`.
//! A file opened for a resumed run then carries `Event{step: s, session_log: {status: START}}`:
//! TensorBoard's loader drops every event with step >= s read before it (TensorFlow's
//! restart convention), so the steps an interrupted run logged after its last checkpoint do not
//! show twice. Each scalar is its own `Event{wall_time, step, summary{value{tag, simple_value}}}`.
//! Scalars are stored as `f32` (the only scalar type of the `simple_value` field); NaN and
//! infinities are stored as such.
use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use anyhow::{Context, Result, bail};

/// `file_version` of the first event of each file (what TensorFlow and TensorBoard write).
pub const FILE_VERSION: &str = "brain.Event:2";

/// `SessionLog.SessionStatus.START` of `event.proto`.
const SESSION_START: u64 = 1;

const CRC32C_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 { (c >> 1) ^ 0x82F6_3B78 } else { c >> 1 };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

/// CRC-32C (Castagnoli) of `data`; `crc32c(b"123456789") == 0xE306_9283`.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc = CRC32C_TABLE[((crc ^ b as u32) & 0xFF) as usize] ^ (crc >> 8);
    }
    !crc
}

/// The masked CRC that TFRecord framing stores (see the module docs).
pub fn masked_crc32c(data: &[u8]) -> u32 {
    crc32c(data).rotate_right(15).wrapping_add(0xA282_EAD8)
}

/// Frames one record: length, masked CRC of the length, data, masked CRC of the data.
pub fn frame_record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    out
}

/// Splits a TFRecord byte stream into its records, checking both CRCs of each.
pub fn read_records(bytes: &[u8]) -> Result<Vec<&[u8]>> {
    let mut out = Vec::new();
    let mut pos = 0usize;
    while pos < bytes.len() {
        let rest = &bytes[pos..];
        if rest.len() < 12 {
            bail!("record {} at byte {pos}: truncated header ({} bytes)", out.len(), rest.len());
        }
        let len_bytes = &rest[..8];
        let len = u64::from_le_bytes(len_bytes.try_into().unwrap());
        let crc = u32::from_le_bytes(rest[8..12].try_into().unwrap());
        if crc != masked_crc32c(len_bytes) {
            bail!("record {} at byte {pos}: length CRC mismatch", out.len());
        }
        let len = usize::try_from(len).context("record length overflows usize")?;
        let end = 12usize.checked_add(len).and_then(|e| e.checked_add(4));
        let Some(end) = end.filter(|&e| e <= rest.len()) else {
            bail!("record {} at byte {pos}: truncated data (length {len})", out.len());
        };
        let data = &rest[12..12 + len];
        let crc = u32::from_le_bytes(rest[12 + len..end].try_into().unwrap());
        if crc != masked_crc32c(data) {
            bail!("record {} at byte {pos}: data CRC mismatch", out.len());
        }
        out.push(data);
        pos += end;
    }
    Ok(out)
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_key(out: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(out, ((field as u64) << 3) | wire as u64);
}

fn put_bytes(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_key(out, field, 2);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

fn event_header(wall_time: f64, step: Option<u64>) -> Vec<u8> {
    let mut ev = Vec::with_capacity(64);
    put_key(&mut ev, 1, 1);
    ev.extend_from_slice(&wall_time.to_le_bytes());
    if let Some(step) = step {
        put_key(&mut ev, 2, 0);
        put_varint(&mut ev, step);
    }
    ev
}

/// `Event{wall_time, file_version: "brain.Event:2"}`.
pub fn encode_file_version_event(wall_time: f64) -> Vec<u8> {
    let mut ev = event_header(wall_time, None);
    put_bytes(&mut ev, 3, FILE_VERSION.as_bytes());
    ev
}

/// `Event{wall_time, step, summary{value{tag, simple_value}}}`.
pub fn encode_scalar_event(wall_time: f64, step: u64, tag: &str, value: f32) -> Vec<u8> {
    let mut val = Vec::with_capacity(tag.len() + 8);
    put_bytes(&mut val, 1, tag.as_bytes());
    put_key(&mut val, 2, 5);
    val.extend_from_slice(&value.to_le_bytes());
    let mut summary = Vec::with_capacity(val.len() + 4);
    put_bytes(&mut summary, 1, &val);
    let mut ev = event_header(wall_time, Some(step));
    put_bytes(&mut ev, 5, &summary);
    ev
}

/// `Event{wall_time, step, session_log{status: START}}`: marks a restart at `step`.
pub fn encode_session_start_event(wall_time: f64, step: u64) -> Vec<u8> {
    let mut log = Vec::with_capacity(2);
    put_key(&mut log, 1, 0);
    put_varint(&mut log, SESSION_START);
    let mut ev = event_header(wall_time, Some(step));
    put_bytes(&mut ev, 7, &log);
    ev
}

/// Seconds since the Unix epoch, as TensorBoard's `wall_time`.
pub fn wall_time_now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

/// The host name for event file names (`/proc/sys/kernel/hostname`, then `$HOSTNAME`, then
/// `localhost`), restricted to `[A-Za-z0-9._-]`.
pub fn host_name() -> String {
    let raw = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_default();
    let clean: String = raw
        .trim()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '.' || c == '-' || c == '_' { c } else { '_' })
        .collect();
    if clean.is_empty() { "localhost".to_string() } else { clean }
}

/// Appends events to one TensorBoard event file.
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    /// Creates a new event file `events.out.tfevents.<secs>.<host>` in `dir` (a `.1`, `.2`, ...
    /// suffix when that name is taken, never overwriting) and writes the `file_version` event.
    pub fn create(dir: &Path) -> Result<Self> {
        let wall = wall_time_now();
        let base = format!("events.out.tfevents.{:010}.{}", wall as u64, host_name());
        let mut n = 0u32;
        let (path, file) = loop {
            let name = if n == 0 { base.clone() } else { format!("{base}.{n}") };
            let path = dir.join(name);
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(f) => break (path, f),
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists && n < 10_000 => n += 1,
                Err(e) => return Err(e).with_context(|| format!("creating {}", path.display())),
            }
        };
        let mut w = EventWriter { path, out: BufWriter::new(file) };
        w.write_event(&encode_file_version_event(wall))?;
        Ok(w)
    }

    /// Path of the file written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one serialized `Event`, framed.
    pub fn write_event(&mut self, event: &[u8]) -> Result<()> {
        self.out.write_all(&frame_record(event)).with_context(|| format!("writing {}", self.path.display()))
    }

    /// Appends a scalar event.
    pub fn write_scalar(&mut self, wall_time: f64, step: u64, tag: &str, value: f32) -> Result<()> {
        self.write_event(&encode_scalar_event(wall_time, step, tag, value))
    }

    /// Appends a restart marker: TensorBoard drops earlier-read events with step >= `step`.
    pub fn write_session_start(&mut self, wall_time: f64, step: u64) -> Result<()> {
        self.write_event(&encode_session_start_event(wall_time, step))
    }

    /// Hands buffered records to the OS.
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().with_context(|| format!("flushing {}", self.path.display()))
    }

    /// Flushes and fsyncs.
    pub fn sync(&mut self) -> Result<()> {
        self.flush()?;
        self.out.get_ref().sync_data().with_context(|| format!("syncing {}", self.path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_check_values() {
        // The standard check value and the iSCSI test vectors of RFC 3720 §B.4.
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
        assert_eq!(crc32c(&[0u8; 32]), 0x8A91_36AA);
        assert_eq!(crc32c(&[0xFFu8; 32]), 0x62A8_AB43);
        let inc: Vec<u8> = (0u8..32).collect();
        assert_eq!(crc32c(&inc), 0x46DD_794E);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn masked_crc_matches_tensorflow() {
        // Mask definition of tensorflow/core/lib/hash/crc32c.h applied to the check value.
        let c = 0xE306_9283u32;
        assert_eq!(masked_crc32c(b"123456789"), c.rotate_right(15).wrapping_add(0xa282ead8));
    }

    #[test]
    fn varint_encoding() {
        let mut v = Vec::new();
        put_varint(&mut v, 0);
        put_varint(&mut v, 1);
        put_varint(&mut v, 300);
        put_varint(&mut v, u64::MAX);
        assert_eq!(&v[..4], &[0x00, 0x01, 0xAC, 0x02]);
        assert_eq!(v.len(), 4 + 10);
        assert_eq!(v[v.len() - 1], 0x01);
    }

    #[test]
    fn scalar_event_bytes() {
        let ev = encode_scalar_event(1.5, 300, "a", 2.0);
        let mut want = vec![0x09];
        want.extend_from_slice(&1.5f64.to_le_bytes());
        want.extend_from_slice(&[0x10, 0xAC, 0x02]);
        // summary (field 5): value (field 1): tag "a" (field 1), simple_value (field 2, fixed32)
        want.extend_from_slice(&[0x2A, 10, 0x0A, 8, 0x0A, 1, b'a', 0x15]);
        want.extend_from_slice(&2.0f32.to_le_bytes());
        assert_eq!(ev, want);
    }

    #[test]
    fn records_round_trip_and_detect_corruption() {
        let a = encode_file_version_event(1.0);
        let b = encode_scalar_event(2.0, 7, "losses/q", f32::NAN);
        let mut bytes = frame_record(&a);
        bytes.extend(frame_record(&b));
        let recs = read_records(&bytes).unwrap();
        assert_eq!(recs, vec![&a[..], &b[..]]);
        let mut bad = bytes.clone();
        let last = bad.len() - 6;
        bad[last] ^= 1;
        assert!(read_records(&bad).unwrap_err().to_string().contains("data CRC mismatch"));
        assert!(read_records(&bytes[..bytes.len() - 1]).unwrap_err().to_string().contains("truncated"));
    }
}
