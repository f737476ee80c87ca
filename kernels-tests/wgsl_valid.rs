//! Every WGSL file parses and validates with naga; needs no device.

#[test]
fn every_shader_validates_with_naga() {
    let mut failures = Vec::new();
    for (name, _) in emerald_wgpu::engine::kernels::SHADERS {
        let Some(src) = emerald_wgpu::engine::kernels::expanded(name) else {
            failures.push(format!("{name}.wgsl: an include is unknown"));
            continue;
        };
        if let Err(e) = emerald_wgpu::engine::kernels::validate_wgsl(name, &src) {
            failures.push(format!("{name}.wgsl:\n{e}"));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

#[test]
fn every_file_in_shaders_is_registered() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/shaders");
    let registered: Vec<&str> = emerald_wgpu::engine::kernels::SHADERS
        .iter()
        .map(|(n, _)| *n)
        .collect();
    for e in std::fs::read_dir(dir).expect("shaders/ exists") {
        let p = e.expect("dir entry").path();
        if p.extension().is_some_and(|x| x == "wgsl") {
            let stem = p
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or_default()
                .to_string();
            assert!(
                registered.contains(&stem.as_str()),
                "{stem}.wgsl is not in kernels::SHADERS"
            );
        }
    }
}
