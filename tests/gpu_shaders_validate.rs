//! Every file in `shaders/` parses and validates with naga (no GPU needed), both as composed with
//! its default specialisation and with the specialisations the kernels use; and the registry in
//! `gpu::shaders::SHADERS` lists exactly the files of the directory.

use asac_gpu::gpu::shaders::{self, SpecValue};
use wgpu::naga;

fn validate(label: &str, src: &str) {
    let module = naga::front::wgsl::parse_str(src)
        .unwrap_or_else(|e| panic!("{label}: WGSL parse error:\n{}", e.emit_to_string(src)));
    naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
        .validate(&module)
        .unwrap_or_else(|e| panic!("{label}: naga validation error:\n{}", e.emit_to_string(src)));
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
    let cases: Vec<(&str, Vec<(&str, SpecValue)>)> = vec![
        ("rng_fill.wgsl", vec![("WG", u(256))]),
        ("dense.wgsl", vec![("ACT", u(1)), ("BM", u(32)), ("BN", u(32)), ("BK", u(8)), ("TM", u(2)), ("TN", u(4))]),
        ("dense.wgsl", vec![("BM", u(32)), ("BN", u(32)), ("BK", u(8)), ("TM", u(2)), ("TN", u(4)), ("AV", u(1))]),
        ("dense.wgsl", vec![("BM", u(64)), ("BN", u(64)), ("BK", u(16)), ("TM", u(4)), ("TN", u(4)), ("AV", u(1))]),
        (
            "dense.wgsl",
            vec![
                ("BM", u(32)),
                ("BN", u(64)),
                ("TM", u(2)),
                ("TN", u(4)),
                ("AV", u(1)),
                ("BV", u(1)),
                ("DW", u(1)),
                ("TPAD", u(4)),
            ],
        ),
        (
            "dense.wgsl",
            vec![
                ("ACT", u(0)),
                ("BM", u(128)),
                ("BN", u(64)),
                ("BK", u(8)),
                ("TM", u(8)),
                ("TN", u(4)),
                ("AV", u(1)),
                ("A_KC", u(0)),
                ("B_KC", u(0)),
            ],
        ),
        ("dense.wgsl", vec![("BM", u(16)), ("BN", u(16)), ("BK", u(16)), ("TM", u(1)), ("TN", u(1))]),
    ];
    let mut cases = cases;
    for (pair, dual, sum, beside, two) in [
        (1, 0, 0, 0, 0),
        (1, 0, 1, 0, 0),
        (0, 1, 0, 0, 0),
        (1, 1, 0, 0, 0),
        (1, 1, 0, 1, 0),
        (0, 1, 0, 1, 0),
        (1, 1, 0, 0, 1),
        (1, 1, 1, 1, 0),
    ] {
        cases.push((
            "dense.wgsl",
            vec![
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
    for (value, policy) in [(1, 0), (0, 1)] {
        cases.push(("reduce.wgsl", vec![("VALUE", u(value)), ("POLICY", u(policy))]));
    }
    for twin in [0, 1] {
        cases.push(("reduce.wgsl", vec![("SETS", u(1)), ("TWIN", u(twin))]));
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
    for (name, spec) in cases {
        let src = shaders::compose(name, &spec).unwrap();
        validate(&format!("{name} {spec:?}"), &src);
    }
}
