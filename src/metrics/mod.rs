//! Scalar metrics of a run: one [`Logger`] writing three sinks in the run directory.
//!
//! # Files
//!
//! - `scalars.csv`: long format, header `step,name,value`, one line per logged scalar, in
//!   logging order. `step` is a decimal `u64`; `name` is written as is unless it contains `,` or
//!   `"`, in which case it is quoted CSV-style (`"a,b"`, inner quotes doubled); `value` is Rust's
//!   shortest round-trip formatting (`{:?}` of the `f64`, or of the `f32` for
//!   [`Logger::log_f32`]): `0.1`, `1.0`, `-0.0`, `1e-7`, `1e16`, and `NaN`, `inf`, `-inf` for
//!   the non-finite values. Parsing the text gives back the exact value, so two runs that
//!   computed the same numbers write byte-identical files.
//! - `scalars.jsonl`: the same records, one JSON object a line,
//!   `{"step":10,"name":"losses/q","value":0.25}`. The value text is the same as in the CSV;
//!   non-finite values, which JSON numbers cannot hold, are the strings `"NaN"`, `"inf"`, `"-inf"`.
//! - `perf.csv`: same layout as `scalars.csv`, for the wall-clock metrics (names under
//!   [`WALL_CLOCK_PREFIXES`], i.e. `perf/*`). These never enter `scalars.csv`/`scalars.jsonl`,
//!   which therefore only hold values that are a function of the seed and the config.
//! - `events.out.tfevents.<unix seconds>.<host>`: a TensorBoard event file with every metric,
//!   `perf/*` included (format in [`tfevent`]). A new file is started each time a logger opens.
//!
//! Names may hold any characters except control characters (newlines included); an empty
//! name is an error.
//!
//! # Resuming
//!
//! [`Logger::resume_at`]`(dir, step)` continues the logs of an interrupted run whose last
//! checkpoint is at `step`: in each of the three text files it keeps the header and the lines
//! with step <= `step` (in their order), drops the others and any incomplete last line (a
//! write cut short by the crash), rewrites the file atomically, and appends from there. The
//! TensorBoard side starts a new event file whose first scalar-free event is a restart marker
//! at `step + 1`, which makes TensorBoard ignore the old files' events with larger steps.
//!
//! For this to reproduce the uninterrupted run's files exactly, the trainer must (1) log all
//! metrics of step `s` before it writes the checkpoint of step `s`, and (2) call
//! [`Logger::sync`] (or at least [`Logger::flush`]) before writing that checkpoint, so every
//! line the checkpoint covers is on disk.
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

mod names;
pub mod tfevent;

pub use names::*;
use tfevent::EventWriter;

/// Deterministic metrics, CSV.
pub const SCALARS_CSV: &str = "scalars.csv";
/// Deterministic metrics, JSON lines.
pub const SCALARS_JSONL: &str = "scalars.jsonl";
/// Wall-clock metrics (`perf/*`), CSV.
pub const PERF_CSV: &str = "perf.csv";
/// Header line of the CSV files.
pub const CSV_HEADER: &str = "step,name,value";

/// Shortest round-trip text of a value: `{:?}` (`NaN`, `inf`, `-inf` when not finite).
pub fn format_value(v: f64) -> String {
    format!("{v:?}")
}

/// Shortest round-trip text of an `f32` value.
pub fn format_value_f32(v: f32) -> String {
    format!("{v:?}")
}

fn csv_name(name: &str) -> String {
    if name.contains(',') || name.contains('"') {
        format!("\"{}\"", name.replace('"', "\"\""))
    } else {
        name.to_string()
    }
}

fn check_name(name: &str) -> Result<()> {
    if name.is_empty() {
        bail!("metrics: empty metric name");
    }
    if name.chars().any(char::is_control) {
        bail!("metrics: metric name {name:?} contains a control character");
    }
    Ok(())
}

/// One logged scalar, as read back from the files.
#[derive(Clone, Debug, PartialEq)]
pub struct Scalar {
    pub step: u64,
    pub name: String,
    pub value: f64,
}

/// Options of a [`Logger`].
#[derive(Clone, Debug)]
pub struct LoggerOptions {
    /// Write a TensorBoard event file (default true).
    pub tensorboard: bool,
}

impl Default for LoggerOptions {
    fn default() -> Self {
        LoggerOptions { tensorboard: true }
    }
}

struct Sink {
    path: PathBuf,
    out: BufWriter<File>,
}

impl Sink {
    fn write_line(&mut self, line: &str) -> Result<()> {
        self.out
            .write_all(line.as_bytes())
            .and_then(|_| self.out.write_all(b"\n"))
            .with_context(|| format!("writing {}", self.path.display()))
    }
    fn flush(&mut self) -> Result<()> {
        self.out.flush().with_context(|| format!("flushing {}", self.path.display()))
    }
    fn sync(&mut self) -> Result<()> {
        self.flush()?;
        self.out.get_ref().sync_data().with_context(|| format!("syncing {}", self.path.display()))
    }
}

/// Writes scalar metrics of one run to `scalars.csv`, `scalars.jsonl`, `perf.csv` and a
/// TensorBoard event file (see the module docs). Writes are buffered: call [`Logger::flush`]
/// at each log interval and [`Logger::sync`] before each checkpoint; dropping the logger
/// flushes too (ignoring errors).
pub struct Logger {
    dir: PathBuf,
    csv: Sink,
    jsonl: Sink,
    perf: Sink,
    tb: Option<EventWriter>,
}

impl Logger {
    /// Starts the logs of a new run in `dir` (created if missing). Errors if `dir` already has
    /// `scalars.csv`, `scalars.jsonl` or `perf.csv`.
    pub fn create(dir: &Path) -> Result<Self> {
        Self::open(dir, None, &LoggerOptions::default())
    }

    /// Continues the logs of `dir` after a checkpoint at `step` (see "Resuming" in the module
    /// docs). Missing files are created.
    pub fn resume_at(dir: &Path, step: u64) -> Result<Self> {
        Self::open(dir, Some(step), &LoggerOptions::default())
    }

    /// [`Logger::create`] (`resume == None`) or [`Logger::resume_at`] with options.
    pub fn open(dir: &Path, resume: Option<u64>, opts: &LoggerOptions) -> Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let files = [SCALARS_CSV, SCALARS_JSONL, PERF_CSV];
        match resume {
            None => {
                for f in files {
                    let p = dir.join(f);
                    if p.exists() {
                        bail!(
                            "metrics: {} already exists: this directory holds the logs of another run \
                             (resume it, or choose another run directory)",
                            p.display()
                        );
                    }
                }
            }
            Some(step) => {
                // Check all three files before rewriting any, so an error changes nothing.
                let rewrites = [
                    (dir.join(SCALARS_CSV), truncate_csv(&dir.join(SCALARS_CSV), step)?),
                    (dir.join(SCALARS_JSONL), truncate_jsonl(&dir.join(SCALARS_JSONL), step)?),
                    (dir.join(PERF_CSV), truncate_csv(&dir.join(PERF_CSV), step)?),
                ];
                for (path, text) in rewrites {
                    if let Some(text) = text {
                        crate::checkpoint::atomic_write(&path, |w| w.write_all(text.as_bytes()))?;
                    }
                }
            }
        }
        let csv = open_append(&dir.join(SCALARS_CSV), Some(CSV_HEADER))?;
        let jsonl = open_append(&dir.join(SCALARS_JSONL), None)?;
        let perf = open_append(&dir.join(PERF_CSV), Some(CSV_HEADER))?;
        let tb = if opts.tensorboard {
            let mut w = EventWriter::create(dir)?;
            if let Some(step) = resume {
                w.write_session_start(tfevent::wall_time_now(), step.saturating_add(1))?;
            }
            Some(w)
        } else {
            None
        };
        Ok(Logger { dir: dir.to_path_buf(), csv, jsonl, perf, tb })
    }

    /// The run directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The TensorBoard event file this logger writes, if any.
    pub fn event_file(&self) -> Option<&Path> {
        self.tb.as_ref().map(|t| t.path())
    }

    /// Logs `value` of metric `name` at `step`. Non-finite values are logged as such.
    pub fn log(&mut self, step: u64, name: &str, value: f64) -> Result<()> {
        self.log_text(step, name, &format_value(value), value as f32)
    }

    /// Logs an `f32` value; the text logs get the `f32`'s own shortest representation
    /// (`0.1`, not `0.10000000149011612`).
    pub fn log_f32(&mut self, step: u64, name: &str, value: f32) -> Result<()> {
        self.log_text(step, name, &format_value_f32(value), value)
    }

    /// Logs several metrics of one step.
    pub fn log_all(&mut self, step: u64, values: &[(&str, f64)]) -> Result<()> {
        for &(name, v) in values {
            self.log(step, name, v)?;
        }
        Ok(())
    }

    fn log_text(&mut self, step: u64, name: &str, text: &str, tb_value: f32) -> Result<()> {
        check_name(name)?;
        let csv_line = format!("{step},{},{text}", csv_name(name));
        if is_wall_clock(name) {
            self.perf.write_line(&csv_line)?;
        } else {
            self.csv.write_line(&csv_line)?;
            let json_value = if text.starts_with(|c: char| c.is_ascii_digit() || c == '-') && text != "-inf" {
                text.to_string()
            } else {
                format!("\"{text}\"")
            };
            let name_json = serde_json::to_string(name).expect("a str always serializes");
            self.jsonl.write_line(&format!("{{\"step\":{step},\"name\":{name_json},\"value\":{json_value}}}"))?;
        }
        if let Some(tb) = &mut self.tb {
            tb.write_scalar(tfevent::wall_time_now(), step, name, tb_value)?;
        }
        Ok(())
    }

    /// Hands everything buffered to the OS (cheap; call at each log interval).
    pub fn flush(&mut self) -> Result<()> {
        self.csv.flush()?;
        self.jsonl.flush()?;
        self.perf.flush()?;
        if let Some(tb) = &mut self.tb {
            tb.flush()?;
        }
        Ok(())
    }

    /// Flushes and fsyncs every file (call before writing a checkpoint).
    pub fn sync(&mut self) -> Result<()> {
        self.csv.sync()?;
        self.jsonl.sync()?;
        self.perf.sync()?;
        if let Some(tb) = &mut self.tb {
            tb.sync()?;
        }
        Ok(())
    }
}

fn open_append(path: &Path, header: Option<&str>) -> Result<Sink> {
    let fresh = !path.exists();
    let file = OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("opening {}", path.display()))?;
    let mut sink = Sink { path: path.to_path_buf(), out: BufWriter::new(file) };
    if fresh && let Some(h) = header {
        sink.write_line(h)?;
        sink.flush()?;
    }
    Ok(sink)
}

/// The complete lines of `path` for which `keep(line_number, line)` says so: `Some(new
/// contents)` when that drops anything, `None` when the file stays as it is or is missing.
fn truncate_lines(
    path: &Path,
    header: Option<&str>,
    mut keep: impl FnMut(usize, &str) -> Result<bool>,
) -> Result<Option<String>> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let text = std::str::from_utf8(&bytes).map_err(|e| anyhow::anyhow!("{}: not UTF-8 text ({e})", path.display()))?;
    let mut out = String::with_capacity(text.len());
    let mut changed = false;
    for (i, line) in text.split_inclusive('\n').enumerate() {
        let Some(body) = line.strip_suffix('\n') else {
            changed = true; // incomplete last line: the write the crash cut short
            break;
        };
        if i == 0
            && let Some(h) = header
        {
            if body != h {
                bail!("{}: first line is {body:?}, expected the header {h:?}", path.display());
            }
            out.push_str(line);
            continue;
        }
        if keep(i + 1, body)? {
            out.push_str(line);
        } else {
            changed = true;
        }
    }
    if let Some(h) = header
        && out.is_empty()
    {
        // Empty file or a torn header: write the header whole.
        out.push_str(h);
        out.push('\n');
        changed = true;
    }
    Ok(changed.then_some(out))
}

fn truncate_csv(path: &Path, step: u64) -> Result<Option<String>> {
    truncate_lines(path, Some(CSV_HEADER), |n, line| {
        let s = parse_csv_line(line).map_err(|e| anyhow::anyhow!("{}:{n}: {e}", path.display()))?;
        Ok(s.step <= step)
    })
}

fn truncate_jsonl(path: &Path, step: u64) -> Result<Option<String>> {
    truncate_lines(path, None, |n, line| {
        let s = parse_jsonl_line(line).map_err(|e| anyhow::anyhow!("{}:{n}: {e}", path.display()))?;
        Ok(s.step <= step)
    })
}

fn parse_value(text: &str) -> Result<f64> {
    text.parse::<f64>().map_err(|_| anyhow::anyhow!("bad value {text:?}"))
}

/// Parses one data line of `scalars.csv` / `perf.csv`.
pub fn parse_csv_line(line: &str) -> Result<Scalar> {
    let (step, rest) = line.split_once(',').ok_or_else(|| anyhow::anyhow!("expected step,name,value"))?;
    let step: u64 = step.parse().map_err(|_| anyhow::anyhow!("bad step {step:?}"))?;
    let (name, value) = rest.rsplit_once(',').ok_or_else(|| anyhow::anyhow!("expected step,name,value"))?;
    let name = if let Some(q) = name.strip_prefix('"') {
        let inner = q.strip_suffix('"').ok_or_else(|| anyhow::anyhow!("unterminated quoted name"))?;
        inner.replace("\"\"", "\"")
    } else {
        name.to_string()
    };
    Ok(Scalar { step, name, value: parse_value(value)? })
}

/// Parses one line of `scalars.jsonl`.
pub fn parse_jsonl_line(line: &str) -> Result<Scalar> {
    let v: serde_json::Value = serde_json::from_str(line).map_err(|e| anyhow::anyhow!("bad JSON: {e}"))?;
    let step = v.get("step").and_then(|s| s.as_u64()).ok_or_else(|| anyhow::anyhow!("no u64 \"step\""))?;
    let name = v.get("name").and_then(|s| s.as_str()).ok_or_else(|| anyhow::anyhow!("no string \"name\""))?;
    let value = match v.get("value") {
        Some(serde_json::Value::Number(_)) => {
            // serde_json's default float parser is not always exact: parse the literal text of
            // the value (the last member, as this module writes it) with Rust's exact parser.
            let raw = line
                .rsplit_once("\"value\":")
                .and_then(|(_, r)| r.trim_end().strip_suffix('}'))
                .ok_or_else(|| anyhow::anyhow!("\"value\" is not the last member"))?;
            parse_value(raw.trim())?
        }
        Some(serde_json::Value::String(s)) if matches!(s.as_str(), "NaN" | "inf" | "-inf") => parse_value(s)?,
        _ => bail!("no numeric \"value\""),
    };
    Ok(Scalar { step, name: name.to_string(), value })
}

/// Reads `scalars.csv` or `perf.csv` (errors name the file and line).
pub fn read_csv(path: &Path) -> Result<Vec<Scalar>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    match lines.next() {
        Some(CSV_HEADER) => {}
        other => bail!("{}: first line is {other:?}, expected the header {CSV_HEADER:?}", path.display()),
    }
    lines
        .enumerate()
        .map(|(i, l)| parse_csv_line(l).map_err(|e| anyhow::anyhow!("{}:{}: {e}", path.display(), i + 2)))
        .collect()
}

/// Reads `scalars.jsonl` (errors name the file and line).
pub fn read_jsonl(path: &Path) -> Result<Vec<Scalar>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .map(|(i, l)| parse_jsonl_line(l).map_err(|e| anyhow::anyhow!("{}:{}: {e}", path.display(), i + 1)))
        .collect()
}
