//! Tensor-core probe: what a float16 precision mode could gain on the card. wgpu 30 reaches the
//! H100's tensor cores only through `EXPERIMENTAL_COOPERATIVE_MATRIX` with float16 inputs
//! (benches/NOTES.md "Tensor cores, checked"); this times a layer forward Y = X·Wᵀ at the
//! learner's shapes with the cooperative-matrix kernels of `benches/coop_probe.wgsl` against
//! `dense.wgsl`'s float32 tiled kernel (every automatic tiling, with the trainer's layouts; `auto`
//! marks the trainer's pick), all compiled without runtime checks as the CLI's are, on the same device in the same run.
//!
//! Each row: µs per dispatch over a chain of dependent dispatches (each writes Y, so wgpu puts a
//! barrier between them: the cost of one step of the learner's dependent chain) — wall clock
//! from finishing the recorded pass to its completion, and, where the adapter has timestamp
//! queries, the device's own time for the pass (timestamps at its two ends) and the host's
//! (recording, finishing and submitting the chain), which tell whether a short chain is bound by
//! the card or by the host — the GFLOP/s the wall time implies, and the worst error of one
//! dispatch against an f64 product of the float32 inputs, relative to Σₖ|x·w| (the scale of a
//! float32 dot product; float16 inputs alone give ≈ 2⁻¹¹ ≈ 5e-4).
//!
//! Beside them, `benches/kgroup_probe.wgsl`'s float32 kernels with the k loop split over groups
//! of invocations inside a workgroup (`KGROUPS`): whether shorter accumulator chains make the
//! latency-bound batch-256 products faster, in float32.
//!
//! Last, `benches/grid_probe.wgsl`: the same trivial phase of work, chained as dependent
//! dispatches and as phases of one dispatch separated by a barrier across the grid (an atomic
//! counter; every workgroup resident), on 16 to 128 workgroups — what a persistent kernel would
//! save per step of the learner's dependent chain, and whether its results hold (`@coherent`
//! data, and a copy without it).
//!
//! Run: `cargo bench --bench coop_probe` on a machine whose adapter offers the feature (or its
//! built binary, `target/release/deps/coop_probe-*`). On an adapter without them (lavapipe) it
//! prints the float32 rows only; with no adapter at all, `SKIP: …`.
//! `ASAC_PROBE_REPS` (default 200) sets the chain's length; `ASAC_PROBE_ONLY=products|grid`
//! runs one of the two tables.

use anyhow::{Context, Result, bail};
use asac_gpu::gpu::context::{GpuContext, ShaderChecks, info_is_software};
use asac_gpu::gpu::dense::{AUTO_TILES, Activation, DenseKernel, DenseOp, Gemm, Layouts, auto_tiling};
use asac_gpu::rng::Philox;
use std::time::Instant;

/// (rows M, outputs N, inputs K): a hidden layer at batch 256, 1 024 and 4 096, the K = 10 target
/// sets' 2 560 rows, and a 32-wide layer (the dispatch floor).
const SHAPES: [(u32, u32, u32); 5] =
    [(256, 256, 256), (1024, 256, 256), (4096, 256, 256), (2560, 256, 256), (32, 32, 32)];
/// The probe's kernels and their output block (rows = columns) per workgroup.
const COOP_ENTRIES: [(&str, u32); 4] = [("f16_1x1", 16), ("f16_2x2", 32), ("f32_1x1", 16), ("f32_2x2", 32)];

/// The float32 k-group kernels of `kgroup_probe.wgsl` (`(BM, BN, G, TM, TN)`: the output
/// block, the k groups, each invocation's outputs): G = 1 is the same kernel without the split.
const KGROUPS: [KGroups; 6] = [
    KGroups { bm: 32, bn: 32, g: 1, tm: 2, tn: 2 },
    KGroups { bm: 32, bn: 32, g: 4, tm: 4, tn: 4 },
    KGroups { bm: 32, bn: 32, g: 8, tm: 4, tn: 8 },
    KGroups { bm: 16, bn: 32, g: 8, tm: 4, tn: 4 },
    KGroups { bm: 16, bn: 16, g: 4, tm: 2, tn: 2 },
    KGroups { bm: 16, bn: 16, g: 16, tm: 4, tn: 4 },
];

#[derive(Clone, Copy)]
struct KGroups {
    bm: u32,
    bn: u32,
    g: u32,
    tm: u32,
    tn: u32,
}

impl KGroups {
    fn name(&self) -> String {
        format!("f32 k-groups {}×{} G={} ({}×{} each)", self.bm, self.bn, self.g, self.tm, self.tn)
    }

    /// Whether the shape divides into this kernel's blocks and k groups (four k per load).
    fn fits(&self, m: u32, n: u32, k: u32) -> bool {
        m.is_multiple_of(self.bm) && n.is_multiple_of(self.bn) && k.is_multiple_of(4 * self.g)
    }

    /// `kgroup_probe.wgsl` with this kernel's constants.
    fn source(&self) -> String {
        assert_eq!((self.bm / self.tm) * (self.bn / self.tn) * self.g, 256, "{}: not 256 invocations", self.name());
        let mut src = include_str!("kgroup_probe.wgsl").to_string();
        for (name, v) in [("BM", self.bm), ("BN", self.bn), ("G", self.g), ("TM", self.tm), ("TN", self.tn)] {
            let at = src.find(&format!("const {name}: u32 = ")).expect("the probe's const lines");
            let end = at + src[at..].find(';').expect("a const line ends");
            src.replace_range(at..end, &format!("const {name}: u32 = {v}u"));
        }
        src
    }
}

fn main() -> Result<()> {
    let only = std::env::var("ASAC_PROBE_ONLY").ok();
    let (products, grid) = match only.as_deref() {
        None => (true, true),
        Some("products") => (true, false),
        Some("grid") => (false, true),
        Some(v) => bail!("ASAC_PROBE_ONLY={v}: expected products or grid (unset: both tables)"),
    };
    let backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::PRIMARY);
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = backends;
    let instance = wgpu::Instance::new(desc);
    let need = wgpu::Features::EXPERIMENTAL_COOPERATIVE_MATRIX | wgpu::Features::SHADER_F16;
    let coherent = wgpu::Features::MEMORY_DECORATION_COHERENT;
    let mut adapters = pollster::block_on(instance.enumerate_adapters(backends));
    let f16_16 = |a: &wgpu::Adapter| {
        a.cooperative_matrix_properties().iter().any(|p| {
            (p.m_size, p.n_size, p.k_size) == (16, 16, 16)
                && p.ab_type == wgpu::CooperativeScalarType::F16
                && p.cr_type == wgpu::CooperativeScalarType::F32
        })
    };
    // The best adapter that offers them, else the best there is (float32 rows only: how the
    // harness itself is checked on lavapipe).
    adapters.sort_by_key(|a| info_is_software(&a.get_info()));
    let with_coop = adapters.iter().position(|a| a.features().contains(need) && f16_16(a));
    let coop_ok = with_coop.is_some();
    let Some(adapter) = with_coop.map(|i| adapters.swap_remove(i)).or_else(|| adapters.into_iter().next()) else {
        println!("SKIP: no wgpu adapter");
        return Ok(());
    };
    let info = adapter.get_info();
    println!("adapter: {} ({:?}, driver {} {})", info.name, info.backend, info.driver, info.driver_info);
    let ts = adapter.features() & wgpu::Features::TIMESTAMP_QUERY;
    let coherent = adapter.features() & coherent;
    let dd = wgpu::DeviceDescriptor {
        label: Some("coop probe"),
        required_features: ts | coherent | if coop_ok { need } else { wgpu::Features::empty() },
        required_limits: adapter.limits(),
        // SAFETY: the experimental feature is used only by this probe's four kernels, whose every
        // access lies inside its buffers for the shapes above (multiples of the 32×32 block).
        experimental_features: unsafe { wgpu::ExperimentalFeatures::enabled() },
        memory_hints: wgpu::MemoryHints::Performance,
        trace: wgpu::Trace::Off,
    };
    let (device, queue) = pollster::block_on(adapter.request_device(&dd)).context("opening the device")?;
    let mut ctx = GpuContext::from_device(device, queue, info);
    ctx.shader_checks = ShaderChecks::Off;
    let reps: u32 = std::env::var("ASAC_PROBE_REPS").ok().map_or(Ok(200), |v| v.parse()).context("ASAC_PROBE_REPS")?;
    let coop = if coop_ok {
        Some(Module::new(&ctx, "coop_probe.wgsl", include_str!("coop_probe.wgsl").into())?)
    } else {
        println!("cooperative matrices of 16×16×16 float16 → float32: not offered here; float32 rows only");
        None
    };
    let kgroups =
        KGROUPS.iter().map(|kg| Ok((*kg, Module::new(&ctx, &kg.name(), kg.source())?))).collect::<Result<Vec<_>>>()?;
    let clock = (!ts.is_empty()).then(|| Clock::new(&ctx));
    if clock.is_none() {
        println!("timestamp queries: not offered here; wall-clock column only");
    }
    if products {
        product_rows(&ctx, clock.as_ref(), reps, coop.as_ref(), &kgroups)?;
    }
    if grid {
        grid_rows(&ctx, clock.as_ref(), reps, !coherent.is_empty())?;
    }
    ctx.check()?;
    Ok(())
}

/// The products' table: every kernel at every shape of `SHAPES`.
fn product_rows(
    ctx: &GpuContext,
    clock: Option<&Clock>,
    reps: u32,
    coop: Option<&Module>,
    kgroups: &[(KGroups, Module)],
) -> Result<()> {
    println!("| M×N×K | kernel | µs/dispatch | device µs | host µs | GFLOP/s | max rel. error |");
    println!("|---|---|---:|---:|---:|---:|---:|");
    for (m, n, k) in SHAPES {
        let mut rng = Philox::new(7, u64::from(m));
        let x: Vec<f32> = (0..m * k).map(|_| rng.uniform_f32() * 2.0 - 1.0).collect();
        let w: Vec<f32> = (0..n * k).map(|_| (rng.uniform_f32() * 2.0 - 1.0) * 0.1).collect();
        let (want, scale) = reference(&x, &w, m, n, k);
        let bufs = Bufs::new(ctx, &x, &w, m, n, k)?;
        let flop = 2.0 * f64::from(m) * f64::from(n) * f64::from(k);
        let row = |name: &str, t: Timing, got: Vec<f32>| {
            let err =
                got.iter().zip(&want).zip(&scale).map(|((g, r), s)| (f64::from(*g) - r).abs() / s).fold(0.0, f64::max);
            let dev = t.device.map_or("—".into(), |d| format!("{d:.2}"));
            println!(
                "| {m}×{n}×{k} | {name} | {:.2} | {dev} | {:.2} | {:.0} | {err:.1e} |",
                t.wall,
                t.host,
                flop / t.wall * 1e-3
            );
        };
        let auto = auto_tiling(|t| n.div_ceil(t.bn) * m.div_ceil(t.bm));
        for t in &AUTO_TILES {
            let op = DenseOp::new(
                ctx,
                DenseKernel::Tiled(*t),
                Layouts::DEFAULT,
                Activation::Identity,
                Gemm::forward(m, k, n),
                &bufs.xf,
                &bufs.wf,
                None,
                &bufs.y,
                None,
            )?;
            let us = time(ctx, clock, reps, |p| op.encode(p))?;
            let got = once(ctx, &bufs.y, |p| op.encode(p))?;
            let tag = if *t == auto { " (auto)" } else { "" };
            row(&format!("f32 dense {}×{}{tag}", t.bm, t.bn), us, got);
        }
        for &(entry, block) in if coop.is_some() { COOP_ENTRIES.as_slice() } else { &[] } {
            let (pipeline, bind) = coop.expect("entries only with the module").bind(ctx, entry, &bufs)?;
            let groups = (n / block, m / block);
            let enc = |p: &mut wgpu::ComputePass<'_>| {
                p.set_pipeline(&pipeline);
                p.set_bind_group(0, &bind, &[]);
                p.dispatch_workgroups(groups.0, groups.1, 1);
            };
            let us = time(ctx, clock, reps, enc)?;
            let got = once(ctx, &bufs.y, enc)?;
            row(&format!("coop {entry}"), us, got);
        }
        for (kg, module) in kgroups {
            if !kg.fits(m, n, k) {
                continue;
            }
            let (pipeline, bind) = module.bind(ctx, "kgroups", &bufs)?;
            let enc = |p: &mut wgpu::ComputePass<'_>| {
                p.set_pipeline(&pipeline);
                p.set_bind_group(0, &bind, &[]);
                p.dispatch_workgroups(n / kg.bn, m / kg.bm, 1);
            };
            let us = time(ctx, clock, reps, enc)?;
            let got = once(ctx, &bufs.y, enc)?;
            row(&kg.name(), us, got);
        }
    }
    Ok(())
}

/// Workgroups of the grid-barrier rows: all resident at once on an H100 (132 SMs).
const GRID_WORKGROUPS: [u32; 3] = [16, 64, 128];
/// Loads a waiting workgroup spins before it counts a timeout (≈ 0.1 s on a card).
const GRID_SPIN_LIMIT: u32 = 1 << 20;

/// `grid_probe.wgsl`'s table: µs per phase of a dependent dispatch chain against phases of one
/// dispatch, per grid size, and whether each form's values are right.
fn grid_rows(ctx: &GpuContext, clock: Option<&Clock>, reps: u32, coherent: bool) -> Result<()> {
    let src = include_str!("grid_probe.wgsl");
    let mut forms = vec![("grid barrier, plain", Module::new(ctx, "grid probe plain", src.replace("@coherent ", ""))?)];
    if coherent {
        forms.insert(0, ("grid barrier, @coherent", Module::new(ctx, "grid probe", src.into())?));
    } else {
        println!("@coherent storage: not offered here; the grid barrier runs on plain storage only");
    }
    let chain_module = &forms[0].1;
    println!();
    println!("| workgroups | form | µs/phase | device µs | host µs | result |");
    println!("|---|---|---:|---:|---:|---|");
    for w in GRID_WORKGROUPS {
        let g = Grid::new(ctx, w, reps)?;
        let row = |name: &str, t: Timing, per: f64, result: String| {
            let dev = t.device.map_or("—".into(), |d| format!("{:.2}", d / per));
            println!("| {w} | {name} | {:.2} | {dev} | {:.2} | {result} |", t.wall / per, t.host / per);
        };
        // The chain: one phase per dispatch, reading va and writing vb, then the reverse.
        let (pipe, binds) = g.bind(ctx, chain_module, "chain", true)?;
        let turn = std::cell::Cell::new(0usize);
        let enc = |p: &mut wgpu::ComputePass<'_>| {
            p.set_pipeline(&pipe);
            p.set_bind_group(0, &binds[turn.get() % 2], &[]);
            p.dispatch_workgroups(w, 1, 1);
            turn.set(turn.get() + 1);
        };
        let t = time(ctx, clock, reps, enc)?;
        turn.set(0);
        let result = g.check(ctx, reps, |p| (0..reps).for_each(|_| enc(p)))?;
        row("dependent dispatches", t, 1.0, result);
        for (name, module) in &forms {
            let (pipe, binds) = g.bind(ctx, module, "phases", false)?;
            let enc = |p: &mut wgpu::ComputePass<'_>| {
                p.set_pipeline(&pipe);
                p.set_bind_group(0, &binds[0], &[]);
                p.dispatch_workgroups(w, 1, 1);
            };
            g.reset(ctx)?; // a timeout left by the form before would end every phase early
            let t = time(ctx, clock, 1, enc)?;
            let result = g.check(ctx, reps, enc)?;
            row(name, t, f64::from(reps), result);
        }
    }
    Ok(())
}

/// The buffers of one grid size: the uniform block (phases, spin limit), the barrier word and its
/// timeout count, and the two data buffers.
struct Grid {
    w: u32,
    uniform: wgpu::Buffer,
    bar: wgpu::Buffer,
    va: wgpu::Buffer,
    vb: wgpu::Buffer,
}

impl Grid {
    fn new(ctx: &GpuContext, w: u32, reps: u32) -> Result<Self> {
        let n = u64::from(w) * 256 * 4;
        Ok(Self {
            w,
            uniform: ctx.uniform_buffer("grid phases", &[reps, GRID_SPIN_LIMIT, 0, 0])?,
            bar: ctx.storage_buffer("grid barrier", 8)?,
            va: ctx.storage_buffer("grid va", n)?,
            vb: ctx.storage_buffer("grid vb", n)?,
        })
    }

    /// The entry's pipeline and its bind groups: (va, vb), and for the chain (which binds only
    /// the data) also (vb, va).
    fn bind(
        &self,
        ctx: &GpuContext,
        module: &Module,
        entry: &str,
        chain: bool,
    ) -> Result<(wgpu::ComputePipeline, Vec<wgpu::BindGroup>)> {
        let pipeline = module.pipeline(ctx, entry)?;
        let orders: &[[&wgpu::Buffer; 2]] =
            if chain { &[[&self.va, &self.vb], [&self.vb, &self.va]] } else { &[[&self.va, &self.vb]] };
        let binds = orders
            .iter()
            .map(|&[a, b]| {
                let entries = [&self.uniform, &self.bar, a, b]
                    .into_iter()
                    .zip(0..)
                    .skip(if chain { 2 } else { 0 })
                    .map(|(buf, binding)| wgpu::BindGroupEntry { binding, resource: buf.as_entire_binding() });
                ctx.scoped(&format!("bind group {entry}"), || {
                    ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                        label: Some(entry),
                        layout: &pipeline.get_bind_group_layout(0),
                        entries: &entries.collect::<Vec<_>>(),
                    })
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok((pipeline, binds))
    }

    /// The barrier word and its timeout count back to zero.
    fn reset(&self, ctx: &GpuContext) -> Result<()> {
        let mut e = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("grid reset") });
        e.clear_buffer(&self.bar, 0, None);
        Ok(ctx.submit_and_wait([e.finish()])?)
    }

    /// From a fresh start (va[j] = j, vb and the barrier zero), `reps` phases recorded by `enc`,
    /// read back against the values they must give: "ok", or what went wrong.
    fn check(&self, ctx: &GpuContext, reps: u32, enc: impl Fn(&mut wgpu::ComputePass<'_>)) -> Result<String> {
        let n = self.w * 256;
        ctx.queue.write_buffer(&self.va, 0, bytemuck::cast_slice(&(0..n).collect::<Vec<u32>>()));
        let mut e = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("grid check") });
        e.clear_buffer(&self.vb, 0, None);
        e.clear_buffer(&self.bar, 0, None);
        {
            let mut p = e
                .begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("grid check"), timestamp_writes: None });
            enc(&mut p);
        }
        ctx.submit_and_wait([e.finish()])?;
        let timeouts = ctx.read::<u32>(&self.bar)?[1];
        // After p phases, element g·256 + i holds its start value from workgroup (g + p) mod W,
        // plus p; it lies in vb after an odd number of phases, in va after an even one.
        let got = ctx.read::<u32>(if reps % 2 == 1 { &self.vb } else { &self.va })?;
        let wrong = (0..n)
            .filter(|&j| {
                let (g, i) = (j / 256, j % 256);
                got[j as usize] != ((g + reps) % self.w) * 256 + i + reps
            })
            .count();
        Ok(match (timeouts, wrong) {
            (0, 0) => "ok".into(),
            (0, _) => format!("WRONG: {wrong} of {n} values"),
            _ => format!("{timeouts} timeouts (not all workgroups resident): void"),
        })
    }
}

/// The f64 product of the float32 inputs and each output's scale Σₖ|x·w|.
fn reference(x: &[f32], w: &[f32], m: u32, n: u32, k: u32) -> (Vec<f64>, Vec<f64>) {
    let (m, n, k) = (m as usize, n as usize, k as usize);
    let mut y = vec![0.0; m * n];
    let mut s = vec![0.0; m * n];
    for i in 0..m {
        for j in 0..n {
            for kk in 0..k {
                let p = f64::from(x[i * k + kk]) * f64::from(w[j * k + kk]);
                y[i * n + j] += p;
                s[i * n + j] += p.abs();
            }
        }
    }
    (y, s.into_iter().map(|v| v.max(1e-30)).collect())
}

struct Bufs {
    uniform: wgpu::Buffer,
    xh: wgpu::Buffer,
    wh: wgpu::Buffer,
    xf: wgpu::Buffer,
    wf: wgpu::Buffer,
    y: wgpu::Buffer,
}

impl Bufs {
    fn new(ctx: &GpuContext, x: &[f32], w: &[f32], m: u32, n: u32, k: u32) -> Result<Self> {
        let half = |v: &[f32]| v.iter().map(|&f| half::f16::from_f32(f).to_bits()).collect::<Vec<u16>>();
        Ok(Self {
            uniform: ctx.uniform_buffer("probe dims", &[m, n, k, 0u32])?,
            xh: ctx.storage_buffer_init("probe x f16", &half(x))?,
            wh: ctx.storage_buffer_init("probe w f16", &half(w))?,
            xf: ctx.storage_buffer_init("probe x", x)?,
            wf: ctx.storage_buffer_init("probe w", w)?,
            y: ctx.storage_buffer("probe y", u64::from(m * n) * 4)?,
        })
    }
}

/// One of the probe's shader modules (`coop_probe.wgsl`, or `kgroup_probe.wgsl` specialised).
struct Module(wgpu::ShaderModule);

impl Module {
    fn new(ctx: &GpuContext, label: &str, source: String) -> Result<Self> {
        let desc = wgpu::ShaderModuleDescriptor { label: Some(label), source: wgpu::ShaderSource::Wgsl(source.into()) };
        let checks = ShaderChecks::Off.runtime_checks().expect("Off has a setting");
        // SAFETY: every loop of the probe's kernels is bounded (by K; the grid probe's by its phase
        // count and spin limit), and the shapes it runs keep every access in bounds (see `SHAPES`,
        // `KGroups::fits`; the grid probe's buffers hold 256 values per workgroup).
        let m = ctx.scoped(&format!("compiling {label}"), || unsafe {
            ctx.device.create_shader_module_trusted(desc, checks)
        })?;
        Ok(Self(m))
    }

    fn pipeline(&self, ctx: &GpuContext, entry: &str) -> Result<wgpu::ComputePipeline> {
        Ok(ctx.scoped(&format!("pipeline {entry}"), || {
            ctx.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: None,
                module: &self.0,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        })?)
    }

    fn bind(&self, ctx: &GpuContext, entry: &str, b: &Bufs) -> Result<(wgpu::ComputePipeline, wgpu::BindGroup)> {
        let pipeline = self.pipeline(ctx, entry)?;
        let (x, w) = if entry.starts_with("f16") { ((1, &b.xh), (2, &b.wh)) } else { ((3, &b.xf), (4, &b.wf)) };
        let entries = [(0, &b.uniform), x, w, (5, &b.y)]
            .map(|(binding, buf)| wgpu::BindGroupEntry { binding, resource: buf.as_entire_binding() });
        let bind = ctx.scoped(&format!("bind group {entry}"), || {
            ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(entry),
                layout: &pipeline.get_bind_group_layout(0),
                entries: &entries,
            })
        })?;
        Ok((pipeline, bind))
    }
}

/// Per dispatch of a chain, in µs: the best of five (after one warm-up chain) of each.
struct Timing {
    /// Finishing the recorded pass to the work's completion, over the chain.
    wall: f64,
    /// The device's time for the pass (its two timestamps), where the adapter has them.
    device: Option<f64>,
    /// The host's: recording the chain, finishing and submitting it.
    host: f64,
}

/// A pass's two timestamps and their way back.
struct Clock {
    queries: wgpu::QuerySet,
    resolve: wgpu::Buffer,
    period_ns: f64,
}

impl Clock {
    fn new(ctx: &GpuContext) -> Self {
        Clock {
            queries: ctx.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("probe pass"),
                ty: wgpu::QueryType::Timestamp,
                count: 2,
            }),
            resolve: ctx.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("probe resolve"),
                size: 16,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            }),
            period_ns: f64::from(ctx.queue.get_timestamp_period()),
        }
    }
}

/// Chains of `reps` dispatches in one pass: see [`Timing`].
fn time(
    ctx: &GpuContext,
    clock: Option<&Clock>,
    reps: u32,
    enc: impl Fn(&mut wgpu::ComputePass<'_>),
) -> Result<Timing> {
    if reps == 0 {
        bail!("ASAC_PROBE_REPS must be at least 1");
    }
    let per = |t: f64| t / f64::from(reps);
    let mut best = Timing { wall: f64::INFINITY, device: clock.map(|_| f64::INFINITY), host: f64::INFINITY };
    for round in 0..6 {
        let t_rec = Instant::now();
        let mut e = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("probe") });
        {
            let timestamp_writes = clock.map(|c| wgpu::ComputePassTimestampWrites {
                query_set: &c.queries,
                beginning_of_pass_write_index: Some(0),
                end_of_pass_write_index: Some(1),
            });
            let mut p = e.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("probe"), timestamp_writes });
            for _ in 0..reps {
                enc(&mut p);
            }
        }
        if let Some(c) = clock {
            e.resolve_query_set(&c.queries, 0..2, &c.resolve, 0);
        }
        let t0 = Instant::now();
        let idx = ctx.scoped("probe submit", || ctx.queue.submit([e.finish()]))?;
        let host = t_rec.elapsed().as_secs_f64() * 1e6;
        ctx.wait(Some(idx))?;
        let wall = t0.elapsed().as_secs_f64() * 1e6;
        let device = match clock {
            Some(c) => {
                let ticks: Vec<u64> = bytemuck::pod_collect_to_vec(&ctx.read_bytes(&c.resolve, 0, 16)?);
                Some(ticks[1].saturating_sub(ticks[0]) as f64 * c.period_ns / 1e3)
            }
            None => None,
        };
        if round > 0 {
            best.wall = best.wall.min(per(wall));
            best.host = best.host.min(per(host));
            best.device = best.device.zip(device).map(|(b, d)| b.min(per(d)));
        }
    }
    Ok(best)
}

/// One dispatch into a zeroed Y, read back.
fn once(ctx: &GpuContext, y: &wgpu::Buffer, enc: impl Fn(&mut wgpu::ComputePass<'_>)) -> Result<Vec<f32>> {
    let mut e = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("probe once") });
    e.clear_buffer(y, 0, None);
    {
        let mut p =
            e.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("probe once"), timestamp_writes: None });
        enc(&mut p);
    }
    ctx.submit_and_wait([e.finish()])?;
    Ok(ctx.read(y)?)
}
