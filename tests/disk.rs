//! A run against a full disk and a second start (issue 27), through the binary: a
//! checkpoint that meets ENOSPC leaves the last one loadable, and the run resumed once
//! space is freed ends bit-identical to an uninterrupted one; ENOSPC while the replay grows
//! stops cleanly; a second `train` on a run directory is refused naming the holder, which
//! is unharmed; a SIGKILLed holder's lock does not block the next start. The full disks are
//! small tmpfs mounts made by the test (root only: skipped with a reason otherwise, failing
//! under `CI=true`).

mod common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_emerald-wgpu");

fn ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v == "true")
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("emerald-disk-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("test dir");
    d
}

fn command(args: &[&str]) -> Command {
    let mut c = Command::new(BIN);
    c.args(args)
        .env("EMERALD_TUNE", "off")
        .env_remove("EMERALD_KERNELS");
    c
}

fn run(args: &[&str]) -> Output {
    let out = command(args).output().expect("run the binary");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "the binary panicked: {err}");
    out
}

fn spawn(args: &[&str]) -> Child {
    command(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn the binary")
}

/// A tiny run on catch (no textures needed): 2 envs, prefill 32, an update every 4 frames,
/// a checkpoint every 4 updates, a replay of 64 frames (its file is reserved whole at the
/// first step, so only checkpoints and logs grow later).
fn train_args(run_dir: &Path, steps: u64, extra: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = [
        "train", "--env", "catch", "--preset", "tiny", "--seed", "7", "--quiet", "--steps",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.push(steps.to_string());
    for s in ["checkpoint_every=4", "replay=64"] {
        v.push("--set".into());
        v.push(s.into());
    }
    v.extend(extra.iter().map(|s| s.to_string()));
    v.push("--run-dir".into());
    v.push(run_dir.display().to_string());
    v
}

fn resume_args(run_dir: &Path, steps: u64) -> Vec<String> {
    vec![
        "train".into(),
        "--resume".into(),
        "--quiet".into(),
        "--set".into(),
        format!("steps={steps}"),
        "--run-dir".into(),
        run_dir.display().to_string(),
    ]
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// A tmpfs of `mib` MiB, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn tmpfs(name: &str, mib: u64) -> Option<Tmpfs> {
    let d = dir(name);
    let ok = Command::new("mount")
        .args(["-t", "tmpfs", "-o", &format!("size={mib}m"), "tmpfs"])
        .arg(&d)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !ok {
        let why = "cannot mount a small tmpfs to fill (needs root and `mount`)";
        if ci() {
            panic!("CI=true: {why}");
        }
        eprintln!("SKIPPED: {why}");
        return None;
    }
    Some(Tmpfs(d))
}

/// Fills the file system of `dir` with a file of zeros until it is full, then gives back
/// `leave` bytes (rounded to pages by tmpfs).
fn fill(dir: &Path, leave: u64) -> PathBuf {
    let path = dir.join("filler");
    let mut f = std::fs::File::create(&path).expect("filler");
    let block = vec![0u8; 64 << 10];
    let mut n = 0u64;
    while f.write_all(&block).is_ok() {
        n += block.len() as u64;
    }
    let _ = f.flush();
    f.set_len(n.saturating_sub(leave)).expect("shrink filler");
    path
}

/// The run's checkpoint loads: `eval` reads it and checks every CRC.
fn assert_checkpoint_loads(d: &Path) {
    let out = run(&[
        "eval",
        "--run-dir",
        &d.display().to_string(),
        "--episodes",
        "1",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn wait_for(what: &str, limit: Duration, mut ok: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !ok() {
        assert!(t0.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn modified(p: &Path) -> Option<std::time::SystemTime> {
    std::fs::metadata(p).and_then(|m| m.modified()).ok()
}

#[test]
fn enospc_at_a_checkpoint_keeps_the_last_one_and_the_resumed_run_is_bit_identical() {
    if !common::adapter_ready() {
        return;
    }
    let Some(fs) = tmpfs("full-ck", 24) else {
        return;
    };
    // The uninterrupted run, on a roomy disk.
    let whole = dir("whole");
    let out = run(&strs(&train_args(&whole.join("run"), 96, &[])));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // The same run on the small disk: 48 frames, then resumed towards 96 and the disk
    // filled after its first new checkpoint.
    let d = fs.0.join("run");
    let out = run(&strs(&train_args(&d, 48, &[])));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ck = d.join("checkpoint.safetensors");
    let before = modified(&ck).expect("a checkpoint at 48 frames");
    let mut child = spawn(&strs(&resume_args(&d, 96)));
    wait_for(
        "the resumed run's first checkpoint",
        Duration::from_secs(240),
        || modified(&ck).is_some_and(|m| m != before),
    );
    let filler = fill(&fs.0, 16 << 10);
    let status = child.wait().expect("wait");
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().expect("stderr"), &mut err).ok();
    assert!(!status.success(), "a full disk must stop the run: {err}");
    assert!(
        err.contains("checkpoint") && err.contains("the disk is full") && err.contains("intact"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    // Nothing half-written is left, and the last checkpoint loads (eval checks every CRC).
    assert!(!d.join("checkpoint.safetensors.tmp").exists());
    assert_checkpoint_loads(&d);
    // Space back: the resumed run finishes where the uninterrupted one did, bit for bit.
    std::fs::remove_file(&filler).expect("free space");
    let out = run(&strs(&resume_args(&d, 96)));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        common::checkpoint_tensors(&ck)
            == common::checkpoint_tensors(&whole.join("run/checkpoint.safetensors")),
        "the run resumed after the full disk differs from the uninterrupted one"
    );
    std::fs::remove_dir_all(&whole).ok();
}

#[test]
fn enospc_while_the_replay_grows_stops_cleanly_and_require_space_refuses_up_front() {
    if !common::adapter_ready() {
        return;
    }
    let Some(fs) = tmpfs("grow", 12) else {
        return;
    };
    // The default tiny replay (2 000 frames: a 25 MiB file) on a 12 MiB disk, an update
    // every 64 frames so the streams reach their second reserved chunk (256 frames each)
    // in a few updates.
    let d = fs.0.join("run");
    let mut args = train_args(&d, 1200, &["--set", "frames_per_update=64"]);
    let i = args.iter().position(|a| a == "replay=64").expect("replay");
    args[i] = "replay=2000".into();
    let out = run(&strs(&args));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("warning:") && err.contains("needs up to"),
        "the up-front check warns: {err}"
    );
    assert!(
        !out.status.success(),
        "a full disk must stop the run: {err}"
    );
    assert!(
        err.contains("the replay cannot grow")
            && err.contains("the disk is full")
            && err.contains("intact"),
        "{err}"
    );
    assert_checkpoint_loads(&d);
    // --require-space: the same shortfall, on the emptied disk, is an error before any
    // training.
    std::fs::remove_dir_all(&d).expect("empty the disk");
    let d2 = fs.0.join("strict");
    args.push("--require-space".into());
    let j = args
        .iter()
        .position(|a| *a == d.display().to_string())
        .expect("dir");
    args[j] = d2.display().to_string();
    let out = run(&strs(&args));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--require-space"),
        "{err}"
    );
    assert!(!d2.join("checkpoint.safetensors").exists());
}

#[test]
fn a_second_trainer_is_refused_naming_the_holder_which_is_unharmed() {
    if !common::adapter_ready() {
        return;
    }
    let d = dir("second").join("run");
    let mut first = spawn(&strs(&train_args(&d, 160, &[])));
    let pid = first.id().to_string();
    let lock = d.join("run.lock");
    wait_for("the first trainer's lock", Duration::from_secs(120), || {
        std::fs::read_to_string(&lock).is_ok_and(|s| s.lines().next() == Some(pid.as_str()))
    });
    for args in [resume_args(&d, 200), train_args(&d, 200, &[])] {
        let out = run(&strs(&args));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success(),
            "a second trainer must be refused: {err}"
        );
        let refusal = err.lines().find(|l| l.starts_with("error:")).unwrap_or("");
        assert!(
            refusal.starts_with(&format!(
                "error: {} is in use: process {pid} is training it (started ",
                d.display()
            )),
            "{err}"
        );
        assert_eq!(
            out.status.code(),
            Some(emerald_wgpu::error::IN_USE_EXIT_CODE as i32),
            "its own exit code: {err}"
        );
    }
    let status = first.wait().expect("wait");
    let mut err = String::new();
    std::io::Read::read_to_string(first.stderr.as_mut().expect("stderr"), &mut err).ok();
    assert!(status.success(), "the first trainer is unharmed: {err}");
    assert_checkpoint_loads(&d);
}

#[test]
fn a_sigkilled_trainers_lock_does_not_block_the_next_start() {
    if !common::adapter_ready() {
        return;
    }
    let d = dir("killed").join("run");
    let mut first = spawn(&strs(&train_args(&d, 400, &[])));
    let ck = d.join("checkpoint.safetensors");
    wait_for("a first checkpoint", Duration::from_secs(240), || {
        ck.exists()
    });
    first.kill().expect("SIGKILL");
    let _ = first.wait();
    assert!(
        d.join("run.lock").exists(),
        "the lock file stays; the lock does not"
    );
    let out = run(&strs(&resume_args(&d, 48)));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("is in use"), "{err}");
}
