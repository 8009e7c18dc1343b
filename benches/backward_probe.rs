//! Backward probe: where the gradient step's backward goes, op by op, split into its parts.
//! The card's profile (benches/NOTES.md, session 21) times each of the step's backward dispatches
//! — the critics' head 17 µs, their hidden layer 31, their input layer 20, π's and V's heads 16,
//! hidden layers 29 and input layers 12, at batch 256 — but not what inside a dispatch costs:
//! the weight gradient (a `rows`-deep reduction) or the data gradients (`rows × in` outputs, k =
//! the layer's outputs), which for a rank-one head are one product each. Each row here times
//! one of the trainer's backward ops at the trainer's shapes (Hopper: 11 observations, 3
//! actions, 256 × 256) and beside it the same layer's parts alone:
//!
//! - `beside`: the critics' op for their head and hidden layer (`linear_backward_pair_beside`:
//!   both twins' weight and data gradients on (s, a), and the masked data gradients on (s, ã)
//!   through the same weights);
//! - `pair`, `params`, `data`: both twins' weight and data gradients, the weight gradients alone
//!   (`linear_backward_params_pair`), the masked data gradients alone (`…_data_pair`); `pair` at
//!   256 × 256 is also π's and V's hidden layer's op;
//! - `and sum`: the critics' input layer (`linear_backward_params_pair_and_sum`: their weight
//!   gradients beside the summed action gradient through both, the policy gradient's path);
//! - `two`: π's (256 → 2A) and V's (256 → 1) heads as one op (`linear_backward_two`), and π's
//!   head alone (`single`, `params 1`, `data 1`: one network's op and its parts).
//!
//! Each row chains `ASAC_PROBE_REPS` (default 200) of its op through the wgpu backend (each
//! writes the same gradients, so each waits for the one before) and reports µs per op — the
//! device's span (`ASAC_PROFILE=span`, set when unset) and the wall clock — the dispatches one op
//! records, and the worst difference of every gradient it writes from the CPU backend's
//! (relative to that gradient's largest magnitude; the probe stops above 1e-5). The backend's
//! knobs apply as in training (`ASAC_KGROUPS`, `ASAC_DENSE_*`, `ASAC_SPLIT_K`, …);
//! `ASAC_PROBE_ONLY=head` (any part of a layer's label) runs those rows only.
//!
//! Run: `cargo bench --bench backward_probe` (or its built binary,
//! `target/release/deps/backward_probe-*`). With no adapter at all: `SKIP: …`.

mod probe;

use anyhow::{Context, Result, bail};
use asac_gpu::backend::wgpu::WgpuBackend;
use asac_gpu::backend::{Backend, CpuBackend, DataGradPair, Layer};
use probe::draw;

/// Hopper's observation and action widths (π's head is 2A wide: a mean and a log-std per
/// action), and the hidden width.
const OBS: usize = 11;
const ACT: usize = 3;
const HID: usize = 256;

/// Which backward op a row times.
#[derive(Clone, Copy, Debug)]
enum Op {
    Beside,
    Pair,
    Params,
    Data,
    AndSum,
    Two,
    Single,
    Params1,
    Data1,
}

impl Op {
    fn name(self) -> &'static str {
        match self {
            Op::Beside => "beside",
            Op::Pair => "pair",
            Op::Params => "params",
            Op::Data => "data",
            Op::AndSum => "and sum",
            Op::Two => "two",
            Op::Single => "single",
            Op::Params1 => "params 1",
            Op::Data1 => "data 1",
        }
    }
}

/// One probed op: `op` on a layer of `ins` inputs and `outs[m]` outputs for member m (the same
/// but for `two`) at `rows` rows.
struct Row {
    label: &'static str,
    op: Op,
    ins: usize,
    outs: [usize; 2],
    rows: usize,
}

const fn row(label: &'static str, op: Op, ins: usize, out: usize, rows: usize) -> Row {
    Row { label, op, ins, outs: [out, out], rows }
}

const ROWS: &[Row] = &[
    row("critics' head", Op::Beside, HID, 1, 256),
    row("critics' head", Op::Pair, HID, 1, 256),
    row("critics' head", Op::Params, HID, 1, 256),
    row("critics' head", Op::Data, HID, 1, 256),
    row("critics' hidden", Op::Beside, HID, HID, 256),
    row("critics' hidden", Op::Pair, HID, HID, 256),
    row("critics' hidden", Op::Params, HID, HID, 256),
    row("critics' hidden", Op::Data, HID, HID, 256),
    row("critics' input", Op::AndSum, OBS + ACT, HID, 256),
    row("critics' input", Op::Params, OBS + ACT, HID, 256),
    Row { label: "π's, V's heads", op: Op::Two, ins: HID, outs: [2 * ACT, 1], rows: 256 },
    row("π's head", Op::Single, HID, 2 * ACT, 256),
    row("π's head", Op::Params1, HID, 2 * ACT, 256),
    row("π's head", Op::Data1, HID, 2 * ACT, 256),
    row("π's, V's input", Op::Params, OBS, HID, 256),
    row("critics' head", Op::Beside, HID, 1, 1024),
    row("critics' hidden", Op::Beside, HID, HID, 1024),
];

fn main() -> Result<()> {
    let Some((b, reps)) = probe::open()? else { return Ok(()) };
    println!(
        "backend: {}; {reps} ops per row; knobs: {}",
        b.name(),
        probe::knobs(&["ASAC_DENSE", "ASAC_KGROUP", "ASAC_SPLIT", "ASAC_THIN", "ASAC_HEAD"])
    );
    let cpu = CpuBackend::new();
    println!(
        "{:<16} {:<9} {:>5} {:>9} {:>5} {:>11} {:>11} {:>9} {:>9}",
        "layer", "op", "rows", "in → out", "disp", "device µs", "wall µs", "GFLOP/s", "max err"
    );
    let only = std::env::var("ASAC_PROBE_ONLY").unwrap_or_default();
    for r in ROWS.iter().filter(|r| r.label.contains(only.as_str())) {
        let (t, err) =
            measure(&b, &cpu, r, reps).with_context(|| format!("{} {} at {} rows", r.label, r.op.name(), r.rows))?;
        let flop = flop(r);
        let shape = if matches!(r.op, Op::Two) {
            format!("{} → {}+{}", r.ins, r.outs[0], r.outs[1])
        } else {
            format!("{} → {}", r.ins, r.outs[0])
        };
        println!(
            "{:<16} {:<9} {:>5} {:>9} {:>5} {:>11} {:>11.2} {:>9} {:>9.1e}",
            r.label,
            r.op.name(),
            r.rows,
            shape,
            t.dispatches.map_or("-".into(), |d| d.to_string()),
            t.device_us.map_or("-".into(), |d| format!("{d:.2}")),
            t.wall_us,
            t.device_us.map_or("-".into(), |d| format!("{:.1}", flop / d / 1e3)),
            err
        );
        if err > 1e-5 {
            bail!("{} {} at {} rows: {:.1e} off the CPU backend's", r.label, r.op.name(), r.rows, err);
        }
    }
    Ok(())
}

/// The multiply-adds × 2 of a row's op: each weight gradient and each batch of data gradients
/// is one `rows × in × out` product (the summed action gradient `rows × ACT × out` per member).
fn flop(r: &Row) -> f64 {
    let one = |out: usize| 2.0 * (r.rows * r.ins * out) as f64;
    let u = one(r.outs[0]);
    match r.op {
        Op::Beside => 6.0 * u,
        Op::Pair => 4.0 * u,
        Op::Params | Op::Data | Op::Single => 2.0 * u,
        Op::AndSum => 2.0 * u + 2.0 * 2.0 * (r.rows * ACT * r.outs[0]) as f64,
        Op::Two => 2.0 * (one(r.outs[0]) + one(r.outs[1])),
        Op::Params1 | Op::Data1 => u,
    }
}

/// Every buffer a row's op reads or writes, per member where the op has two.
struct Bufs<B: Backend> {
    p: [B::Buf; 2],
    x: [B::Buf; 2],
    dy: [B::Buf; 2],
    dy2: [B::Buf; 2],
    relu2: [B::Buf; 2],
    g: [B::Buf; 2],
    dx: [B::Buf; 2],
    dx2: [B::Buf; 2],
    sum: B::Buf,
}

impl<B: Backend> Bufs<B> {
    fn new(bk: &B, r: &Row) -> Self {
        let n = |m: usize| r.outs[m] * r.ins + r.outs[m];
        let each = |f: &dyn Fn(usize) -> Vec<f32>| [probe::buf(bk, &f(0)), probe::buf(bk, &f(1))];
        // Small weights; layer inputs ≥ 0 with some zeros, as a ReLU's outputs are (the masks).
        let relu = |v: Vec<f32>| v.into_iter().map(|x| x.max(0.0)).collect::<Vec<_>>();
        Bufs {
            p: each(&|m| draw(n(m), 10 + m as u64).iter().map(|w| w * 0.2).collect()),
            x: each(&|m| relu(draw(r.rows * r.ins, 20 + m as u64))),
            dy: each(&|m| draw(r.rows * r.outs[m], 30 + m as u64)),
            dy2: each(&|m| draw(r.rows * r.outs[m], 40 + m as u64)),
            relu2: each(&|m| relu(draw(r.rows * r.ins, 50 + m as u64))),
            g: [bk.alloc(n(0)), bk.alloc(n(1))],
            dx: [bk.alloc(r.rows * r.ins), bk.alloc(r.rows * r.ins)],
            dx2: [bk.alloc(r.rows * r.ins), bk.alloc(r.rows * r.ins)],
            sum: bk.alloc(r.rows * ACT),
        }
    }

    /// Every buffer the op writes, downloaded.
    fn written(&self, bk: &B) -> Vec<Vec<f32>> {
        let mut v: Vec<Vec<f32>> =
            [&self.g, &self.dx, &self.dx2].iter().flat_map(|p| p.iter().map(|b| bk.download(b))).collect();
        v.push(bk.download(&self.sum));
        v
    }
}

fn run<B: Backend>(bk: &B, r: &Row, f: &mut Bufs<B>) {
    let layer = |m: usize| Layer { in_dim: r.ins, out_dim: r.outs[m], offset: 0 };
    let l = layer(0);
    let Bufs { p, x, dy, dy2, relu2, g, dx, dx2, sum } = f;
    let ([p0, p1], [x0, x1], [dy0, dy1], [g0, g1], [dx0, dx1]) = (&*p, &*x, &*dy, g, dx);
    let rows = r.rows;
    match r.op {
        Op::Beside => {
            let [e0, e1] = dx2;
            let beside = DataGradPair { dy: [&dy2[0], &dy2[1]], relu_input: [&relu2[0], &relu2[1]], dx: [e0, e1] };
            bk.linear_backward_pair_beside(l, [p0, p1], [x0, x1], [dy0, dy1], rows, [g0, g1], [dx0, dx1], beside);
        }
        Op::Pair => bk.linear_backward_pair(l, [p0, p1], [x0, x1], [dy0, dy1], rows, [g0, g1], [dx0, dx1]),
        Op::Params => bk.linear_backward_params_pair(l, [x0, x1], [dy0, dy1], rows, [g0, g1]),
        Op::Data => bk.linear_backward_data_pair(l, [p0, p1], [dy0, dy1], rows, Some([x0, x1]), [dx0, dx1]),
        Op::AndSum => {
            // The network input (s, a) for both, and the summed gradient of the action columns.
            let s = ([&dy2[0], &dy2[1]], OBS, ACT, sum);
            bk.linear_backward_params_pair_and_sum(l, [p0, p1], [x0, x0], [dy0, dy1], rows, [g0, g1], s);
        }
        Op::Two => bk.linear_backward_two([l, layer(1)], [p0, p1], [x0, x1], [dy0, dy1], rows, [g0, g1], [dx0, dx1]),
        Op::Single => bk.linear_backward(l, p0, x0, dy0, rows, g0, dx0),
        Op::Params1 => bk.linear_backward_params(l, x0, dy0, rows, g0),
        Op::Data1 => bk.linear_backward_data(l, p0, dy0, rows, Some(x0), dx0),
    }
}

/// The row's op on both backends once, compared; then its chain timed on the wgpu backend.
fn measure(b: &WgpuBackend, cpu: &CpuBackend, r: &Row, reps: usize) -> Result<(probe::Timing, f64)> {
    let mut g = Bufs::new(b, r);
    let mut c = Bufs::new(cpu, r);
    run(cpu, r, &mut c);
    run(b, r, &mut g);
    let pairs: Vec<(Vec<f32>, Vec<f32>)> = c.written(cpu).into_iter().zip(g.written(b)).collect();
    Ok(probe::check_then_time(b, reps, &pairs, || run(b, r, &mut g)))
}
