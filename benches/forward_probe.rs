//! Fused-forward probe: what bounds the trainer's fused MLP forward (`mlp.wgsl`), about half of
//! the card's time per gradient step at batch 256 (benches/NOTES.md, session 21's profile: 61 +
//! 45 µs of ≈ 205). An issue-bound count of its work (each workgroup R rows through every layer,
//! 16 FMAs per thread per k) puts a batch-256 forward at a few µs, several times less than it
//! takes; this says where the rest goes by how the time moves with the shape:
//!
//! - rows: flat while the grid fits on the card at once means the dispatch is one workgroup's
//!   latency chain; linear means the arithmetic or the memory traffic;
//! - depth (one to three 256-wide hidden layers) and width: what one hidden layer's chain of
//!   staged weight tiles costs;
//! - the head (1, 6, 12, 16, 32 outputs: one invocation per output — 6, 12 and 16 are Hopper's,
//!   Walker's and HalfCheetah's, and Ant's policy heads; 64: the tiled path);
//! - the K-set target (`averaged_value_target`, K = 1 and 10: the "sets" mode of 256·K rows);
//! - the step's first forward (a second table): the twin critics on (s, a) and π and V on s,
//!   merged into one 4-set dispatch with π's sample in it, as SAC-v1's step records them at
//!   batch 256 — and the same with each of its differences from the single network of the first
//!   table taken away: the sample, the four parameter bindings (one buffer for all: `NP = 1`),
//!   the two inputs and three head widths (four critics on (s, a)). Session 27's profile put it
//!   at ≈ 10 µs more than the 1 024-row single network on the same grid (benches/NOTES.md).
//!
//! Each row chains `ASAC_PROBE_REPS` (default 200) forwards of one shape through the wgpu backend
//! exactly as the learner records them (each writes the same outputs, so each waits for the one
//! before, as the step's dependent chain does) and reports the dispatches one forward records
//! and µs per forward: the device's span (`ASAC_PROFILE=span`, which this probe sets when it is
//! unset: two timestamps per submission, so no stall per dispatch) and the wall clock; then the
//! GFLOP/s of the span and the worst difference of the last layer from the CPU backend's
//! (relative to its largest magnitude), so a fast wrong kernel cannot pass. The backend's knobs apply as in training, e.g.
//! `ASAC_MLP_ROWS=8` or `ASAC_MLP_BK=32` (benches/h100_measure.sh runs a few).
//!
//! Run: `cargo bench --bench forward_probe` (or its built binary,
//! `target/release/deps/forward_probe-*`). With no adapter at all: `SKIP: …`.

mod probe;

use anyhow::{Context, Result, bail};
use asac_gpu::backend::NoiseAt;
use asac_gpu::backend::wgpu::WgpuBackend;
use asac_gpu::backend::{Backend, CpuBackend, MlpLayout};
use asac_gpu::learner::nets::{Tape, forward_pair, forward_two};
use probe::draw;

/// Hopper's observation width (the networks' input).
const OBS: usize = 11;

/// One probed forward.
struct Shape {
    label: &'static str,
    rows: usize,
    hidden: &'static [usize],
    out: usize,
    /// `Some(K)`: the averaged value target over K sets instead of a tape forward.
    sets: Option<usize>,
}

const fn tape(label: &'static str, rows: usize, hidden: &'static [usize], out: usize) -> Shape {
    Shape { label, rows, hidden, out, sets: None }
}

const H2: &[usize] = &[256, 256];

const SHAPES: &[Shape] = &[
    tape("rows", 8, H2, 1),
    tape("rows", 64, H2, 1),
    tape("rows", 256, H2, 1),
    tape("rows", 512, H2, 1),
    tape("rows", 1024, H2, 1),
    tape("rows", 2048, H2, 1),
    tape("rows", 4096, H2, 1),
    tape("depth", 256, &[256], 1),
    tape("depth", 256, &[256, 256, 256], 1),
    tape("width", 256, &[64, 64], 1),
    tape("width", 256, &[128, 128], 1),
    tape("head", 256, H2, 6),
    tape("head", 256, H2, 12),
    tape("head", 256, H2, 16),
    tape("head", 256, H2, 32),
    tape("head", 256, H2, 64),
    Shape { label: "K-set target", rows: 256, hidden: H2, out: 1, sets: Some(1) },
    Shape { label: "K-set target", rows: 256, hidden: H2, out: 1, sets: Some(10) },
];

fn main() -> Result<()> {
    let Some((b, reps)) = probe::open()? else { return Ok(()) };
    println!("backend: {}; {reps} forwards per row; knobs: {}", b.name(), probe::knobs(&["ASAC_MLP"]));
    let cpu = CpuBackend::new();
    println!(
        "{:<13} {:>5} {:>13} {:>4} {:>4} {:>7} {:>5} {:>4} {:>11} {:>11} {:>9} {:>9}",
        "shape", "rows", "hidden", "out", "K", "R×BK", "wgs", "disp", "device µs", "wall µs", "GFLOP/s", "max err"
    );
    for s in SHAPES {
        let r = measure(&b, &cpu, s, reps).with_context(|| format!("{} at {} rows", s.label, s.rows))?;
        let k = s.sets.map_or("-".into(), |k| k.to_string());
        let sets = s.sets.unwrap_or(1);
        let tile = b.fused_mlp_tile(&MlpLayout::with_hidden(OBS, s.hidden, s.out), s.rows, sets);
        let (rbk, wgs) = tile.map_or(("chain".into(), "-".into()), |(r, bk)| {
            (format!("{r}×{bk}"), (s.rows.div_ceil(r as usize) * sets).to_string())
        });
        let dev = r.t.device_us.map_or("-".into(), |d| format!("{d:.2}"));
        let gflops = r.t.device_us.map_or("-".into(), |d| format!("{:.1}", r.flop / d / 1e3));
        println!(
            "{:<13} {:>5} {:>13} {:>4} {:>4} {:>7} {:>5} {:>4} {:>11} {:>11.2} {:>9} {:>9.1e}",
            s.label,
            s.rows,
            format!("{:?}", s.hidden),
            s.out,
            k,
            rbk,
            wgs,
            r.t.dispatches.map_or("-".into(), |d| d.to_string()),
            dev,
            r.t.wall_us,
            gflops,
            r.err
        );
        if r.err > 1e-5 {
            bail!("{} at {} rows: the forward is {:.1e} off the CPU backend's", s.label, s.rows, r.err);
        }
    }
    println!();
    println!(
        "{:<34} {:>5} {:>4} {:>11} {:>11} {:>9}",
        "the step's first forward", "rows", "disp", "device µs", "wall µs", "max err"
    );
    for v in STEP_FORWARDS {
        let (t, err) = step_forward(&b, &cpu, v, reps).with_context(|| v.label)?;
        let dev = t.device_us.map_or("-".into(), |d| format!("{d:.2}"));
        let disp = t.dispatches.map_or("-".into(), |d| d.to_string());
        println!("{:<34} {:>5} {:>4} {:>11} {:>11.2} {:>9.1e}", v.label, STEP_ROWS, disp, dev, t.wall_us, err);
        if err > 1e-5 {
            bail!("{}: the forward is {:.1e} off the CPU backend's", v.label, err);
        }
    }
    Ok(())
}

/// Hopper's action width, and the step's batch.
const ACT: usize = 3;
const STEP_ROWS: usize = 256;

/// One variant of the step's first forward.
struct StepForward {
    label: &'static str,
    /// π and V on s beside the critics (else a second pair of critics on (s, a)).
    pi_v: bool,
    /// π's sample recorded after it (it joins π's dispatch).
    sample: bool,
    /// Every network reads one parameter buffer (`NP = 1`), not one each.
    one_binding: bool,
}

const STEP_FORWARDS: &[StepForward] = &[
    StepForward { label: "the trainer's (4 bindings, sample)", pi_v: true, sample: true, one_binding: false },
    StepForward { label: "no sample", pi_v: true, sample: false, one_binding: false },
    StepForward { label: "one binding", pi_v: true, sample: true, one_binding: true },
    StepForward { label: "one binding, no sample", pi_v: true, sample: false, one_binding: true },
    StepForward { label: "4 critics on (s, a), 4 bindings", pi_v: false, sample: false, one_binding: false },
    StepForward { label: "4 critics on (s, a), one binding", pi_v: false, sample: false, one_binding: true },
];

/// The step's first forward in variant `v` on both backends (the same draws), its chain timed
/// on `b`, every network's head output (and the sample's actions) checked against the CPU's.
fn step_forward(b: &WgpuBackend, cpu: &CpuBackend, v: &StepForward, reps: usize) -> Result<(probe::Timing, f64)> {
    let (n, h) = (STEP_ROWS, H2);
    let q = MlpLayout::with_hidden(OBS + ACT, h, 1);
    let (pi, val) = (MlpLayout::with_hidden(OBS, h, 2 * ACT), MlpLayout::with_hidden(OBS, h, 1));
    let most = q.n_params().max(pi.n_params());
    let ps: Vec<Vec<f32>> = (0..4).map(|i| draw(most, 10 + i).iter().map(|w| w * 0.2).collect()).collect();
    let (s, sa) = (draw(n * OBS, 20), draw(n * (OBS + ACT), 21));
    struct Bufs<B: Backend> {
        p: Vec<B::Buf>,
        s: B::Buf,
        sa: B::Buf,
        /// Four networks' tapes: the critics, then π and V (or two more critics).
        tapes: [Tape<B>; 4],
        eps: B::Buf,
        a: B::Buf,
        logp: B::Buf,
        spa: B::Buf,
    }
    fn alloc<B: Backend>(bk: &B, ps: &[Vec<f32>], s: &[f32], sa: &[f32], nets: [&MlpLayout; 4], n: usize) -> Bufs<B> {
        Bufs {
            p: ps.iter().map(|p| probe::buf(bk, p)).collect(),
            s: probe::buf(bk, s),
            sa: probe::buf(bk, sa),
            tapes: nets.map(|net| Tape::new(bk, net, n)),
            eps: bk.alloc(n * ACT),
            a: bk.alloc(n * ACT),
            logp: bk.alloc(n),
            spa: bk.alloc(n * (OBS + ACT)),
        }
    }
    // The learner's own calls (`learner::sac`'s first forwards).
    fn run<B: Backend>(bk: &B, v: &StepForward, nets: [&MlpLayout; 4], f: &mut Bufs<B>, n: usize) {
        let pb = |i: usize| if v.one_binding { &f.p[0] } else { &f.p[i] };
        let [t0, t1, t2, t3] = &mut f.tapes;
        forward_pair(bk, nets[0], [pb(0), pb(1)], &f.sa, [t0, t1]);
        if v.pi_v {
            forward_two(bk, [nets[2], nets[3]], [pb(2), pb(3)], &f.s, [t2, t3]);
        } else {
            forward_pair(bk, nets[2], [pb(2), pb(3)], &f.sa, [t2, t3]);
        }
        if v.sample {
            let noise = NoiseAt { seed: 5, stream: 3, step: 1, elem_offset: 0 };
            let head = f.tapes[2].out();
            bk.sample_policy_into(n, ACT, head, noise, &mut f.eps, &mut f.a, &mut f.logp, (&mut f.spa, OBS + ACT, OBS));
        }
    }
    let nets = if v.pi_v { [&q, &q, &pi, &val] } else { [&q, &q, &q, &q] };
    let mut g = alloc(b, &ps, &s, &sa, nets, n);
    let mut c = alloc(cpu, &ps, &s, &sa, nets, n);
    run(cpu, v, nets, &mut c, n);
    run(b, v, nets, &mut g, n);
    let mut pairs: Vec<(Vec<f32>, Vec<f32>)> =
        (0..4).map(|m| (cpu.download(c.tapes[m].out()), b.download(g.tapes[m].out()))).collect();
    if v.sample {
        pairs.push((cpu.download(&c.a), b.download(&g.a)));
    }
    Ok(probe::check_then_time(b, reps, &pairs, || run(b, v, nets, &mut g, n)))
}

/// What one row measured: the chain's times, its FLOP per forward, its error against the CPU.
struct Timing {
    t: probe::Timing,
    flop: f64,
    err: f64,
}

fn measure(b: &WgpuBackend, cpu: &CpuBackend, s: &Shape, reps: usize) -> Result<Timing> {
    let net = MlpLayout::with_hidden(OBS, s.hidden, s.out);
    let k = s.sets.unwrap_or(1);
    // Small weights so that the activations stay O(1) through every layer.
    let params: Vec<f32> = draw(net.n_params() * k, 1).iter().map(|w| w * 0.2).collect();
    let x = draw(s.rows * OBS, 2);
    let (rew, done): (Vec<f32>, Vec<f32>) = (draw(s.rows, 3), (0..s.rows).map(|i| f32::from(i % 7 == 0)).collect());
    let flop =
        2.0 * (s.rows * k) as f64 * (0..net.n_layers()).map(|l| (net.sizes[l] * net.sizes[l + 1]) as f64).sum::<f64>();
    // The same forward on both backends: the last layer's output (or the target y).
    struct Bufs<B: Backend> {
        p: B::Buf,
        x: B::Buf,
        r: B::Buf,
        d: B::Buf,
        tape: Tape<B>,
        y: B::Buf,
    }
    fn bufs<B: Backend>(bk: &B, net: &MlpLayout, rows: usize, d: [&[f32]; 4]) -> Bufs<B> {
        Bufs {
            p: probe::buf(bk, d[0]),
            x: probe::buf(bk, d[1]),
            r: probe::buf(bk, d[2]),
            d: probe::buf(bk, d[3]),
            tape: Tape::new(bk, net, rows),
            y: bk.alloc(rows),
        }
    }
    fn run<B: Backend>(bk: &B, net: &MlpLayout, rows: usize, k: Option<usize>, f: &mut Bufs<B>) {
        match k {
            None => f.tape.forward(bk, net, &f.p, &f.x),
            Some(k) => {
                let sets: Vec<(&B::Buf, usize)> = (0..k).map(|i| (&f.p, i * net.n_params())).collect();
                bk.averaged_value_target(net, &sets, &f.x, &f.r, &f.d, 0.99, rows, &mut f.y);
            }
        }
    }
    let data = [&params[..], &x[..], &rew[..], &done[..]];
    let mut g = bufs(b, &net, s.rows, data);
    let mut c = bufs(cpu, &net, s.rows, data);
    run(cpu, &net, s.rows, s.sets, &mut c);
    run(b, &net, s.rows, s.sets, &mut g);
    let (want, got) = match s.sets {
        None => (cpu.download(c.tape.out()), b.download(g.tape.out())),
        Some(_) => (cpu.download(&c.y), b.download(&g.y)),
    };
    let (t, err) = probe::check_then_time(b, reps, &[(want, got)], || run(b, &net, s.rows, s.sets, &mut g));
    Ok(Timing { t, flop, err })
}
