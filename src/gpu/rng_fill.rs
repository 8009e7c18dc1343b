//! `shaders/rng_fill.wgsl`: fill a GPU buffer with Philox draws (raw words, uniforms, indices
//! below n, or normals) from one `(seed, stream)` starting at a counter — the GPU twin of reading
//! [`crate::rng::Philox`] sequentially from that counter.

use std::sync::Arc;

use crate::gpu::context::{GpuContext, GpuError, Result};
use crate::gpu::pipelines::Pipeline;
use crate::gpu::shaders::SpecValue;

/// What to write for each word.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FillKind {
    /// The raw `u32` words.
    Blocks,
    /// `rng::uniform_f32(word)` (f32 bits).
    Uniform,
    /// `rng::below(n, word)`.
    Below(u32),
    /// `rng::normal_pair(w0, w1)`, `rng::normal_pair(w2, w3)` per block (f32 bits).
    Normal,
}

impl FillKind {
    fn entry(self) -> &'static str {
        match self {
            FillKind::Blocks => "fill_blocks",
            FillKind::Uniform => "fill_uniform",
            FillKind::Below(_) => "fill_below",
            FillKind::Normal => "fill_normal",
        }
    }
}

/// The uniform block of `rng_fill.wgsl` (`FillParams`).
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct FillParams {
    pub seed: [u32; 2],
    pub stream: [u32; 2],
    pub counter: [u32; 2],
    pub n: u32,
    pub below_n: u32,
    pub out_offset: u32,
    pub step: u32,
    pub elem_offset: u32,
    pub _pad: u32,
}

fn split(x: u64) -> [u32; 2] {
    [x as u32, (x >> 32) as u32]
}

const WG: u32 = 64;

/// One recorded fill: `n` words into `out[out_offset..]`.
pub struct RngFillOp {
    pipeline: Arc<Pipeline>,
    bind: wgpu::BindGroup,
    /// The parameter block; [`RngFillOp::set_counter`] rewrites it between submissions.
    pub params: wgpu::Buffer,
    values: FillParams,
    groups: (u32, u32, u32),
}

impl RngFillOp {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        ctx: &GpuContext,
        kind: FillKind,
        seed: u64,
        stream: u64,
        counter: u64,
        n: u32,
        out: &wgpu::Buffer,
        out_offset: u32,
    ) -> Result<Self> {
        if (out_offset as u64 + n as u64) * 4 > out.size() {
            return Err(GpuError::Invalid(format!(
                "rng fill of {n} words at {out_offset} overflows a {}-byte buffer",
                out.size()
            )));
        }
        if let FillKind::Below(0) = kind {
            return Err(GpuError::Invalid("rng fill below 0".into()));
        }
        let values = FillParams {
            seed: split(seed),
            stream: split(stream),
            counter: split(counter),
            n,
            below_n: if let FillKind::Below(b) = kind { b } else { 0 },
            out_offset,
            step: 0,
            elem_offset: 0,
            _pad: 0,
        };
        let pipeline = ctx.pipelines.get(ctx, "rng_fill.wgsl", kind.entry(), &[("WG", SpecValue::U32(WG))])?;
        let params = ctx.uniform_buffer("rng_fill params", &values)?;
        let bind = pipeline.bind(ctx, "rng_fill", &[&params, out])?;
        let threads = n.div_ceil(4);
        let groups = crate::gpu::grid_1d(threads.div_ceil(WG), ctx.limits.max_compute_workgroups_per_dimension);
        Ok(Self { pipeline, bind, params, values, groups })
    }

    /// Move the fill to another block counter (takes effect for work submitted afterwards).
    pub fn set_counter(&mut self, ctx: &GpuContext, counter: u64) {
        self.values.counter = split(counter);
        ctx.queue.write_buffer(&self.params, 0, bytemuck::bytes_of(&self.values));
    }

    pub fn encode(&self, pass: &mut wgpu::ComputePass<'_>) {
        pass.set_pipeline(&self.pipeline.pipeline);
        pass.set_bind_group(0, &self.bind, &[]);
        pass.dispatch_workgroups(self.groups.0, self.groups.1, self.groups.2);
    }
}

/// Run one fill and read it back (for tests and tools; blocks).
pub fn fill_host(ctx: &GpuContext, kind: FillKind, seed: u64, stream: u64, counter: u64, n: u32) -> Result<Vec<u32>> {
    let out = ctx.storage_buffer("rng_fill out", n as u64 * 4)?;
    let op = RngFillOp::new(ctx, kind, seed, stream, counter, n, &out, 0)?;
    let mut enc = ctx.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("rng_fill") });
    {
        let mut pass =
            enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("rng_fill"), timestamp_writes: None });
        op.encode(&mut pass);
    }
    ctx.submit_and_wait([enc.finish()])?;
    let mut v: Vec<u32> = ctx.read(&out)?;
    v.truncate(n as usize);
    Ok(v)
}
