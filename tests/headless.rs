//! Every command on a headless box (issue 36): with neither `XDG_RUNTIME_DIR` nor `DISPLAY`
//! (nor `WAYLAND_DISPLAY`, nor Mesa's device-selection switch, which the crate sets in every
//! process linking it), a healthy run prints no line that says `error:` or `warning:`. Such a
//! line on a run where nothing is wrong teaches users to skip the ones that matter; Mesa's
//! implicit device-selection layer printed two on every adapter enumeration
//! (src/engine/device.rs).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const BIN: &str = env!("CARGO_BIN_EXE_emerald-wgpu");

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("emerald-headless-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

/// The binary with `args` as on a box without a desktop session; its own autotune cache.
fn headless(args: &[&str], cache: &Path) -> Output {
    Command::new(BIN)
        .args(args)
        .env_remove("XDG_RUNTIME_DIR")
        .env_remove("DISPLAY")
        .env_remove("WAYLAND_DISPLAY")
        .env_remove(emerald_wgpu::engine::device::DEVICE_SELECT_SWITCH)
        .env("EMERALD_CACHE_DIR", cache)
        .output()
        .expect("run the binary")
}

/// The lines of stdout and stderr that say `error:` or `warning:` (any case).
fn alarms(out: &Output) -> Vec<String> {
    let text = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    // Progress lines are rewritten in place with `\r`: each piece is a line to a reader.
    text.split(['\n', '\r'])
        .filter(|l| {
            let l = l.to_lowercase();
            l.contains("error:") || l.contains("warning:")
        })
        .map(str::to_string)
        .collect()
}

/// `args` succeeds headless and prints no alarm.
fn clean(args: &[&str], cache: &Path) {
    let out = headless(args, cache);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{args:?} failed headless: {err}");
    let a = alarms(&out);
    assert!(
        a.is_empty(),
        "{args:?} on a healthy headless run printed {a:#?}"
    );
}

/// Each of `commands` clean headless, with a cache folder of their own (`name`).
fn all_clean(name: &str, commands: &[&[&str]]) {
    if !common::adapter_ready() {
        return;
    }
    let d = tmp(name);
    for args in commands {
        clean(args, &d);
    }
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn info_and_kernels_print_no_error_or_warning_headless() {
    all_clean(
        "info",
        &[
            &["info"],
            &["info", "--all", "--preset", "tiny", "--measure-step"],
            &["kernels"],
        ],
    );
}

#[test]
fn selftest_prints_no_error_or_warning_headless() {
    all_clean("selftest", &[&["selftest"]]);
}

#[test]
fn bench_quick_prints_no_error_or_warning_headless() {
    all_clean("bench", &[&["bench", "--quick"]]);
}

#[test]
fn train_eval_dream_and_plot_print_no_error_or_warning_headless() {
    if !common::adapter_ready() {
        return;
    }
    let d = tmp("run");
    let rd = d.join("catch").display().to_string();
    clean(
        &[
            "train",
            "--env",
            "catch",
            "--preset",
            "tiny",
            "--seed",
            "3",
            "--steps",
            "48",
            "--set",
            "prefill=32",
            "--run-dir",
            &rd,
        ],
        &d,
    );
    clean(&["eval", "--run-dir", &rd, "--episodes", "2"], &d);
    let gif = d.join("dream.gif").display().to_string();
    clean(
        &[
            "dream",
            "--run-dir",
            &rd,
            "--gif",
            &gif,
            "--context",
            "4",
            "--horizon",
            "4",
        ],
        &d,
    );
    clean(&["plot", "--run-dir", &rd], &d);
    std::fs::remove_dir_all(&d).ok();
}

/// `play` cannot open a window without a display: its one line says so, and nothing else
/// alarms (before the fix, Mesa's layer added its own lines to it).
#[test]
fn play_without_a_display_prints_only_its_own_refusal() {
    let d = tmp("play");
    let out = headless(&["play", "--env", "catch"], &d);
    assert!(!out.status.success());
    let a = alarms(&out);
    assert_eq!(a.len(), 1, "{a:#?}");
    assert!(a[0].contains("needs a display"), "{a:#?}");
    std::fs::remove_dir_all(&d).ok();
}
