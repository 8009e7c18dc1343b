//! Compute pipelines, built on first use and cached per device, keyed by
//! `(shader file, entry point, specialisation)`. Shader modules are cached by
//! `(shader file, specialisation)` so that the entry points of one specialised file share a module.
//!
//! Two kinds of layout (both: everything in bind group 0):
//! * automatic ([`PipelineCache::get`]): wgpu derives the layout from what the entry point uses;
//!   for ops recorded once against fixed buffers ([`crate::gpu::dense::DenseOp`]);
//! * explicit ([`PipelineCache::get_explicit`]): a [`Signature`] lists `(binding, Access)`; the
//!   layout is cached per signature, so every pipeline with the same signature shares one
//!   `BindGroupLayout` (and bind groups). The wgpu backend uses this with a dynamic-offset uniform
//!   at binding 0, so one bind group serves every dispatch whatever its scalar parameters.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use crate::gpu::context::{GpuContext, Result};
use crate::gpu::shaders::{self, SpecValue};

/// A specialisation, normalised (sorted by name) so that equal sets hash equally.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SpecKey(Vec<(String, (u8, u32))>);

impl SpecKey {
    pub fn new(spec: &[(&str, SpecValue)]) -> Self {
        let mut v: Vec<_> = spec.iter().map(|(n, x)| (n.to_string(), x.key())).collect();
        v.sort();
        Self(v)
    }
}

/// How a binding is accessed (explicit layouts).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Access {
    /// A uniform buffer bound with a dynamic offset.
    UniformDynamic,
    /// `var<storage, read>`.
    Read,
    /// `var<storage, read_write>`.
    ReadWrite,
}

/// An explicit layout: `(binding, access)`, sorted by binding.
pub type Signature = Vec<(u32, Access)>;

/// A compiled pipeline and its bind group layout.
#[derive(Clone, Debug)]
pub struct Pipeline {
    pub pipeline: wgpu::ComputePipeline,
    pub layout: wgpu::BindGroupLayout,
    /// The explicit signature, if any.
    pub signature: Option<Signature>,
}

impl Pipeline {
    /// A bind group for group 0 with `buffers[i]` (whole) at binding `i`.
    pub fn bind(&self, ctx: &GpuContext, label: &str, buffers: &[&wgpu::Buffer]) -> Result<wgpu::BindGroup> {
        let entries: Vec<wgpu::BindGroupEntry<'_>> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
            .collect();
        ctx.scoped(&format!("creating bind group '{label}'"), || {
            ctx.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(label),
                layout: &self.layout,
                entries: &entries,
            })
        })
    }
}

type ModuleKey = (&'static str, SpecKey);
type PipelineKey = (&'static str, &'static str, SpecKey, Option<Signature>);

/// The cache. Lives in [`GpuContext::pipelines`].
#[derive(Default)]
pub struct PipelineCache {
    modules: Mutex<HashMap<ModuleKey, wgpu::ShaderModule>>,
    pipelines: Mutex<HashMap<PipelineKey, Arc<Pipeline>>>,
    layouts: Mutex<HashMap<Signature, (wgpu::BindGroupLayout, wgpu::PipelineLayout)>>,
}

impl PipelineCache {
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of pipelines built so far.
    pub fn len(&self) -> usize {
        self.pipelines.lock().unwrap_or_else(|p| p.into_inner()).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn module(&self, ctx: &GpuContext, shader: &'static str, spec: &[(&str, SpecValue)]) -> Result<wgpu::ShaderModule> {
        let key = (shader, SpecKey::new(spec));
        if let Some(m) = self.modules.lock().unwrap_or_else(|p| p.into_inner()).get(&key) {
            return Ok(m.clone());
        }
        let source = shaders::compose(shader, spec)?;
        let desc =
            wgpu::ShaderModuleDescriptor { label: Some(shader), source: wgpu::ShaderSource::Wgsl(source.into()) };
        let module =
            ctx.scoped(&format!("compiling shader {shader} {spec:?}"), || match ctx.shader_checks.runtime_checks() {
                None => ctx.device.create_shader_module(desc),
                // SAFETY: every loop in shaders/ is bounded by its uniform or specialised sizes, every
                // divisor is a nonzero constant or a size the host asserts nonzero, and the indices are
                // checked by the test suite under `ShaderChecks::All` (see there).
                Some(checks) => unsafe { ctx.device.create_shader_module_trusted(desc, checks) },
            })?;
        self.modules.lock().unwrap_or_else(|p| p.into_inner()).insert(key, module.clone());
        Ok(module)
    }

    /// The pipeline of `entry` in `shader` specialised by `spec` (automatic layout), built on
    /// first use.
    pub fn get(
        &self,
        ctx: &GpuContext,
        shader: &'static str,
        entry: &'static str,
        spec: &[(&str, SpecValue)],
    ) -> Result<Arc<Pipeline>> {
        self.build(ctx, shader, entry, spec, None)
    }

    /// The pipeline of `entry` in `shader` specialised by `spec`, with the explicit layout `sig`.
    pub fn get_explicit(
        &self,
        ctx: &GpuContext,
        shader: &'static str,
        entry: &'static str,
        spec: &[(&str, SpecValue)],
        sig: &[(u32, Access)],
    ) -> Result<Arc<Pipeline>> {
        let mut s = sig.to_vec();
        s.sort();
        self.build(ctx, shader, entry, spec, Some(s))
    }

    /// The bind group layout and pipeline layout of an explicit signature (cached).
    pub fn layout(
        &self,
        ctx: &GpuContext,
        sig: &[(u32, Access)],
    ) -> Result<(wgpu::BindGroupLayout, wgpu::PipelineLayout)> {
        let mut sig: Signature = sig.to_vec();
        sig.sort();
        if let Some(l) = lock(&self.layouts).get(&sig) {
            return Ok(l.clone());
        }
        let entries: Vec<wgpu::BindGroupLayoutEntry> = sig
            .iter()
            .map(|&(binding, access)| wgpu::BindGroupLayoutEntry {
                binding,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: match access {
                        Access::UniformDynamic => wgpu::BufferBindingType::Uniform,
                        Access::Read => wgpu::BufferBindingType::Storage { read_only: true },
                        Access::ReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
                    },
                    has_dynamic_offset: access == Access::UniformDynamic,
                    min_binding_size: None,
                },
                count: None,
            })
            .collect();
        let l = ctx.scoped(&format!("creating bind group layout {sig:?}"), || {
            let bgl = ctx.device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some("explicit"),
                entries: &entries,
            });
            let pl = ctx.device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some("explicit"),
                bind_group_layouts: &[Some(&bgl)],
                immediate_size: 0,
            });
            (bgl, pl)
        })?;
        lock(&self.layouts).insert(sig, l.clone());
        Ok(l)
    }

    fn build(
        &self,
        ctx: &GpuContext,
        shader: &'static str,
        entry: &'static str,
        spec: &[(&str, SpecValue)],
        sig: Option<Signature>,
    ) -> Result<Arc<Pipeline>> {
        let key = (shader, entry, SpecKey::new(spec), sig.clone());
        if let Some(p) = lock(&self.pipelines).get(&key) {
            return Ok(p.clone());
        }
        let explicit = match &sig {
            Some(s) => Some(self.layout(ctx, s)?),
            None => None,
        };
        let module = self.module(ctx, shader, spec)?;
        let pipeline = ctx.scoped(&format!("building pipeline {shader}:{entry} {spec:?}"), || {
            ctx.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: explicit.as_ref().map(|(_, pl)| pl),
                module: &module,
                entry_point: Some(entry),
                compilation_options: wgpu::PipelineCompilationOptions::default(),
                cache: None,
            })
        })?;
        let layout = match explicit {
            Some((bgl, _)) => bgl,
            None => pipeline.get_bind_group_layout(0),
        };
        let p = Arc::new(Pipeline { pipeline, layout, signature: sig });
        lock(&self.pipelines).insert(key, p.clone());
        Ok(p)
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}
