//! Device choice and errors: `emerald-wgpu info`, a missing driver, an unknown adapter name,
//! a tensor over the adapter's limits.

mod common;
use common::*;
use std::process::Command;

fn cli() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_emerald-wgpu"));
    c.env_remove("EMERALD_ADAPTER");
    c
}

#[test]
fn info_prints_the_adapter_and_its_limits() {
    if gpu().is_none() {
        return;
    }
    let out = cli().arg("info").output().expect("run emerald-wgpu");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for key in [
        "adapter:",
        "type:",
        "driver:",
        "max_storage_buffer_binding_size",
        "max_buffer_size",
        "features:",
    ] {
        assert!(text.contains(key), "`{key}` missing from:\n{text}");
    }
}

#[test]
fn a_missing_driver_says_how_to_install_one() {
    // Only the Vulkan backend, pointed at a driver manifest that does not exist.
    let out = cli()
        .arg("info")
        .env("WGPU_BACKEND", "vulkan")
        .env("VK_DRIVER_FILES", "/nonexistent/icd.json")
        .env("VK_ICD_FILENAMES", "/nonexistent/icd.json")
        .output()
        .expect("run emerald-wgpu");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no usable GPU adapter")
            && err.contains("apt-get install mesa-vulkan-drivers libvulkan1"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn an_unknown_adapter_name_lists_the_available_ones() {
    if gpu().is_none() {
        return;
    }
    let out = cli()
        .args(["--adapter", "no-such-gpu", "info"])
        .output()
        .expect("run");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("no-such-gpu") && err.contains("available:"),
        "{err}"
    );
    // The environment variable is read when no flag is given.
    let out = cli()
        .arg("info")
        .env("EMERALD_ADAPTER", "no-such-gpu")
        .output()
        .expect("run");
    assert!(String::from_utf8_lossy(&out.stderr).contains("EMERALD_ADAPTER"));
}

#[test]
fn a_tensor_over_the_binding_limit_is_refused_by_name() {
    let Some(g) = gpu() else { return };
    let (limit, limit_name) = g.max_tensor_bytes();
    let n = (limit / 4 + 1) as usize;
    let data = vec![0.0f32; n];
    let e = g
        .upload("replay observations", &[n], &data)
        .expect_err("over the limit");
    let msg = e.to_string();
    assert!(
        msg.contains("replay observations")
            && msg.contains(limit_name)
            && msg.contains(&limit.to_string()),
        "{msg}"
    );
    // Op outputs are checked too, before anything is recorded.
    let x = g.zeros(&[1]).expect("x");
    let e = emerald_wgpu::engine::ops::broadcast_to(&x, &[n]).expect_err("output over the limit");
    assert!(e.to_string().contains("broadcast"), "{e}");
    // And the device still works afterwards.
    assert_eq!(read(&x.add_scalar(2.0).expect("add")), vec![2.0]);
}

#[test]
fn adapter_choice_parses_types_and_names() {
    use emerald_wgpu::AdapterChoice;
    assert_eq!(
        AdapterChoice::parse("cpu"),
        AdapterChoice::Type(wgpu::DeviceType::Cpu)
    );
    assert_eq!(
        AdapterChoice::parse("Discrete"),
        AdapterChoice::Type(wgpu::DeviceType::DiscreteGpu)
    );
    assert_eq!(AdapterChoice::parse(""), AdapterChoice::Auto);
    assert_eq!(
        AdapterChoice::parse("llvmpipe"),
        AdapterChoice::Name("llvmpipe".into())
    );
}

#[test]
fn info_preset_lists_the_parameter_counts() {
    if gpu().is_none() {
        return;
    }
    let out = cli()
        .args(["info", "--preset", "paper"])
        .output()
        .expect("run");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("tssm.transformer") && text.contains("total") && text.contains("26521003"),
        "{text}"
    );
    let out = cli()
        .args(["info", "--preset", "huge"])
        .output()
        .expect("run");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("use paper, cpu or tiny"));
}
