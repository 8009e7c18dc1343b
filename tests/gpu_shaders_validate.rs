//! Every file in `shaders/` parses and validates with naga (no GPU needed), both as composed with
//! its default specialisation and with the specialisations the kernels use; and the registry in
//! `gpu::shaders::SHADERS` lists exactly the files of the directory. The benchmarks' own shaders
//! (`benches/*.wgsl`, outside the trainer) validate too.

use asac_gpu::gpu::dense::{
    Activation, DenseKernel, DensePlan, Gemm, KGROUP_TILE, KGROUP_WIDE_TILES, Layouts, SPLIT_THIN_TILE, SplitPlan,
    THIN_KGROUP_TILE, THIN_TILE, Tiling,
};
use asac_gpu::gpu::shaders::{self, SpecValue};
use wgpu::naga;

fn validate(label: &str, src: &str) -> (naga::Module, naga::valid::ModuleInfo) {
    let module = naga::front::wgsl::parse_str(src)
        .unwrap_or_else(|e| panic!("{label}: WGSL parse error:\n{}", e.emit_to_string(src)));
    let info = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
        .validate(&module)
        .unwrap_or_else(|e| panic!("{label}: naga validation error:\n{}", e.emit_to_string(src)));
    (module, info)
}

#[test]
fn registry_matches_directory() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut on_disk: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.ends_with(".wgsl"))
        .collect();
    on_disk.sort();
    let mut listed: Vec<String> = shaders::SHADERS.iter().map(|(n, _)| n.to_string()).collect();
    listed.sort();
    assert_eq!(on_disk, listed, "shaders/ and gpu::shaders::SHADERS disagree");
    for (name, text) in shaders::SHADERS {
        let disk = std::fs::read_to_string(dir.join(name)).unwrap();
        assert_eq!(&disk, text, "{name}: stale include_str! (rebuild)");
    }
}

#[test]
fn every_shader_validates_with_defaults() {
    for (name, _) in shaders::SHADERS {
        let src = shaders::compose(name, &[]).unwrap();
        validate(name, &src);
    }
}

#[test]
fn specialisations_validate() {
    let u = SpecValue::U32;
    let mut cases: Vec<(&str, Vec<(&str, SpecValue)>)> = vec![("rng_fill.wgsl", vec![("WG", u(256))])];
    // dense.wgsl: the specialisations `DensePlan` makes — the one function the backend and
    // `DenseOp` use — at each kind of tiling, with every layout and with none, for k-contiguous
    // and m/n-contiguous operands.
    let tilings = [
        Tiling { bm: 64, bn: 64, bk: 16, tm: 4, tn: 4, kg: 1 },
        Tiling { bm: 32, bn: 32, bk: 8, tm: 2, tn: 4, kg: 1 },
        Tiling { bm: 32, bn: 64, bk: 32, tm: 2, tn: 4, kg: 1 },
        Tiling { bm: 128, bn: 64, bk: 8, tm: 8, tn: 4, kg: 1 },
        Tiling { bm: 16, bn: 16, bk: 16, tm: 1, tn: 1, kg: 1 },
        Tiling { bm: 16, bn: 64, bk: 64, tm: 1, tn: 4, kg: 1 },
        Tiling { bm: 48, bn: 32, bk: 16, tm: 6, tn: 4, kg: 1 },
        Tiling { bm: 16, bn: 16, bk: 16, tm: 4, tn: 4, kg: 1 },
        THIN_TILE,
    ];
    let gemms = [
        (Gemm::forward(70, 33, 65).bias(0), Activation::Relu),
        (Gemm::data_grad(70, 33, 65).relu_mask(0), Activation::Identity),
        (Gemm::plain(33, 21, 40, (1, 33), (1, 21), (21, 1)), Activation::Identity),
    ];
    // wgpu's defaults, with the 48 KiB of workgroup memory and the 1 024 invocations per
    // workgroup the H100 and lavapipe have.
    let limits = wgpu::Limits {
        max_compute_workgroup_storage_size: 48 << 10,
        max_compute_invocations_per_workgroup: 1024,
        ..wgpu::Limits::default()
    };
    for kernel in std::iter::once(DenseKernel::Naive).chain(tilings.map(DenseKernel::Tiled)) {
        for layouts in [Layouts::ALL, Layouts::NONE] {
            for (g, act) in gemms {
                let plan = DensePlan::with_layouts(&limits, kernel, layouts, act, &g).unwrap();
                cases.push(("dense.wgsl", plan.spec));
            }
        }
    }
    // k-split products (`SplitPlan`): both passes' specialisations, single and paired.
    for (t, ranges) in [(tilings[0], 3), (SPLIT_THIN_TILE, 2)] {
        let g = Gemm::weight_grad(300, 33, 65).ones_column(0);
        let sp = SplitPlan::new(&limits, t, ranges, Layouts::DEFAULT, Activation::Identity, &g).unwrap();
        for pair in [0, 1] {
            for mut spec in [sp.partial.spec.clone(), sp.sum.spec.clone()] {
                spec.push(("PAIR", u(pair)));
                cases.push(("dense.wgsl", spec));
            }
        }
    }
    for (pair, dual, sum, beside, two, tgb) in [
        (1, 0, 0, 0, 0, 0),
        (1, 0, 1, 0, 0, 0),
        (0, 1, 0, 0, 0, 0),
        (1, 1, 0, 0, 0, 0),
        (1, 1, 0, 1, 0, 0),
        (0, 1, 0, 1, 0, 0),
        (1, 1, 0, 0, 1, 0),
        (1, 1, 1, 1, 0, 0),
        (1, 1, 1, 1, 0, 1), // the summed action gradient with the tanh-Gaussian backward
    ] {
        cases.push((
            "dense.wgsl",
            vec![
                ("HEAD", u(0)),
                ("TGB", u(tgb)),
                ("PAIR", u(pair)),
                ("DUAL", u(dual)),
                ("SUM", u(sum)),
                ("BESIDE", u(beside)),
                ("TWO", u(two)),
                ("A_KC", u(2)),
                ("B_KC", u(2)),
                ("AV", u(1)),
                ("BV", u(1)),
                ("DW", u(1)),
                ("TPAD", u(4)),
            ],
        ));
    }
    // The ranged order (`Gemm::ranged`): naive, a tiling summing its ranges one after another,
    // and the k-group forms, alone and in the paired / dual / summed dispatches they run in; the
    // ranged column sum.
    let ranged = Gemm::data_grad(70, 33, 65).relu_mask(0).ranged();
    let forms = [THIN_KGROUP_TILE, KGROUP_TILE, KGROUP_WIDE_TILES[0], KGROUP_WIDE_TILES[1]];
    for kernel in [DenseKernel::Naive, DenseKernel::Tiled(tilings[0])].into_iter().chain(forms.map(DenseKernel::Tiled))
    {
        let plan = DensePlan::with_layouts(&limits, kernel, Layouts::DEFAULT, Activation::Identity, &ranged).unwrap();
        for extra in [&[][..], &[("PAIR", u(1)), ("SUM", u(1))], &[("PAIR", u(1)), ("DUAL", u(1)), ("BESIDE", u(1))]] {
            cases.push(("dense.wgsl", plan.spec.iter().cloned().chain(extra.iter().cloned()).collect()));
        }
    }
    cases.push(("reduce.wgsl", vec![("RANGED", u(1))]));
    // The critics' hidden layers' backward with their rank-one heads above (tiled and naive).
    for tiled in [true, false] {
        let mut spec = vec![("HEAD", u(1)), ("PAIR", u(1)), ("DUAL", u(1)), ("BESIDE", u(1))];
        if tiled {
            spec.extend([("A_KC", u(2)), ("B_KC", u(2)), ("BV", u(1)), ("TPAD", u(4))]);
        }
        cases.push(("dense.wgsl", spec));
    }
    // The soft losses: either or both, alone, after the critics' loss, before the temperature's.
    for (value, policy) in [(1, 0), (0, 1), (1, 1)] {
        for (critic, alpha) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
            let spec = [("VALUE", value), ("POLICY", policy), ("CRITIC", critic), ("ALPHA", alpha)];
            cases.push(("reduce.wgsl", [("SOFT", u(1))].into_iter().chain(spec.map(|(n, v)| (n, u(v)))).collect()));
        }
    }
    for twin in [0, 1] {
        cases.push(("reduce.wgsl", vec![("SETS", u(1)), ("TWIN", u(twin))]));
        // The critics' loss forming the averaged target beside the soft losses and the temperature's.
        let spec = vec![("SOFT", u(1)), ("CRITIC", u(1)), ("ALPHA", u(1)), ("SETS", u(1)), ("TWIN", u(twin))];
        cases.push(("reduce.wgsl", spec));
    }
    // The reductions' subgroup tail at lavapipe's and NVIDIA's subgroup sizes, and a whole
    // workgroup of one subgroup.
    cases.push(("policy.wgsl", vec![("TWO", u(1))])); // two samples in one dispatch
    cases.push(("adam.wgsl", vec![("EXP", u(1))])); // Adam with the temperature's exp
    // Adam with the next step's minibatch beside it: SAC-v1's (one Polyak target, six outputs)
    // and SAC-v2's with the temperature (two targets, seven outputs), and every binding present.
    let joined = |exp, t: [u32; 4], d6, d7| {
        let mut v = vec![("GATHER", u(1)), ("GB", u(22)), ("EXP", u(exp)), ("G_S5", u(0)), ("G_D6", u(d6))];
        v.extend([("G_D7", u(d7)), ("T0", u(t[0])), ("T1", u(t[1])), ("T2", u(t[2])), ("T3", u(t[3]))]);
        v
    };
    cases.push(("adam.wgsl", joined(0, [0, 0, 0, 1], 0, 0)));
    cases.push(("adam.wgsl", joined(1, [1, 1, 0, 0], 1, 0)));
    cases.push(("adam.wgsl", joined(1, [1, 1, 1, 1], 1, 1)));
    cases.push(("gather.wgsl", vec![("G_S5", u(0)), ("G_D6", u(0)), ("G_D7", u(0))]));
    for (wg, sg) in [(256, 8), (256, 32), (32, 32)] {
        cases.push(("reduce.wgsl", vec![("WG", u(wg)), ("SG", u(sg)), ("SETS", u(1)), ("TWIN", u(1))]));
    }
    cases.push(("mlp.wgsl", vec![("R", u(32)), ("HMAX", u(320)), ("BK", u(16))]));
    cases.push(("mlp.wgsl", vec![("R", u(8)), ("HMAX", u(64))]));
    cases.push(("mlp.wgsl", vec![("R", u(4)), ("HMAX", u(256)), ("BK", u(32))]));
    cases.push(("mlp.wgsl", vec![("R", u(32)), ("HMAX", u(128)), ("BK", u(8))]));
    cases.push(("mlp.wgsl", vec![("R", u(16)), ("HMAX", u(256)), ("BK", u(16)), ("HV", u(0))]));
    cases.push(("mlp.wgsl", vec![("R", u(16)), ("HMAX", u(256)), ("BK", u(16)), ("HPAD", u(0))]));
    cases.push(("mlp.wgsl", vec![("R", u(16)), ("HMAX", u(256)), ("BK", u(16)), ("WT", u(0))]));
    cases.push(("mlp.wgsl", vec![("R", u(16)), ("HMAX", u(256)), ("BK", u(16)), ("WV", u(0))]));
    cases.push(("mlp.wgsl", vec![("R", u(8)), ("HMAX", u(64)), ("BK", u(8))]));
    // One or two policy samples in their heads' epilogue, at the smallest and largest row tiles.
    for (r, hmax, bk, samples) in [(4, 256, 16, 1), (32, 64, 8, 2), (16, 128, 32, 1), (8, 256, 16, 2)] {
        cases.push(("mlp.wgsl", vec![("R", u(r)), ("HMAX", u(hmax)), ("BK", u(bk)), ("SAMPLE", u(samples))]));
    }
    for (name, spec) in cases {
        let src = shaders::compose(name, &spec).unwrap();
        validate(&format!("{name} {spec:?}"), &src);
    }
}

#[test]
fn bench_shaders_validate() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("benches");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap() {
        let path = e.unwrap().path();
        if path.extension().is_some_and(|x| x == "wgsl") {
            let src = std::fs::read_to_string(&path).unwrap();
            let label = path.display().to_string();
            let (module, info) = validate(&label, &src);
            // Also through naga's SPIR-V writer, which wgpu runs on a Vulkan device: the probe's
            // cooperative-matrix kernels run on no adapter here, and the writer has panicked on
            // input that validates.
            naga::back::spv::write_vec(&module, &info, &naga::back::spv::Options::default(), None)
                .unwrap_or_else(|e| panic!("{label}: SPIR-V: {e}"));
            n += 1;
        }
    }
    assert!(n > 0, "no benches/*.wgsl found");
}
