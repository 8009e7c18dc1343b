//! The GPU context: adapter listing and choice, software detection, errors as values (validation
//! errors and bad adapter names become `GpuError`s, not panics), device injection, pipeline cache.
//! Skips with "SKIP: no wgpu adapter" when there is none.

use asac_gpu::gpu::context::{GpuContext, GpuError, GpuOptions, adapters, test_context};
use asac_gpu::gpu::shaders::SpecValue;

#[test]
fn listing_and_choice() {
    let Some(ctx) = test_context() else { return };
    let list = adapters(None);
    assert!(!list.is_empty());
    for a in &list {
        println!("adapter: {a}");
    }
    assert!(list.iter().any(|a| a.name == ctx.info.name));
    println!("chosen: {} (software: {})", ctx.summary(), ctx.is_software());
    if ctx.info.name.contains("llvmpipe") {
        assert!(ctx.is_software());
    }
    // Choosing by a substring of the name, case-insensitively.
    let by_name =
        GpuContext::new(&GpuOptions { adapter: Some(ctx.info.name.to_uppercase()), ..Default::default() }).unwrap();
    assert_eq!(by_name.info.name, ctx.info.name);
    // The device got the adapter's real limits, not WebGPU's defaults.
    let alimits = by_name.adapter.as_ref().unwrap().limits();
    assert_eq!(by_name.device.limits().max_storage_buffer_binding_size, alimits.max_storage_buffer_binding_size);
}

/// A Vulkan adapter reports its device-local memory (what the learner's memory check compares a
/// run's total against), and `asac-gpu info` lists it.
#[test]
fn device_memory_is_reported_on_vulkan() {
    let Some(ctx) = test_context() else { return };
    let mem = ctx.device_memory();
    println!("{}: device-local memory {mem:?}", ctx.info.name);
    let listed = adapters(None).into_iter().find(|a| a.name == ctx.info.name).unwrap();
    let caps = listed.caps.unwrap();
    if ctx.info.backend == wgpu::Backend::Vulkan {
        let mem = mem.expect("a Vulkan adapter reports its heaps");
        assert!((1 << 28..1 << 50).contains(&mem), "implausible device-local memory: {mem} bytes");
        assert!(caps.contains(&format!("device-local memory: {};", asac_gpu::backend::gb(mem))), "{caps}");
    } else {
        assert_eq!(mem, None);
        assert!(caps.contains("device-local memory: not reported"), "{caps}");
    }
}

#[test]
fn unknown_adapter_is_a_clear_error() {
    let Some(_) = test_context() else { return };
    let e = GpuContext::new(&GpuOptions { adapter: Some("no-such-gpu-xyz".into()), ..Default::default() }).unwrap_err();
    assert!(matches!(e, GpuError::NoMatchingAdapter { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains("no-such-gpu-xyz") && msg.contains("available"), "{msg}");
    if adapters(None).iter().all(|a| a.software) {
        let e = GpuContext::new(&GpuOptions { require_hardware: true, ..Default::default() }).unwrap_err();
        assert!(e.to_string().contains("hardware"), "{e}");
    }
}

#[test]
fn validation_errors_are_values() {
    let Some(ctx) = test_context() else { return };
    // A bind group whose storage binding is a uniform-only buffer: a validation error, caught.
    let p = ctx.pipelines.get(ctx, "rng_fill.wgsl", "fill_blocks", &[("WG", SpecValue::U32(64))]).unwrap();
    let u = ctx.uniform_buffer("u", &[0u32; 12]).unwrap();
    let e = p.bind(ctx, "bad", &[&u, &u]).unwrap_err();
    assert!(matches!(e, GpuError::Validation { .. }), "{e}");
    println!("caught: {e}");
    // Specialising a constant that does not exist, and an unknown shader.
    assert!(ctx.pipelines.get(ctx, "rng_fill.wgsl", "fill_blocks", &[("NOPE", SpecValue::U32(1))]).is_err());
    assert!(ctx.pipelines.get(ctx, "nope.wgsl", "main", &[]).is_err());
    // A missing entry point.
    let e = ctx.pipelines.get(ctx, "rng_fill.wgsl", "no_such_entry", &[]).unwrap_err();
    assert!(matches!(e, GpuError::Validation { .. }), "{e}");
    // The context is still usable afterwards.
    ctx.check().unwrap();
    let out = asac_gpu::gpu::rng_fill::fill_host(ctx, asac_gpu::gpu::rng_fill::FillKind::Blocks, 0, 0, 0, 4).unwrap();
    assert_eq!(out[0], 0x6627e8d5);
}

#[test]
fn pipelines_are_cached() {
    let Some(ctx) = test_context() else { return };
    let spec = [("WG", SpecValue::U32(32))];
    let a = ctx.pipelines.get(ctx, "rng_fill.wgsl", "fill_uniform", &spec).unwrap();
    let n = ctx.pipelines.len();
    let b = ctx.pipelines.get(ctx, "rng_fill.wgsl", "fill_uniform", &spec).unwrap();
    assert!(std::sync::Arc::ptr_eq(&a, &b));
    assert_eq!(ctx.pipelines.len(), n);
    let c = ctx.pipelines.get(ctx, "rng_fill.wgsl", "fill_uniform", &[("WG", SpecValue::U32(64))]).unwrap();
    assert!(!std::sync::Arc::ptr_eq(&a, &c));
}

#[test]
fn injected_device() {
    let Some(shared) = test_context() else { return };
    let adapter = shared.adapter.as_ref().unwrap();
    let (device, queue) = pollster::block_on(adapter.request_device(&Default::default())).unwrap();
    let ctx = GpuContext::from_device(device, queue, adapter.get_info());
    assert!(ctx.instance.is_none());
    let buf = ctx.storage_buffer_init("x", &[1.0f32, 2.0, 3.0]).unwrap();
    assert_eq!(ctx.read::<f32>(&buf).unwrap(), [1.0, 2.0, 3.0]);
    // Device loss surfaces as an error at the next check.
    ctx.device.destroy();
    let _ = ctx.device.poll(wgpu::PollType::Poll);
    let e = ctx.check().unwrap_err();
    assert!(matches!(e, GpuError::DeviceLost { .. }), "{e}");
}
