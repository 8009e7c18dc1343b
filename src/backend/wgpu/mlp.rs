//! The fused MLP forward (`shaders/mlp.wgsl`): its tiling plan, and the merging of independent
//! forwards into one dispatch.
//!
//! A fused forward is a list of *jobs*: one network with its parameter sets, input and outputs.
//! Jobs are not dispatched at once. They wait in `pending`, and the jobs of the next fused forward
//! join them when the group still fits the kernel — same rows, number of layers and hidden widths;
//! at most [`MLP_JOBS`] jobs, [`MLP_MAX_SETS`] sets and the kernel's input, parameter and output
//! bindings — and when neither side reads or writes what the other writes. Any other op (and every
//! submit) records the group first, so the ops keep the trait's sequential semantics. (A held-back
//! averaged-target combine, `target.rs`, waits behind the group; a forward after it starts anew.)
//!
//! Why: at a minibatch of 256 one forward fills only a fraction of a big GPU (a workgroup per SM
//! or fewer), and wgpu puts a barrier between successive dispatches, so the independent forwards
//! of a gradient step — the K target sets on s', the critics on (s, a), the policy and value on s —
//! ran one after another. In one dispatch they run side by side. The results do not depend on the
//! grouping or on the row tile: every output is one accumulator in k order, whatever shares the
//! dispatch (tests compare merged and separate forwards bitwise).
//!
//! A policy sample of a held-back policy's head joins the group too (`mlp.wgsl` `SAMPLE`, up to
//! [`MLP_SAMPLES`] per dispatch): the workgroups that compute the head draw ã from it in their
//! epilogue, with the arithmetic of `policy.wgsl`'s `sample_into` (`tanh_gaussian.wgsl`), so a
//! gradient step's forward on s and its sample ã ~ π(·|s) are one dispatch
//! ([`WgpuBackend::sample_in_forward`]).

use super::held::Sample;
use super::{Access, MlpLayout, Raw, WgpuBackend, u32_of, words};

/// `mlp.wgsl`'s limits: threads per workgroup, last-layer width of the per-output path, sets and
/// jobs per dispatch, layers in the uniform block / in tape mode, and its bindings.
const MLP_NT: u32 = 256;
const MLP_THIN: usize = 32;
const MLP_MAX_SETS: usize = 40;
const MLP_JOBS: usize = 4;
const MLP_MAX_LAYERS: usize = 7;
pub(super) const MLP_TAPE_LAYERS: usize = 4;
const MLP_INPUTS: usize = 3;
const MLP_PARAM_BINDINGS: usize = 8;
const MLP_OUT_BINDINGS: usize = 16;
/// Policy samples one dispatch draws (`mlp.wgsl`'s `smp` blocks).
const MLP_SAMPLES: usize = 2;
/// Bindings 1.. of the inputs, parameters and outputs (binding 0 is the uniform slot).
const X_AT: u32 = 1;
const P_AT: u32 = X_AT + MLP_INPUTS as u32;
const O_AT: u32 = P_AT + MLP_PARAM_BINDINGS as u32;
/// Row tiles the fused MLP is built for, largest first (`R`, a multiple of 4 up to 32), and its
/// staged k depths (`BK`), with the default depth (the one the row tile is chosen at; a larger
/// row tile may then take a shallower one on a full grid: `choose_tile`'s wide rule).
pub const MLP_ROWS: [u32; 4] = [32, 16, 8, 4];
pub const MLP_BKS: [u32; 3] = [8, 16, 32];
const MLP_DEFAULT_BK: u32 = 16;
/// A full grid: about one workgroup per SM of a big GPU. The automatic row tile is the largest
/// that gives one, and the wide rule's larger tile must still give one (`ASAC_MLP_WIDE_AT`
/// overrides the latter; `choose_tile`).
const MLP_FULL_GRID: usize = 128;
/// Padding of the activation tile's rows, in floats (`HPAD`; the weight tile's rows have one vec4).
const MLP_HPAD: u32 = 4;

/// How the fused MLP kernel is specialised for one dispatch on this device.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct MlpPlan {
    /// Rows per workgroup.
    pub r: u32,
    /// Widest hidden layer supported (64, 128 or 256).
    pub hmax: u32,
    /// Staged weight-tile depth.
    pub bk: u32,
}

/// What a job writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum MlpOut {
    /// Only the last layer: set i's row r, output j at `offset + (i·rows + r)·out + j` of the one
    /// output buffer (the K-set targets).
    Sets { offset: usize },
    /// Every layer: layer l of set i into output buffer `i·n_layers + l` (the tapes a backward
    /// pass reads).
    Tape,
}

/// One network of a fused forward.
#[derive(Clone, Debug)]
pub(super) struct MlpJob {
    /// `[in, hidden…, out]`.
    sizes: Vec<usize>,
    sets: Vec<(Raw, usize)>,
    x: Raw,
    rows: usize,
    out: MlpOut,
    outs: Vec<Raw>,
    /// A policy sample drawn from this job's head in the same workgroups.
    sample: Option<JobSample>,
}

/// A policy sample in a fused forward: `Sample::words` (rows, A, the concat's stride and offset,
/// the noise) and its outputs ε, a, log π, concat(s, a).
#[derive(Clone, Debug)]
struct JobSample {
    words: [u32; 10],
    outs: [Raw; 4],
}

impl MlpJob {
    /// `net` with each of `sets` (`(buffer, element offset)`) on `x` (`rows × in`), writing `outs`
    /// as `out` says.
    pub fn new(net: &MlpLayout, sets: &[(&Raw, usize)], x: &Raw, rows: usize, out: MlpOut, outs: &[&Raw]) -> Self {
        let nl = net.n_layers();
        assert!(x.len >= rows * net.in_dim(), "fused MLP: input out of bounds");
        for &(p, off) in sets {
            assert!(off + net.n_params() <= p.len, "fused MLP: parameter set out of bounds");
        }
        match out {
            MlpOut::Sets { offset } => assert!(
                outs.len() == 1 && outs[0].len >= offset + sets.len() * rows * net.out_dim(),
                "fused MLP: output out of bounds"
            ),
            MlpOut::Tape => {
                assert_eq!(outs.len(), sets.len() * nl, "fused MLP: one tape output per set and layer");
                for (i, o) in outs.iter().enumerate() {
                    assert!(o.len >= rows * net.sizes[i % nl + 1], "fused MLP: tape output {i} out of bounds");
                }
            }
        }
        Self {
            sizes: net.sizes.clone(),
            sets: sets.iter().map(|&(p, off)| (p.clone(), off)).collect(),
            x: x.clone(),
            rows,
            out,
            outs: outs.iter().map(|&o| o.clone()).collect(),
            sample: None,
        }
    }

    fn n_layers(&self) -> usize {
        self.sizes.len() - 1
    }

    fn reads(&self) -> impl Iterator<Item = u64> + '_ {
        std::iter::once(self.x.id).chain(self.sets.iter().map(|(p, _)| p.id))
    }

    fn writes(&self) -> impl Iterator<Item = u64> + '_ {
        self.outs.iter().chain(self.sample.iter().flat_map(|s| &s.outs)).map(|o| o.id)
    }

    /// Output bindings it takes.
    fn n_outs(&self) -> usize {
        self.outs.len() + if self.sample.is_some() { 4 } else { 0 }
    }
}

/// Fused forwards held back for one dispatch, with that dispatch's plan.
#[derive(Debug)]
pub(super) struct HeldBack {
    jobs: Vec<MlpJob>,
    plan: MlpPlan,
}

/// Whether the jobs of `a` and `b` may run in either order (or at once): neither reads what the
/// other writes, and they write different buffers.
fn independent(a: &[MlpJob], b: &[MlpJob]) -> bool {
    let wa: Vec<u64> = a.iter().flat_map(MlpJob::writes).collect();
    let wb: Vec<u64> = b.iter().flat_map(MlpJob::writes).collect();
    let clear = |jobs: &[MlpJob], w: &[u64]| jobs.iter().flat_map(MlpJob::reads).all(|id| !w.contains(&id));
    clear(b, &wa) && clear(a, &wb) && wa.iter().all(|id| !wb.contains(id))
}

/// The index of `r` in `list` (by buffer identity), appended when new.
fn slot_of<'a>(list: &mut Vec<&'a Raw>, r: &'a Raw) -> usize {
    match list.iter().position(|d| d.id == r.id) {
        Some(i) => i,
        None => {
            list.push(r);
            list.len() - 1
        }
    }
}

/// The row tiles a fused forward of `rows` rows, widest layer `hmax`, can have on a device.
struct Tiles<'a> {
    limits: &'a ::wgpu::Limits,
    hmax: u32,
    rows: usize,
}

impl Tiles<'_> {
    /// Workgroup memory of tile (`r` rows, `bk` deep): the activation tile and the weight tile,
    /// rows padded by one vec4.
    fn bytes(&self, r: u32, bk: u32) -> u32 {
        4 * (r + bk) * (self.hmax + MLP_HPAD)
    }

    fn fits(&self, r: u32, bk: u32) -> bool {
        self.bytes(r, bk) <= self.limits.max_compute_workgroup_storage_size
    }

    fn ok(&self, r: u32, bk: u32) -> bool {
        self.fits(r, bk) && self.rows.div_ceil(r as usize) <= self.limits.max_compute_workgroups_per_dimension as usize
    }

    /// What keeps tile (`r`, `bk`) off such a forward, naming the shape only as far as the reason
    /// depends on it (so that a knob gets one note per reason, not one per shape).
    fn why_not(&self, r: u32, bk: u32) -> String {
        let (hmax, rows) = (self.hmax, self.rows);
        if self.fits(r, bk) {
            let (n, maxd) = (rows.div_ceil(r as usize), self.limits.max_compute_workgroups_per_dimension);
            format!(
                "a fused forward of {rows} rows ({n} workgroups of {r} rows; the device allows {maxd} per dimension)"
            )
        } else {
            let (mem, has) = (self.bytes(r, bk), self.limits.max_compute_workgroup_storage_size);
            format!("a {hmax}-wide fused forward ({r} rows need {mem} bytes of workgroup memory; the device has {has})")
        }
    }
}

/// The fused forward's tiling knobs (`Tune`): `ASAC_MLP_ROWS`, `ASAC_MLP_BK` and
/// `ASAC_MLP_WIDE_AT`.
#[derive(Clone, Copy, Debug, Default)]
struct TileKnobs {
    rows: Option<u32>,
    bk: Option<u32>,
    /// The wide rule's least grid (`None`: [`MLP_FULL_GRID`]; `Some(0)`: the rule is off).
    wide_at: Option<u32>,
}

/// The fused forward's tile `(rows per workgroup, staged k depth)` for `rows` rows × `sets`
/// sets, widest layer `hmax`, on a device of `limits`, with the `ASAC_MLP_ROWS` / `ASAC_MLP_BK`
/// knobs where they fit (`None`: no tile fits, record the per-layer chain) and the wide rule
/// ([`TileKnobs`]); and a note when a knob set could not be followed here, so that an A/B of it
/// never measures the automatic choice twice unsaid.
fn choose_tile(
    limits: &::wgpu::Limits,
    knobs: TileKnobs,
    hmax: u32,
    rows: usize,
    sets: usize,
) -> (Option<(u32, u32)>, Option<String>) {
    let TileKnobs { rows: rows_knob, bk: bk_knob, wide_at } = knobs;
    let t = Tiles { limits, hmax, rows };
    let bk = bk_knob.unwrap_or(MLP_DEFAULT_BK);
    // (No list of the candidates: this runs for every fused forward a gradient step records.)
    let cands = || MLP_ROWS.into_iter().filter(|&r| t.ok(r, bk));
    let Some(smallest) = cands().next_back() else {
        let w = t.why_not(MLP_ROWS[MLP_ROWS.len() - 1], bk);
        let note =
            bk_knob.map(|_| format!("ASAC_MLP_BK={bk} leaves no row tile for {w}: it records the per-layer chain"));
        return (None, note);
    };
    let grid = |r: u32| rows.div_ceil(r as usize) * sets.min(MLP_MAX_SETS);
    // The largest row tile that still gives a full grid (fewer weight re-reads per row), else
    // the smallest (more parallelism).
    let auto = cands().find(|&r| grid(r) >= MLP_FULL_GRID).unwrap_or(smallest);
    // The wide rule, with neither knob: a larger row tile, at the deepest stage up to this one
    // that it fits, where it still gives `wide_at` workgroups (at the default, a full grid, only
    // a tile that does not fit this depth can be larger than `auto`: a shallower stage). Each
    // workgroup streams every layer's weights, so twice the rows per workgroup halves that
    // stream, which bounds large grids: on an H100, 32 × 8 against 16 × 16 is 43.1 µs against
    // 52.2 for the probe's 4 096 rows, and +7 % / +15 % on the step at batch 1 024 / 4 096,
    // K = 10 (benches/NOTES.md, sessions 24, 26 and 27).
    let wide_at = wide_at.map_or(MLP_FULL_GRID, |n| n as usize);
    if wide_at > 0 && rows_knob.is_none() && bk_knob.is_none() {
        let wider = MLP_ROWS.into_iter().take_while(|&r| r > auto).filter(|&r| grid(r) >= wide_at);
        let fit = |r: u32| MLP_BKS.into_iter().rev().find(|&d| d <= bk && t.ok(r, d));
        if let Some(tile) = wider.filter_map(|r| fit(r).map(|d| (r, d))).next() {
            return (Some(tile), None);
        }
    }
    match rows_knob {
        Some(r) if MLP_ROWS.contains(&r) && t.ok(r, bk) => (Some((r, bk)), None),
        Some(r) => {
            let note =
                format!("ASAC_MLP_ROWS={r} does not fit {}: the automatic row tile runs there", t.why_not(r, bk));
            (Some((auto, bk)), Some(note))
        }
        None => (Some((auto, bk)), None),
    }
}

impl WgpuBackend {
    /// The plan for a dispatch whose widest layer is `widest` wide (hidden layers, and heads
    /// wider than the per-output path), `n_layers` deep, on `rows` rows × `sets` sets; `None`
    /// when fusion is off or the kernel does not fit this device.
    fn plan_for(&self, widest: usize, n_layers: usize, rows: usize, sets: usize) -> Option<MlpPlan> {
        if !self.opts.fuse || self.tune.no_fused_mlp || n_layers > MLP_MAX_LAYERS || rows == 0 || sets == 0 {
            return None;
        }
        let l = &self.ctx.limits;
        if (l.max_storage_buffers_per_shader_stage as usize) < MLP_INPUTS + MLP_PARAM_BINDINGS + MLP_OUT_BINDINGS
            || l.max_compute_invocations_per_workgroup < MLP_NT
            || l.max_compute_workgroup_size_x < MLP_NT
        {
            return None;
        }
        let hmax = u32_of(widest.max(64).next_power_of_two(), "hmax");
        if hmax > 256 {
            return None; // the kernel's register tile holds 4 adjacent columns per thread (TC ≤ 4)
        }
        if let Some((r, bk)) = self.opts.mlp_tile {
            let t = Tiles { limits: l, hmax, rows };
            return (MLP_ROWS.contains(&r) && MLP_BKS.contains(&bk) && t.ok(r, bk)).then_some(MlpPlan { r, hmax, bk });
        }
        let knobs = TileKnobs { rows: self.tune.mlp_rows, bk: self.tune.mlp_bk, wide_at: self.tune.mlp_wide_at };
        let (tile, note) = choose_tile(l, knobs, hmax, rows, sets);
        if let Some(n) = note {
            self.knob_note(n);
        }
        tile.map(|(r, bk)| MlpPlan { r, hmax, bk })
    }

    /// The widest layer of `sizes` the kernel tiles (hidden layers; the head when it is wider
    /// than the per-output path).
    fn widest(sizes: &[usize]) -> usize {
        let nl = sizes.len() - 1;
        let hidden = sizes[1..nl].iter().copied().max().unwrap_or(1);
        if sizes[nl] > MLP_THIN { hidden.max(sizes[nl]) } else { hidden }
    }

    /// The fused-MLP plan for `net` evaluated on `rows` rows × `sets` parameter sets, or `None`
    /// when those forwards record the per-layer chain.
    pub(super) fn mlp_plan(&self, net: &MlpLayout, rows: usize, sets: usize) -> Option<MlpPlan> {
        self.plan_for(Self::widest(&net.sizes), net.n_layers(), rows, sets)
    }

    /// The fused MLP tiling `(rows per workgroup, staged k depth)` used for `net` on `rows` rows
    /// × `sets` parameter sets (alone in its dispatch), or `None` when those forwards record the
    /// per-layer chain.
    pub fn fused_mlp_tile(&self, net: &MlpLayout, rows: usize, sets: usize) -> Option<(u32, u32)> {
        self.mlp_plan(net, rows, sets).map(|p| (p.r, p.bk))
    }

    /// The plan of one dispatch running all of `jobs`, or `None` when they cannot share one.
    fn group_plan<'a>(&self, jobs: impl Iterator<Item = &'a MlpJob> + Clone) -> Option<MlpPlan> {
        let j0 = jobs.clone().next()?;
        let nl = j0.n_layers();
        let (mut n, mut sets, mut outs, mut widest) = (0, 0, 0, 0);
        let (mut xs, mut ps): (Vec<u64>, Vec<u64>) = (vec![], vec![]);
        for j in jobs {
            let same = j.rows == j0.rows && j.n_layers() == nl && j.sizes[1..nl] == j0.sizes[1..nl];
            if !same || (j.out == MlpOut::Tape && nl > MLP_TAPE_LAYERS) {
                return None;
            }
            n += 1;
            sets += j.sets.len();
            outs += j.n_outs();
            widest = widest.max(Self::widest(&j.sizes));
            if !xs.contains(&j.x.id) {
                xs.push(j.x.id);
            }
            for (p, _) in &j.sets {
                if !ps.contains(&p.id) {
                    ps.push(p.id);
                }
            }
        }
        let fits = n <= MLP_JOBS
            && sets <= MLP_MAX_SETS
            && xs.len() <= MLP_INPUTS
            && ps.len() <= MLP_PARAM_BINDINGS
            && outs <= MLP_OUT_BINDINGS;
        if !fits {
            return None;
        }
        self.plan_for(widest, nl, j0.rows, sets)
    }

    /// Record the fused forward `jobs` — held back so that the next independent fused forward can
    /// share its dispatch (see the module header). `false`, recording nothing, when the jobs do
    /// not fit one dispatch of the kernel (the caller then records the per-layer chain).
    pub(super) fn mlp_call(&self, jobs: Vec<MlpJob>) -> bool {
        let Some(alone) = self.group_plan(jobs.iter()) else {
            return false;
        };
        if self.held_target.borrow().is_some() {
            // A combine waits behind the group: a forward joining the group would run before it.
            self.flush_held();
        }
        let merged = match self.pending.borrow().as_ref() {
            Some(g) if self.opts.merge && !self.tune.no_mlp_merge && independent(&g.jobs, &jobs) => {
                self.group_plan(g.jobs.iter().chain(jobs.iter()))
            }
            _ => None,
        };
        match merged {
            Some(plan) => {
                let mut p = self.pending.borrow_mut();
                let g = p.as_mut().expect("a merge needs a held-back group");
                g.jobs.extend(jobs);
                g.plan = plan;
            }
            None => {
                self.flush_held();
                *self.pending.borrow_mut() = Some(HeldBack { jobs, plan: alone });
            }
        }
        true
    }

    /// Draw the policy sample `s` in the held-back group's dispatch, from the head of the one-set
    /// tape job that computes `s.head` (the module header), if there is one without a sample,
    /// nothing else is held behind the group, the group has room for one more sample and its
    /// output bindings, and the sample is independent of the group's other work; `false`
    /// (nothing recorded) otherwise.
    pub(super) fn sample_in_forward(&self, s: &Sample) -> bool {
        let fuse = self.opts.fuse && !self.tune.no_forward_sample && self.opts.merge && !self.tune.no_mlp_merge;
        if !fuse || self.held_target.borrow().is_some() || self.held_op.borrow().is_some() {
            return false;
        }
        let mut pending = self.pending.borrow_mut();
        let Some(g) = pending.as_mut() else { return false };
        let outs: Vec<u64> = s.outs.iter().map(|o| o.id).collect();
        let room = g.jobs.iter().filter(|j| j.sample.is_some()).count() < MLP_SAMPLES;
        let free = room && g.jobs.iter().all(|j| j.reads().chain(j.writes()).all(|id| !outs.contains(&id)));
        let bindings = g.jobs.iter().map(MlpJob::n_outs).sum::<usize>() + 4 <= MLP_OUT_BINDINGS;
        let head = |j: &MlpJob| {
            j.out == MlpOut::Tape
                && j.sets.len() == 1
                && j.rows == s.rows
                && j.sizes[j.n_layers()] == 2 * s.act_dim
                && 2 * s.act_dim <= MLP_THIN
                && j.outs.last().is_some_and(|o| o.id == s.head.id)
                && j.sample.is_none()
        };
        let Some(j) = g.jobs.iter_mut().find(|j| head(j)).filter(|_| free && bindings && s.rows > 0) else {
            return false;
        };
        j.sample = Some(JobSample { words: s.words(), outs: s.outs.map(Raw::clone) });
        true
    }

    /// The last layer of `net` for every set of `sets` on `x` into `out` (set-major, `MlpOut::Sets`),
    /// in chunks of at most [`MLP_MAX_SETS`] sets; `false`, recording nothing, when the fused
    /// kernel does not take them (the sets use more buffers than it binds, say).
    pub(super) fn mlp_sets(&self, net: &MlpLayout, sets: &[(&Raw, usize)], x: &Raw, rows: usize, out: &Raw) -> bool {
        let jobs: Vec<MlpJob> = sets
            .chunks(MLP_MAX_SETS)
            .enumerate()
            .map(|(c, chunk)| {
                let at = MlpOut::Sets { offset: c * MLP_MAX_SETS * rows * net.out_dim() };
                MlpJob::new(net, chunk, x, rows, at, &[out])
            })
            .collect();
        if jobs.iter().any(|j| self.group_plan(std::iter::once(j)).is_none()) {
            return false;
        }
        for j in jobs {
            assert!(self.mlp_call(vec![j]), "fused MLP: a checked chunk was refused");
        }
        true
    }

    /// One `mlp.wgsl` dispatch running every job of `jobs` (sets numbered job after job) as
    /// `plan` says.
    /// Record a held-back group as its one dispatch ([`WgpuBackend::flush_held`]).
    pub(super) fn record_group(&self, g: HeldBack) {
        self.record_mlp(&g.jobs, g.plan);
    }

    fn record_mlp(&self, jobs: &[MlpJob], plan: MlpPlan) {
        let j0 = &jobs[0];
        let (rows, nl) = (j0.rows, j0.n_layers());
        let (mut xs, mut ps, mut outs): (Vec<&Raw>, Vec<&Raw>, Vec<&Raw>) = (
            Vec::with_capacity(MLP_INPUTS),
            Vec::with_capacity(MLP_PARAM_BINDINGS),
            Vec::with_capacity(MLP_OUT_BINDINGS),
        );
        let mut job_words = [0u32; 8 * MLP_JOBS];
        let mut set_info = [0u32; 12];
        let mut offs = [0u32; MLP_MAX_SETS];
        let mut smp: Vec<(u32, &JobSample)> = Vec::with_capacity(MLP_SAMPLES); // the sampled sets
        let mut s = 0;
        for (ji, j) in jobs.iter().enumerate() {
            if let Some(js) = &j.sample {
                smp.push((s as u32, js));
            }
            let (mode, out_off) = match j.out {
                MlpOut::Sets { offset } => (0, offset),
                MlpOut::Tape => (1, 0),
            };
            job_words[8 * ji..8 * ji + 8].copy_from_slice(&[
                slot_of(&mut xs, &j.x) as u32,
                mode,
                outs.len() as u32,
                s as u32,
                u32_of(j.sizes[0], "input width"),
                u32_of(j.sizes[nl], "output width"),
                u32_of(out_off, "output offset"),
                0,
            ]);
            outs.extend(j.outs.iter());
            for (p, off) in &j.sets {
                let b = slot_of(&mut ps, p) as u32;
                set_info[s / 4] |= (b | (ji as u32) << 3) << (8 * (s % 4));
                offs[s] = u32_of(*off, "parameter offset");
                s += 1;
            }
        }
        let mut w = Vec::with_capacity(4 + 8 + job_words.len() + set_info.len() + offs.len());
        w.extend([u32_of(rows, "rows"), nl as u32, s as u32, jobs.len() as u32]);
        let mut sizes = [0u32; 8];
        for (d, &w) in sizes.iter_mut().zip(&j0.sizes).take(nl).skip(1) {
            *d = u32_of(w, "layer size"); // the hidden widths (the ends are per job)
        }
        w.extend_from_slice(&sizes);
        w.extend_from_slice(&job_words);
        w.extend_from_slice(&set_info);
        w.extend_from_slice(&offs);
        if !smp.is_empty() {
            // mlp.wgsl's `smp`, three vec4s a sample: the set, its first output binding, then
            // Sample::words but its rows; no set matches an unused block.
            for i in 0..MLP_SAMPLES {
                match smp.get(i) {
                    Some(&(set, js)) => {
                        w.extend([set, outs.len() as u32]);
                        w.extend_from_slice(&js.words[1..]);
                        w.push(0);
                        outs.extend(js.outs.iter());
                    }
                    None => w.extend([u32::MAX; 12]),
                }
            }
        }
        let mut bufs: Vec<(u32, Access, Raw)> = Vec::with_capacity(MLP_INPUTS + MLP_PARAM_BINDINGS + MLP_OUT_BINDINGS);
        for i in 0..MLP_INPUTS {
            bufs.push((X_AT + i as u32, Access::Read, xs.get(i).copied().unwrap_or(xs[0]).clone()));
        }
        for i in 0..MLP_PARAM_BINDINGS {
            bufs.push((P_AT + i as u32, Access::Read, ps.get(i).copied().unwrap_or(ps[0]).clone()));
        }
        for o in 0..MLP_OUT_BINDINGS {
            let r = outs.get(o).map(|r| (*r).clone()).unwrap_or_else(|| self.dummy(o));
            bufs.push((O_AT + o as u32, Access::ReadWrite, r));
        }
        let refs: Vec<(u32, Access, &Raw)> = bufs.iter().map(|(b, a, r)| (*b, *a, r)).collect();
        self.dispatch(
            "mlp.wgsl",
            "mlp_forward",
            &[
                ("R", plan.r.into()),
                ("HMAX", plan.hmax.into()),
                ("BK", plan.bk.into()),
                ("THIN", (MLP_THIN as u32).into()),
                ("NP", (ps.len() as u32).into()),
                ("NO", (if outs.len() <= 8 { 8u32 } else { 16 }).into()),
                ("HV", u32::from(self.opts.mlp_quad).into()),
                ("HPAD", (if self.opts.mlp_pad { MLP_HPAD } else { 0 }).into()),
                ("WT", u32::from(self.opts.mlp_warp_tile).into()),
                ("WV", u32::from(self.opts.mlp_vec_stage).into()),
                ("HSK", u32::from(self.opts.mlp_head_skew).into()),
                ("SW", u32::from(self.opts.mlp_tile_switch).into()),
                ("SAMPLE", (smp.len() as u32).into()),
            ],
            words(&w),
            &refs,
            (u32_of(rows.div_ceil(plan.r as usize), "workgroups"), s as u32, 1),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::{TileKnobs, choose_tile};

    /// The row and depth knobs (the wide rule at its default grid).
    fn knobs(rows: Option<u32>, bk: Option<u32>) -> TileKnobs {
        TileKnobs { rows, bk, wide_at: None }
    }

    /// `ASAC_MLP_WIDE_AT=n`.
    fn wide_at(n: u32) -> TileKnobs {
        TileKnobs { wide_at: Some(n), ..TileKnobs::default() }
    }

    /// A device of `bytes` workgroup memory and the default grid.
    fn limits(bytes: u32) -> ::wgpu::Limits {
        ::wgpu::Limits { max_compute_workgroup_storage_size: bytes, ..::wgpu::Limits::default() }
    }

    /// A row-tile knob is followed where its tile fits; where it does not, the automatic tile
    /// runs and a note says so (the A/B would otherwise measure the default twice, unsaid).
    #[test]
    fn a_row_tile_that_does_not_fit_is_said() {
        // 256 wide, 16 deep: 32 rows need 4 · 48 · 260 = 49 920 bytes.
        let big = limits(65_536);
        assert_eq!(choose_tile(&big, knobs(Some(32), None), 256, 256, 14), (Some((32, 16)), None));
        assert_eq!(choose_tile(&big, knobs(None, None), 256, 256, 14).1, None);
        let (tile, note) = choose_tile(&limits(49_152), knobs(Some(32), None), 256, 256, 14);
        assert_eq!(tile, choose_tile(&limits(49_152), knobs(None, None), 256, 256, 14).0);
        assert_ne!(tile.unwrap().0, 32);
        let note = note.expect("a note");
        assert!(note.starts_with("ASAC_MLP_ROWS=32 does not fit a 256-wide fused forward"), "{note}");
        assert!(note.contains("49920 bytes") && note.contains("49152"), "{note}");
        // Where the grid is the reason, the rows are named.
        let short = ::wgpu::Limits { max_compute_workgroups_per_dimension: 4, ..big };
        let (tile, note) = choose_tile(&short, knobs(Some(4), None), 64, 32, 1);
        assert_eq!(tile, Some((8, 16)));
        assert!(note.unwrap().contains("32 rows (8 workgroups of 4 rows; the device allows 4"));
    }

    /// A k depth that leaves no row tile sends the forward to the per-layer chain, and says so
    /// when the knob chose it; the automatic depth says nothing.
    #[test]
    fn a_k_depth_that_leaves_no_tile_is_said() {
        let small = limits(32_768);
        // 256 wide: 4 rows 32 deep need 4 · 36 · 260 = 37 440 bytes; 16 deep 20 800.
        let (tile, note) = choose_tile(&small, knobs(None, Some(32)), 256, 256, 1);
        assert_eq!(tile, None);
        assert!(note.unwrap().starts_with("ASAC_MLP_BK=32 leaves no row tile for a 256-wide fused forward"));
        assert_eq!(choose_tile(&small, knobs(None, None), 256, 256, 1), (Some((4, 16)), None));
        assert_eq!(choose_tile(&limits(16), knobs(None, None), 256, 256, 1), (None, None));
    }

    /// The wide rule, with neither knob: a larger row tile at a shallower stage where the default
    /// depth does not fit it and it still fills the grid (≥ 128 workgroups): on 48 KiB at 256
    /// wide, 32 rows fit 8 deep (4 · 40 · 260 = 41 600 bytes), not 16 — so 4 096 rows, and a
    /// batch-1 024 step's two forwards (12 and 4 sets), take 32 × 8; at batch 256 (96 and 32
    /// workgroups at 32 rows) and 2 048 rows (64) the tile stays, and K = 20's 22 sets (176) take
    /// it; a knob turns the rule off, and so does a device where 32 rows fit the default depth
    /// already. `ASAC_MLP_WIDE_AT=N` sets the grid it needs (`0`: never).
    #[test]
    fn the_wide_rule_trades_depth_for_rows_on_full_grids() {
        let h100 = limits(49_152);
        let auto = knobs(None, None);
        assert_eq!(choose_tile(&h100, auto, 256, 4096, 1), (Some((32, 8)), None));
        assert_eq!(choose_tile(&h100, auto, 256, 1024, 12), (Some((32, 8)), None));
        assert_eq!(choose_tile(&h100, auto, 256, 1024, 4), (Some((32, 8)), None));
        assert_eq!(choose_tile(&h100, auto, 256, 256, 12), (Some((16, 16)), None));
        assert_eq!(choose_tile(&h100, auto, 256, 256, 22), (Some((32, 8)), None));
        assert_eq!(choose_tile(&h100, auto, 256, 256, 4), (Some((8, 16)), None));
        assert_eq!(choose_tile(&h100, auto, 256, 2048, 1), (Some((16, 16)), None));
        assert_eq!(choose_tile(&h100, knobs(None, Some(16)), 256, 4096, 1), (Some((16, 16)), None));
        assert_eq!(choose_tile(&h100, knobs(Some(16), None), 256, 4096, 1), (Some((16, 16)), None));
        assert_eq!(choose_tile(&limits(65_536), auto, 256, 4096, 1), (Some((32, 16)), None));
        // 64 wide: 32 rows fit 16 deep, so the row tile is the automatic one and 16 deep.
        assert_eq!(choose_tile(&h100, auto, 64, 4096, 1), (Some((32, 16)), None));
        // The grid it needs: 96 takes the batch-256 target sets' 32 rows, 0 turns it off.
        assert_eq!(choose_tile(&h100, wide_at(96), 256, 256, 12), (Some((32, 8)), None));
        assert_eq!(choose_tile(&h100, wide_at(96), 256, 256, 4), (Some((8, 16)), None));
        // K = 5's 7 sets: 8 rows (224 workgroups) by default; at 96, 16 rows at 16 deep (112).
        assert_eq!(choose_tile(&h100, auto, 256, 256, 7), (Some((8, 16)), None));
        assert_eq!(choose_tile(&h100, wide_at(96), 256, 256, 7), (Some((16, 16)), None));
        assert_eq!(choose_tile(&h100, wide_at(0), 256, 4096, 1), (Some((16, 16)), None));
    }
}
