//! What the op probes (`forward_probe`, `backward_probe`) share: the backend opened as the CLI
//! opens it (no runtime checks; the device's span profiled unless `ASAC_PROFILE` says otherwise),
//! the probe's random inputs, the check against the CPU backend, and the timed dependent chain.

use anyhow::{Context, Result, bail};
use asac_gpu::backend::Backend;
use asac_gpu::backend::wgpu::{WgpuBackend, WgpuOptions};
use asac_gpu::gpu::{GpuError, GpuOptions, ShaderChecks};
use asac_gpu::rng::Philox;
use std::time::{Duration, Instant};

/// The least wall-clock time a timed chain warms up for ([`time_chain`]).
const WARM_UP: Duration = Duration::from_millis(200);

/// The wgpu backend with the default options and `ASAC_PROBE_REPS` (default 200: the timed
/// chain's length); `None` (having printed `SKIP: …`) where there is no adapter at all.
pub fn open() -> Result<Option<(WgpuBackend, usize)>> {
    if std::env::var_os("ASAC_PROFILE").is_none() {
        // SAFETY: no other thread exists yet (the device is opened below).
        unsafe { std::env::set_var("ASAC_PROFILE", "span") };
    }
    let reps: usize =
        std::env::var("ASAC_PROBE_REPS").ok().map_or(Ok(200), |v| v.parse()).context("ASAC_PROBE_REPS")?;
    if reps == 0 {
        bail!("ASAC_PROBE_REPS=0: give at least one op to time");
    }
    let gpu = GpuOptions { shader_checks: ShaderChecks::from_env_or(ShaderChecks::Off)?, ..GpuOptions::default() };
    match WgpuBackend::open(&gpu, WgpuOptions::default()) {
        Ok(b) => Ok(Some((b, reps))),
        Err(e @ GpuError::NoAdapter { .. }) => {
            println!("SKIP: no wgpu adapter ({e})");
            Ok(None)
        }
        Err(e) => Err(e.into()),
    }
}

/// The knobs set in the environment whose names start with one of `prefixes` (they change the
/// kernels' tiling, not their values), and `ASAC_PROFILE`.
pub fn knobs(prefixes: &[&str]) -> String {
    let set: Vec<String> = std::env::vars()
        .filter(|(k, _)| prefixes.iter().any(|p| k.starts_with(p)) || k == "ASAC_PROFILE")
        .map(|(k, v)| format!("{k}={v}"))
        .collect();
    if set.is_empty() { "none".into() } else { set.join(" ") }
}

/// Random values in [−0.5, 0.5) (stream `stream` of the probe's seed).
pub fn draw(n: usize, stream: u64) -> Vec<f32> {
    let mut rng = Philox::new(7, stream);
    (0..n).map(|_| rng.uniform_f32() - 0.5).collect()
}

/// A buffer of `b` holding `data`.
pub fn buf<B: Backend>(b: &B, data: &[f32]) -> B::Buf {
    let mut out = b.alloc(data.len());
    b.upload(&mut out, 0, data);
    out
}

/// The worst difference of `got` from `want` over the pairs, each relative to its `want`'s
/// largest magnitude, so that a fast wrong kernel cannot pass.
pub fn worst_err(pairs: &[(Vec<f32>, Vec<f32>)]) -> f64 {
    pairs
        .iter()
        .map(|(want, got)| {
            assert_eq!(want.len(), got.len(), "compared buffers of different lengths");
            let scale = want.iter().fold(1e-30f32, |m, v| m.max(v.abs()));
            want.iter().zip(got).map(|(w, v)| ((w - v).abs() / scale) as f64).fold(0.0, f64::max)
        })
        .fold(0.0, f64::max)
}

/// The worst difference of the op's outputs from the CPU backend's (`pairs`: CPU, then wgpu,
/// after one run of each), then `op`'s chain of `reps` timed on `b` ([`time_chain`]).
pub fn check_then_time(
    b: &WgpuBackend,
    reps: usize,
    pairs: &[(Vec<f32>, Vec<f32>)],
    op: impl FnMut(),
) -> (Timing, f64) {
    let err = worst_err(pairs);
    let sync = buf(b, &[0.0]);
    (time_chain(b, reps, &sync, op), err)
}

/// One op's time in a chain of `reps` of it.
pub struct Timing {
    /// µs per op of the device's span (`None` where the adapter has no timestamps).
    pub device_us: Option<f64>,
    /// µs per op of wall clock, from the first record to the chain's completion.
    pub wall_us: f64,
    /// Dispatches one op records (`None` where the backend does not count them).
    pub dispatches: Option<u64>,
}

/// `op` (which writes the same buffers each time, so each waits for the one before, as the
/// step's dependent chain does) to warm up — at least 20 times and for at least [`WARM_UP`] of
/// wall clock, so that the card's clock is back up after the host's checks (an H100 idle for a
/// second falls from 1 980 to 345 MHz, and a 200-op chain of 100 µs ops then runs at whatever it
/// has reached: session 27) — then `reps` times timed; `sync` is any small buffer of `b`,
/// downloaded to wait for the chain.
pub fn time_chain(b: &WgpuBackend, reps: usize, sync: &<WgpuBackend as Backend>::Buf, mut op: impl FnMut()) -> Timing {
    let warm = Instant::now();
    let mut n = 0;
    while n < 20 || warm.elapsed() < WARM_UP {
        for _ in 0..20 {
            op();
        }
        n += 20;
        b.flush();
        b.download(sync);
    }
    let before = b.dispatch_count();
    op();
    b.flush(); // an op held back to join the next one is recorded by now
    let dispatches = b.dispatch_count().zip(before).map(|(a, z)| a - z);
    b.download(sync);
    b.profile_reset();
    let t = Instant::now();
    for _ in 0..reps {
        op();
    }
    b.flush();
    b.download(sync);
    let wall_us = t.elapsed().as_secs_f64() * 1e6 / reps as f64;
    let device_us = b
        .profile_report()
        .and_then(|v| v.into_iter().find(|(name, _, _)| name.starts_with("device span")))
        .map(|(_, _, us)| us / reps as f64);
    Timing { device_us, wall_us, dispatches }
}
