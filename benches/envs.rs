//! The Python environment bridge: steps per second of stock Crafter through 1 and 16
//! workers and of Atari (Breakout) through 1, against the plain Python loop (the worker's
//! own env classes stepped in-process, `tools/python_env_speed.py`) measured in the same run.
//! Needs the project's `.venv` (`tools/setup-python.sh`).
//!
//! `cargo bench --bench envs`

use criterion::{Criterion, Throughput};
use emerald_wgpu::envs::crafter::rng::Mt19937;
use emerald_wgpu::envs::python::{DEFAULT_TIMEOUT, Launcher, PythonEnv};
use emerald_wgpu::envs::{Env, EnvMaker, EnvSpec, atari};
use std::time::{Duration, Instant};

fn python_loop(kind: &str, steps: u32) {
    let dir = env!("CARGO_MANIFEST_DIR");
    let out = std::process::Command::new(format!("{dir}/.venv/bin/python"))
        .args([
            &format!("{dir}/tools/python_env_speed.py"),
            kind,
            &steps.to_string(),
        ])
        .output();
    match out {
        Ok(o) if o.status.success() => {
            for line in String::from_utf8_lossy(&o.stdout).lines() {
                println!("plain python loop, {kind}: {line}");
            }
        }
        Ok(o) => println!(
            "plain python loop, {kind}: failed: {}",
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => println!("plain python loop, {kind}: not run ({e})"),
    }
}

fn one_worker(
    c: &mut Criterion,
    launcher: &Launcher,
    name: &str,
    game: Option<&'static atari::AtariGame>,
) {
    let mut env =
        PythonEnv::start(launcher.command(game, 0, Some(10_000)), DEFAULT_TIMEOUT).expect("worker");
    env.reset(None);
    let n = env.num_actions() as u64;
    let mut policy = Mt19937::new(0);
    let mut g = c.benchmark_group("bridge");
    g.sample_size(20).measurement_time(Duration::from_secs(8));
    g.throughput(Throughput::Elements(1));
    g.bench_function(format!("{name}, 1 worker, step (resets excluded)"), |b| {
        b.iter_custom(|iters| {
            let mut spent = Duration::ZERO;
            for _ in 0..iters {
                let a = policy.randint(n) as usize;
                let t0 = Instant::now();
                let done = env.step(a).done;
                spent += t0.elapsed();
                if done {
                    env.reset(None);
                }
            }
            spent
        })
    });
    g.bench_function(format!("{name}, 1 worker, resets included"), |b| {
        b.iter(|| {
            if env.step(policy.randint(n) as usize).done {
                env.reset(None);
            }
        })
    });
    g.finish();
}

fn main() {
    let launcher = Launcher::at(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/.venv"
    )))
    .expect("the project's venv (tools/setup-python.sh)");
    python_loop("crafter", 3000);
    python_loop("atari:breakout", 3000);
    let mut c = Criterion::default().configure_from_args();
    one_worker(&mut c, &launcher, "crafter-py", None);
    one_worker(&mut c, &launcher, "atari:Breakout", atari::find("breakout"));

    let maker = EnvMaker::python(EnvSpec::CrafterPy, launcher).expect("maker");
    let mut vec = maker.make(0, 16, Some(10_000)).expect("16 workers");
    vec.reset().expect("reset");
    let mut policy = Mt19937::new(1);
    let mut g = c.benchmark_group("bridge");
    g.sample_size(20).measurement_time(Duration::from_secs(10));
    g.throughput(Throughput::Elements(16));
    g.bench_function("crafter-py, 16 workers (resets included)", |b| {
        b.iter(|| {
            let actions: Vec<usize> = (0..16).map(|_| policy.randint(17) as usize).collect();
            vec.step(&actions).expect("step").len()
        })
    });
    g.finish();
    c.final_summary();
}
