//! `play`, `eval --video` and `dream --gif` through the binary (issue 26). The window
//! tests open `play` on a virtual X server (Xvfb, installed by `tools/install-xvfb.sh`;
//! skipped with a reason when it is missing, failing under `CI=true`), drive it with a
//! `--script`, read the window back from the X server after every step (`--screenshots`)
//! and compare the frame on screen, pixel for pixel, with the environment's own frames for
//! the same actions.

mod common;

use emerald_wgpu::envs::{EnvMaker, EnvSpec};
use emerald_wgpu::play::screen;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_emerald-wgpu");

fn ci() -> bool {
    std::env::var("CI").is_ok_and(|v| v == "true")
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("emerald-play-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("test dir");
    d
}

fn run(args: &[&str], display: Option<&str>) -> Output {
    let mut c = Command::new(BIN);
    c.args(args);
    match display {
        Some(d) => c.env("DISPLAY", d),
        None => c.env_remove("DISPLAY"),
    };
    let out = c.output().expect("run the binary");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "the binary panicked: {err}");
    out
}

/// An Xvfb server on a free display, killed when dropped.
struct Xvfb {
    child: Child,
    display: String,
}

impl Drop for Xvfb {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts Xvfb, or `None` with a printed reason (a failure under `CI=true`).
fn xvfb() -> Option<Xvfb> {
    let skip = |why: String| {
        if ci() {
            panic!("CI=true: {why}");
        }
        eprintln!("SKIPPED: {why}");
        None
    };
    if Command::new("Xvfb")
        .arg("-help")
        .stderr(Stdio::null())
        .stdout(Stdio::null())
        .status()
        .is_err()
    {
        return skip("no Xvfb on the PATH (tools/install-xvfb.sh installs it)".into());
    }
    // A display number no other server holds (its lock file), distinct per test process.
    let base = 40 + (std::process::id() % 400) as usize;
    for n in (base..base + 40).map(|n| n % 500 + 20) {
        if Path::new(&format!("/tmp/.X{n}-lock")).exists() {
            continue;
        }
        let display = format!(":{n}");
        let child = Command::new("Xvfb")
            .args([&display, "-screen", "0", "1280x1024x24", "-nolisten", "tcp"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn();
        let Ok(mut child) = child else { continue };
        // Ready once its socket exists.
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(10) {
            if Path::new(&format!("/tmp/.X11-unix/X{n}")).exists() {
                return Some(Xvfb { child, display });
            }
            if let Ok(Some(_)) = child.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = child.kill();
        let _ = child.wait();
    }
    skip("Xvfb would not start on any display tried".into())
}

/// A screenshot's RGB bytes, checked to be the window's size.
fn screenshot(shot: &Path) -> Vec<u8> {
    let dec = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(shot).expect("screenshot"),
    ));
    let mut r = dec.read_info().expect("png");
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).expect("frame");
    assert_eq!(
        (info.width as usize, info.height as usize),
        (screen::WIDTH, screen::HEIGHT),
        "{}",
        shot.display()
    );
    buf
}

/// The 64×64 frame on a screenshot: the centre pixel of each 7×7 block.
fn frame_on_screen(shot: &Path) -> Vec<u8> {
    let buf = screenshot(shot);
    let mut f = Vec::with_capacity(64 * 64 * 3);
    for y in 0..64 {
        for x in 0..64 {
            let py = screen::FRAME_Y + y * screen::SCALE + screen::SCALE / 2;
            let px = screen::FRAME_X + x * screen::SCALE + screen::SCALE / 2;
            let i = (py * screen::WIDTH + px) * 3;
            f.extend_from_slice(&buf[i..i + 3]);
        }
    }
    f
}

/// Every screenshot in `shots` has nothing but the background right of
/// `screen::PANEL_RIGHT`: the panel's text (laid out to end before it) is not cut off at
/// the window's edge.
fn assert_panel_fits(shots: &Path, what: &str) {
    let mut n = 0;
    for e in std::fs::read_dir(shots).expect("screenshots") {
        let path = e.expect("entry").path();
        let buf = screenshot(&path);
        for y in 0..screen::HEIGHT {
            for x in screen::PANEL_RIGHT as usize..screen::WIDTH {
                let i = (y * screen::WIDTH + x) * 3;
                assert_eq!(
                    buf[i..i + 3],
                    screen::BACK,
                    "{what}: text reaches the window's edge at ({x}, {y}) in {}",
                    path.display()
                );
            }
        }
        n += 1;
    }
    assert!(n > 0, "{what}: no screenshots in {}", shots.display());
}

/// Frames and sizes of a GIF file.
fn gif_frames(path: &Path) -> (usize, (usize, usize)) {
    let mut o = gif::DecodeOptions::new();
    o.set_color_output(gif::ColorOutput::RGBA);
    let mut d = o
        .read_info(std::fs::File::open(path).expect("gif"))
        .expect("decode gif");
    let size = (d.width() as usize, d.height() as usize);
    let mut n = 0;
    while let Some(f) = d.read_next_frame().expect("gif frame") {
        assert_eq!((f.width as usize, f.height as usize), size);
        n += 1;
    }
    (n, size)
}

/// The environment's frames for `actions` (auto-reset on done, as the window's session):
/// the frame after each step.
fn env_frames(env: &str, seed: u64, actions: &[usize]) -> Vec<Vec<u8>> {
    let maker = EnvMaker::new(EnvSpec::parse(env).expect("spec"), None).expect("maker");
    let mut e = maker.make(seed, 1, Some(10_000)).expect("env");
    e.reset().expect("reset");
    actions
        .iter()
        .map(|&a| {
            e.step(&[a]).expect("step");
            e.obs.clone()
        })
        .collect()
}

/// `play ARGS` pressing `keys` (a script in `dir`), its window read back after every step
/// into `dir/NAME`; asserts it succeeded and returns that folder.
fn play_script(x: &Xvfb, dir: &Path, name: &str, keys: &str, args: &[&str]) -> PathBuf {
    let script = dir.join(format!("{name}.txt"));
    std::fs::write(&script, keys).expect("script");
    let shots = dir.join(name);
    let (script_s, shots_s) = (script.display().to_string(), shots.display().to_string());
    let mut all = vec!["play"];
    all.extend_from_slice(args);
    all.extend(["--script", &script_s, "--screenshots", &shots_s]);
    let out = run(&all, Some(&x.display));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    shots
}

/// A scripted session on `env`: the window's frame after every step equals the env's.
fn scripted_session_shows_the_env(env: &str, script: &str, actions: &[usize], seed: u64) {
    let Some(x) = xvfb() else { return };
    let d = dir(env);
    let gif = d.join("record.gif");
    let (seed_s, gif_s) = (seed.to_string(), gif.display().to_string());
    let args = ["--env", env, "--seed", &seed_s, "--record", &gif_s];
    let shots = play_script(&x, &d, "shots", script, &args);
    assert_panel_fits(&shots, &format!("play --env {env}"));
    let want = env_frames(env, seed, actions);
    for (k, frame) in want.iter().enumerate() {
        let shot = shots.join(format!("shot-{k:04}.png"));
        assert!(shot.exists(), "no screenshot {k} in {}", shots.display());
        let got = frame_on_screen(&shot);
        let wrong = got.iter().zip(frame).filter(|(a, b)| a != b).count();
        assert_eq!(
            wrong, 0,
            "{env} step {k}: {wrong} bytes of the window's frame differ"
        );
    }
    assert!(!shots.join(format!("shot-{:04}.png", want.len())).exists());
    let (n, size) = gif_frames(&gif);
    assert_eq!(n, actions.len(), "one recorded frame a step");
    assert_eq!(size, (screen::WIDTH, screen::HEIGHT));
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn play_catch_by_script_shows_the_environments_frames() {
    if !common::adapter_ready() {
        return;
    }
    // Catch's keys: a left, s stay, d right; 12 steps cross the end of the first 9-step
    // episode into the next.
    scripted_session_shows_the_env(
        "catch",
        "a d s a # comments are skipped\nd*3 s s a a d",
        &[0, 2, 1, 0, 2, 2, 2, 1, 1, 0, 0, 2],
        5,
    );
}

#[test]
fn play_crafter_by_script_shows_the_environments_frames() {
    if common::textures().is_none() {
        return;
    }
    // run_gui.py's keys: w up, a left, s down, d right, space do, n noop.
    scripted_session_shows_the_env(
        "crafter",
        "w w a space d s n*2 space",
        &[3, 3, 1, 5, 2, 4, 0, 0, 5],
        1,
    );
}

#[test]
fn play_without_a_display_says_so() {
    let out = run(&["play", "--env", "catch"], None);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("needs a display") && err.contains("xvfb-run"),
        "{err}"
    );
    assert!(
        err.starts_with("error: play needs a display"),
        "a missing display is not an invalid argument: {err}"
    );
}

/// A tiny run of `env` for the agent, dream and GIF tests (seconds on lavapipe).
fn tiny_run(d: &Path, env: &str) {
    let out = run(
        &[
            "train",
            "--env",
            env,
            "--preset",
            "tiny",
            "--seed",
            "2",
            "--steps",
            "48",
            "--quiet",
            "--set",
            "prefill=32",
            "--run-dir",
            &d.display().to_string(),
        ],
        None,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn play_agent_and_dream_of_a_tiny_run_eval_video_and_dream_gif() {
    if !common::adapter_ready() {
        return;
    }
    let d = dir("run");
    let run_dir = d.join("catch");
    tiny_run(&run_dir, "catch");
    let rd = run_dir.display().to_string();

    // eval --video: the first 2 of 3 episodes, 9 steps each → 10 frames (the first and
    // the one after each step), 264×292.
    let video = d.join("video");
    let out = run(
        &[
            "eval",
            "--run-dir",
            &rd,
            "--episodes",
            "3",
            "--video",
            &video.display().to_string(),
            "--video-episodes",
            "2",
        ],
        None,
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for i in 0..2 {
        let (n, size) = gif_frames(&video.join(format!("episode-{i:03}.gif")));
        assert_eq!((n, size), (10, (264, 292)), "episode {i}");
    }
    assert!(!video.join("episode-002.gif").exists());

    // dream --gif: 4 frames observed, 5 imagined, real and model side by side.
    let gif = d.join("dream.gif");
    let out = run(
        &[
            "dream",
            "--run-dir",
            &rd,
            "--gif",
            &gif.display().to_string(),
            "--context",
            "4",
            "--horizon",
            "5",
        ],
        None,
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert_eq!(gif_frames(&gif), (9, (400, 236)));

    let Some(x) = xvfb() else { return };
    // The agent plays 6 steps; the window shows the environment's frames (whatever it
    // chose), so every screenshot's frame is a catch frame: the paddle's colour on the
    // bottom row.
    let shots = play_script(&x, &d, "agent", "step*6", &["--agent", &rd]);
    for k in 0..6 {
        let f = frame_on_screen(&shots.join(format!("shot-{k:04}.png")));
        let paddle = emerald_wgpu::envs::tasks::catch::PADDLE;
        assert!(
            f.chunks(3).any(|p| p == paddle.as_slice()),
            "agent step {k}: no paddle on screen"
        );
    }
    assert!(!shots.join("shot-0006.png").exists());
    assert_panel_fits(&shots, "play --agent (catch)");

    // A dream: 3 imagined steps, back to a real frame (enter), one more imagined. The real
    // frame after enter is the env's third episode start (the session's first reset is
    // episode 0, enter's reset episode 1).
    let shots = play_script(&x, &d, "dream", "a d s enter a", &["--dream", &rd]);
    let maker = EnvMaker::new(EnvSpec::parse("catch").expect("spec"), None).expect("maker");
    let mut e = maker.make(0, 1, None).expect("env");
    e.reset().expect("reset");
    e.reset().expect("reset");
    assert_eq!(
        frame_on_screen(&shots.join("shot-0003.png")),
        e.obs,
        "enter shows a real frame of a fresh episode"
    );
    assert!(shots.join("shot-0004.png").exists());
    assert!(!shots.join("shot-0005.png").exists());
    assert_panel_fits(&shots, "play --dream (catch)");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn play_panels_fit_the_window_on_crafter_for_the_agent_and_a_dream() {
    if !common::adapter_ready() || common::textures().is_none() {
        return;
    }
    let d = dir("crafter-run");
    let run_dir = d.join("crafter");
    tiny_run(&run_dir, "crafter");
    let rd = run_dir.display().to_string();
    let Some(x) = xvfb() else { return };
    let shots = play_script(&x, &d, "agent", "step*3", &["--agent", &rd]);
    assert_panel_fits(&shots, "play --agent (crafter)");
    let shots = play_script(&x, &d, "dream", "w space enter a", &["--dream", &rd]);
    assert_panel_fits(&shots, "play --dream (crafter)");
    std::fs::remove_dir_all(&d).ok();
}
