//! The Python environment bridge: the protocol's encoding and its malformed replies, fake
//! workers that misbehave (garbage, silence, death), stock Crafter and Atari (Breakout,
//! Pong) through real workers, a worker killed or hung mid-run, and `--env` names.
//!
//! The real-worker tests need the project's `.venv` with crafter, ale-py and numba
//! (`tools/setup-python.sh`); without it they skip with a printed reason, under `CI=true`
//! they fail.

mod common;

use emerald_wgpu::envs::crafter::{Crafter, CrafterConfig, data};
use emerald_wgpu::envs::python::protocol::{
    self, Hello, Info, Kind, Reply, decode_hello, decode_reply, encode_hello, encode_reply,
};
use emerald_wgpu::envs::python::{Launcher, PythonEnv, WorkerCommand};
use emerald_wgpu::envs::{Env, EnvMaker, EnvSpec, atari};
use std::path::PathBuf;
use std::time::Duration;

fn venv_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv")
}

/// Workers from the project's venv.
fn launcher() -> Launcher {
    Launcher::at(&venv_dir()).expect("the venv")
}

/// Whether the project's venv is complete; false (with a reason) when not.
fn venv() -> bool {
    let dir = venv_dir();
    let ok = std::process::Command::new(dir.join("bin/python"))
        .args(["-c", "import crafter, ale_py, numba"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if ok {
        return true;
    }
    let why = format!(
        "{} lacks crafter, ale-py or numba (run tools/setup-python.sh)",
        dir.display()
    );
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!("CI=true: {why}");
    }
    eprintln!("SKIPPED: {why}");
    false
}

fn hello(kind: Kind) -> Hello {
    Hello {
        version: protocol::VERSION,
        shape: [2, 3, 3],
        kind,
        actions: vec!["noop".into(), "fire".into(), "léft".into()],
        achievements: vec!["collect_wood".into(), "wake_up".into()],
        inventory: vec!["health".into()],
    }
}

fn info() -> Info {
    Info {
        achievements: vec![3, 0],
        inventory: vec![-2],
        pos: (31, -4),
        lives: 5,
        score: -17.25,
        frames: 108_000,
    }
}

#[test]
fn protocol_round_trips() {
    let h = hello(Kind::Atari);
    assert_eq!(decode_hello(&encode_hello(&h)).unwrap(), h);
    let obs: Vec<u8> = (0..18).collect();
    let replies = [
        Reply::Reset {
            obs: obs.clone(),
            info: info(),
        },
        Reply::Step {
            reward: -1.5,
            done: true,
            terminal: false,
            obs: obs.clone(),
            info: info(),
        },
        Reply::Step {
            reward: 0.0,
            done: true,
            terminal: true,
            obs,
            info: info(),
        },
        Reply::Error("bad action".into()),
    ];
    for r in &replies {
        let step = matches!(r, Reply::Step { .. });
        assert_eq!(&decode_reply(&encode_reply(r), &h, step).unwrap(), r);
    }
    // Requests: tag + payload.
    assert_eq!(protocol::step_request(7), vec![b'S', 7, 0, 0, 0]);
    let r = protocol::reset_request(Some(258));
    assert_eq!((r[0], r[1], r[2], r[3]), (b'R', 1, 2, 1));
    assert_eq!(protocol::reset_request(None)[1], 0);
    assert_eq!(protocol::frame(b"Q"), vec![1, 0, 0, 0, b'Q']);
}

#[test]
fn malformed_replies_are_errors_that_say_what_is_wrong() {
    let h = hello(Kind::Crafter);
    let step = encode_reply(&Reply::Step {
        reward: 1.0,
        done: false,
        terminal: false,
        obs: vec![9; 18],
        info: info(),
    });
    let err = |b: &[u8], s: bool| decode_reply(b, &h, s).unwrap_err();
    // Short anywhere: the field is named.
    assert!(
        err(&step[..5], true).contains("`reward`"),
        "{}",
        err(&step[..5], true)
    );
    assert!(err(&step[..20], true).contains("`observation`"));
    assert!(err(&step[..step.len() - 2], true).contains("`frames`"));
    // Long: trailing bytes.
    let mut long = step.clone();
    long.push(0);
    assert!(err(&long, true).contains("1 bytes after its last field"));
    // A reset answered with a step reply, an unknown tag.
    assert!(err(&step, false).contains("expected `O`"));
    assert!(err(b"Zxyz", true).contains("tag 0x5a"));
    assert!(err(b"", true).contains("ends inside `tag`"));
    // Flags that cannot be, a non-finite reward.
    let mut flags = step.clone();
    flags[9] = 0;
    flags[10] = 1; // terminal without done
    assert!(err(&flags, true).contains("not flags that fit together"));
    let mut nan = step.clone();
    nan[1..9].copy_from_slice(&f64::NAN.to_le_bytes());
    assert!(err(&nan, true).contains("not finite"));
    // Hello: wrong first tag, version, kind, an unusable shape, bad UTF-8.
    let good = encode_hello(&h);
    assert!(
        decode_hello(&step)
            .unwrap_err()
            .contains("expected the hello")
    );
    let mut v = good.clone();
    v[1] = 9;
    assert!(decode_hello(&v).unwrap_err().contains("protocol version 9"));
    let mut k = good.clone();
    k[11] = 7;
    assert!(
        decode_hello(&k)
            .unwrap_err()
            .contains("unknown game kind 7")
    );
    let mut z = good.clone();
    z[3] = 0;
    z[4] = 0;
    assert!(
        decode_hello(&z)
            .unwrap_err()
            .contains("not a usable environment")
    );
    let mut u = good.clone();
    let at = u.iter().position(|&b| b == 0xc3).unwrap(); // the é of "léft"
    u[at] = 0xff;
    assert!(decode_hello(&u).unwrap_err().contains("not UTF-8"));
}

fn sh(script: &str) -> WorkerCommand {
    WorkerCommand {
        program: "sh".into(),
        args: vec!["-c".into(), script.into()],
        label: "fake".into(),
    }
}

#[test]
fn misbehaving_workers_are_reported_not_waited_on() {
    let t = Duration::from_secs(2);
    let msg = |cmd| match PythonEnv::start(cmd, t) {
        Ok(_) => panic!("a broken worker started"),
        Err(e) => e.to_string(),
    };
    // Prints text on stdout: a huge "length".
    let e = msg(sh("echo 'Hello from a library'; sleep 5"));
    assert!(e.contains("not the protocol"), "{e}");
    // Silent: the timeout.
    let e = msg(sh("sleep 5"));
    assert!(e.contains("did not answer within 2 s"), "{e}");
    // Dies at start-up: its stderr is in the message.
    let e = msg(sh("echo 'ImportError: no module named ale_py' >&2; exit 3"));
    assert!(
        e.contains("closed its output") && e.contains("no module named ale_py"),
        "{e}"
    );
    // A frame of the wrong kind.
    let e = msg(sh("printf '\\005\\000\\000\\000Tabcd'; sleep 5"));
    assert!(e.contains("expected the hello"), "{e}");
    // A missing program.
    let e = msg(WorkerCommand {
        program: "/nonexistent/python".into(),
        args: vec![],
        label: "fake".into(),
    });
    assert!(e.contains("cannot start `/nonexistent/python`"), "{e}");
}

#[test]
fn env_names() {
    for (s, want) in [
        ("crafter", "crafter"),
        ("crafter-py", "crafter-py"),
        ("atari:Breakout", "atari:Breakout"),
        ("atari:bank_heist", "atari:BankHeist"),
        ("atari:kung-fu-master", "atari:KungFuMaster"),
        ("atari:MSPACMAN", "atari:MsPacman"),
    ] {
        assert_eq!(EnvSpec::parse(s).unwrap().name(), want);
    }
    let e = EnvSpec::parse("atari:Tetris").unwrap_err().to_string();
    for g in atari::GAMES {
        assert!(e.contains(g.name), "{e} lacks {}", g.name);
    }
    let e = EnvSpec::parse("minecraft").unwrap_err().to_string();
    assert!(e.contains("crafter-py") && e.contains("atari:GAME"), "{e}");
    // Human-normalised: 0 at the paper's Random, 1 at its Human.
    let pong = atari::find("pong").unwrap();
    assert_eq!(pong.human_normalized(-21.0), 0.0);
    assert_eq!(pong.human_normalized(15.0), 1.0);
    assert_eq!(atari::GAMES.len(), 26);
}

#[test]
fn stock_crafter_through_the_bridge() {
    if !venv() {
        return;
    }
    let Some(tex) = common::textures() else {
        return;
    };
    let seed = 11;
    let mut py = PythonEnv::start(
        launcher().command(None, seed, Some(10_000)),
        Duration::from_secs(120),
    )
    .unwrap();
    assert_eq!(py.num_actions(), 17);
    assert_eq!(py.obs_shape(), [64, 64, 3]);
    let mut names = py.hello().achievements.clone();
    names.sort();
    let mut ours: Vec<String> = data::ACHIEVEMENT_NAMES
        .iter()
        .map(|s| s.to_string())
        .collect();
    ours.sort();
    assert_eq!(names, ours, "the worker's achievements are Crafter's 22");
    let mut native = Crafter::new(
        CrafterConfig {
            seed,
            length: Some(10_000),
            reward: true,
        },
        tex,
    );
    // World generation is deterministic in stock Crafter (only the despawn order is not,
    // crafter.md §0.1): the first frame of each episode is the native port's.
    for ep in 0..2 {
        let first = py.reset(None).to_vec();
        assert_eq!(
            first,
            native.reset(None),
            "episode {ep}: first frames differ"
        );
        let mut policy = emerald_wgpu::envs::crafter::rng::Mt19937::new(ep);
        let mut len = 0u64;
        let mut ret = 0.0;
        let mut last_ach = [0u32; 22];
        loop {
            let t = py.step(policy.randint(17) as usize);
            assert_eq!(t.obs.len(), 64 * 64 * 3);
            len += 1;
            ret += t.reward;
            for (a, b) in t.info.achievements.iter().zip(last_ach) {
                assert!(*a >= b, "achievement counts only grow within an episode");
            }
            last_ach = t.info.achievements;
            assert!((0..=9).contains(&t.info.inventory[data::item::HEALTH]));
            if t.done {
                // Random episodes end by death (≈ 166 steps), not the 10 000-step limit.
                assert_eq!(t.info.discount, 0.0);
                assert_eq!(t.info.raw_score, Some(ret));
                break;
            }
            assert!(len < 10_000);
        }
        assert!(len > 20, "an episode of {len} steps");
        // The unlocked achievements give the return up to health changes of ±0.1 each.
        let unlocked = last_ach.iter().filter(|&&c| c > 0).count() as f64;
        assert!(
            (ret - unlocked).abs() < 1.0 + 1e-9,
            "return {ret}, unlocked {unlocked}"
        );
    }
    assert!(py.take_error().is_none());
}

/// Plays `steps` random steps; returns every reward, the lives seen and the episodes ended.
fn play(env: &mut PythonEnv, steps: usize, seed: u32) -> (Vec<f64>, Vec<i32>, usize) {
    let n = env.num_actions();
    let mut policy = emerald_wgpu::envs::crafter::rng::Mt19937::new(seed);
    let (mut rewards, mut lives, mut episodes) = (Vec::new(), Vec::new(), 0);
    for _ in 0..steps {
        let t = env.step(policy.randint(n as u64) as usize);
        assert_eq!(t.obs.len(), 64 * 64 * 3);
        rewards.push(t.reward);
        lives.extend(t.info.lives);
        if t.done {
            episodes += 1;
            env.reset(None);
        }
    }
    (rewards, lives, episodes)
}

#[test]
fn breakout_and_pong_shapes_and_reward_signs() {
    if !venv() {
        return;
    }
    let start = |game| {
        let g = atari::find(game).unwrap();
        PythonEnv::start(
            launcher().command(Some(g), 3, None),
            Duration::from_secs(120),
        )
        .unwrap()
    };
    // Breakout: NOOP FIRE RIGHT LEFT; bricks give positive rewards only; 5 lives.
    let mut b = start("Breakout");
    assert_eq!(b.hello().kind, Kind::Atari);
    assert_eq!(b.hello().actions, ["NOOP", "FIRE", "RIGHT", "LEFT"]);
    let obs = b.reset(None).to_vec();
    assert_eq!(obs.len(), 64 * 64 * 3);
    assert!(obs.iter().any(|&v| v > 0), "a black first frame");
    let (rewards, lives, episodes) = play(&mut b, 3000, 1);
    assert!(
        rewards.iter().all(|&r| r >= 0.0),
        "Breakout gives no negative reward"
    );
    assert!(
        rewards.iter().any(|&r| r > 0.0),
        "3000 random steps broke no brick"
    );
    assert_eq!(lives.iter().max(), Some(&5));
    assert!(
        lives.contains(&1) || episodes > 0,
        "no life was lost in 3000 steps"
    );
    // Pong: six actions; the opponent scores against a random player (−1), points are ±1.
    let mut p = start("pong");
    assert_eq!(p.num_actions(), 6);
    p.reset(None);
    let (rewards, lives, _) = play(&mut p, 2000, 2);
    assert!(rewards.iter().all(|&r| r == 0.0 || r.abs() == 1.0));
    assert!(rewards.iter().filter(|&&r| r == -1.0).count() >= 5);
    assert!(
        lives.iter().all(|&l| l == 0),
        "Pong has no lives: {lives:?}"
    );
    assert!(b.take_error().is_none() && p.take_error().is_none());
}

fn signal(pid: u32, sig: &str) {
    let ok = std::process::Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(ok, "kill {sig} {pid}");
}

#[test]
fn a_hung_then_killed_worker_is_restarted_once_then_reported() {
    if !venv() {
        return;
    }
    let g = atari::find("Pong").unwrap();
    let mut env =
        PythonEnv::start(launcher().command(Some(g), 5, None), Duration::from_secs(3)).unwrap();
    env.reset(None);
    let (_, _, _) = play(&mut env, 10, 1);
    // Hung (stopped): the step times out, the episode is cut, a new worker takes over.
    let first = env.worker_pid();
    signal(first, "-STOP");
    let t = env.step(0);
    assert!(
        t.done && t.info.discount == 1.0,
        "a cut episode is done, not terminal"
    );
    assert_eq!(env.restarts(), 1);
    assert_ne!(env.worker_pid(), first);
    assert!(env.take_error().is_none(), "one failure is survived");
    assert_eq!(env.reset(None).len(), 64 * 64 * 3);
    let (rewards, _, _) = play(&mut env, 50, 2);
    assert_eq!(rewards.len(), 50);
    // Killed: the second failure is final and says why.
    signal(env.worker_pid(), "-KILL");
    let t = env.step(0);
    assert!(t.done);
    let e = env
        .take_error()
        .expect("the second failure is reported")
        .to_string();
    assert!(
        e.contains("closed its output") || e.contains("cannot write"),
        "{e}"
    );
    assert!(
        e.contains("giving up") && e.contains("stderr ended with"),
        "{e}"
    );
    // The env stays unusable, and says so only once.
    assert!(env.step(0).done);
    assert!(env.take_error().is_none());
}

#[test]
fn vectorised_python_envs_step_together() {
    if !venv() {
        return;
    }
    let maker = EnvMaker::python(EnvSpec::parse("atari:Pong").unwrap(), launcher()).unwrap();
    let mut envs = maker.make(0, 3, None).unwrap();
    envs.reset().unwrap();
    assert_eq!(envs.num_actions(), 6);
    let steps = envs.step(&[0, 1, 2]).unwrap();
    assert_eq!(steps.len(), 3);
    assert_eq!(envs.obs.len(), 3 * 64 * 64 * 3);
    let e = envs.step(&[0, 1, 6]).unwrap_err().to_string();
    assert!(e.contains("outside 0..6"), "{e}");
}

fn children(pid: u32) -> Vec<u32> {
    let out = std::process::Command::new("pgrep")
        .args(["-P", &pid.to_string()])
        .output()
        .expect("pgrep (procps)");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.trim().parse().ok())
        .collect()
}

fn wait_for(what: &str, secs: u64, mut f: impl FnMut() -> bool) {
    let t0 = std::time::Instant::now();
    while !f() {
        assert!(
            t0.elapsed().as_secs() < secs,
            "timed out waiting for {what}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// `train --env atari:Pong` (tiny preset): a worker killed once is restarted and training
/// goes on; killed again, training stops with the reason after writing a checkpoint, and
/// `--resume` continues the run with new episodes.
#[test]
fn training_survives_one_worker_failure_and_stops_cleanly_at_the_second() {
    if !venv() {
        return;
    }
    if emerald_wgpu::Gpu::from_arg(None).is_err() {
        assert!(
            std::env::var("CI").map_or(true, |v| v != "true"),
            "CI=true: no GPU adapter"
        );
        eprintln!("SKIPPED: no GPU adapter");
        return;
    }
    let bin = env!("CARGO_BIN_EXE_emerald-wgpu");
    let d = std::env::temp_dir().join(format!("emerald-bridge-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let ds = d.display().to_string();
    let log = d.with_extension("log");
    let mut child = std::process::Command::new(bin)
        .args([
            "train",
            "--env",
            "atari:Pong",
            "--preset",
            "tiny",
            "--steps",
            "1000000",
            "--quiet",
            "--set",
            "checkpoint_every=2",
            "--run-dir",
            &ds,
        ])
        .env("EMERALD_VENV", venv_dir())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let pid = child.id();
    // Both envs' workers up and the first checkpoint written (updates are running).
    wait_for("two workers and a checkpoint", 180, || {
        children(pid).len() == 2 && d.join("checkpoint.safetensors").exists()
    });
    let before = children(pid);
    signal(before[0], "-KILL");
    let mut fresh = 0;
    wait_for("the restarted worker", 120, || {
        let now = children(pid);
        match now.iter().find(|p| !before.contains(p)) {
            Some(&p) if now.len() == 2 => {
                fresh = p;
                true
            }
            _ => false,
        }
    });
    // Training goes on with the new worker: more metrics lines appear.
    let lines =
        || std::fs::read_to_string(d.join("metrics.jsonl")).map_or(0, |s| s.lines().count());
    let n0 = lines();
    wait_for("an update after the restart", 180, || lines() > n0);
    signal(fresh, "-KILL");
    let t0 = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(t0.elapsed().as_secs() < 120, "training did not stop");
        std::thread::sleep(Duration::from_millis(100));
    };
    let err = std::fs::read_to_string(&log).unwrap();
    assert!(!status.success(), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains("restarting it (1 of 1)"), "{err}");
    assert!(
        err.contains("training stopped") && err.contains("giving up"),
        "{err}"
    );
    assert!(err.contains("`--resume` continues it"), "{err}");
    assert!(d.join("checkpoint.safetensors").exists());
    // Resume: the Python envs start new episodes; a few more frames are trained.
    let out = std::process::Command::new(bin)
        .args([
            "train",
            "--resume",
            "--run-dir",
            &ds,
            "--steps",
            "1",
            "--quiet",
        ])
        .env("EMERALD_VENV", venv_dir())
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{e}");
    assert!(
        e.contains("episodes in progress at the checkpoint are cut"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&d);
    let _ = std::fs::remove_file(&log);
}

/// No Python to make the venv with: a clear error before any work, not a panic.
#[test]
fn a_missing_python_is_a_clear_error() {
    let empty = std::env::temp_dir().join(format!("emerald-no-venv-{}", std::process::id()));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_emerald-wgpu"))
        .args(["eval", "--random", "--env", "atari:Pong", "--episodes", "1"])
        .env("EMERALD_VENV", &empty)
        .env("EMERALD_PYTHON", "/nonexistent/python3")
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(!e.contains("panicked"), "{e}");
    assert!(
        e.contains("need Python 3") && e.contains("`/nonexistent/python3` was not found"),
        "{e}"
    );
    assert!(!empty.exists(), "nothing is created without Python");
}
