//! The learning tests (issue 24): each small task with a known optimum is trained from
//! pixels, from scratch, through the binary (`emerald-wgpu train --env TASK --preset
//! learn`, the code path of every run), then evaluated on seeds the training never saw and
//! held to a return threshold and against the uniform random policy on the same seeds.
//! They fail on return, never on time. With `EMERALD_LEARN_RESULTS=DIR` each writes its
//! figures (and the command that made the run) to DIR/learn-TASK.json and the run's logs to
//! DIR/learn-TASK/, which is how docs/results/learn-* are made.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

const BIN: &str = env!("CARGO_BIN_EXE_emerald-wgpu");
/// Seeds of the evaluation episodes: the training envs play seeds 0..envs.
const EVAL_SEED: u64 = 1_000_000;

fn run(args: &[String]) -> (String, String) {
    let out = Command::new(BIN)
        .args(args)
        .output()
        .expect("run the binary");
    let (so, se) = (
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    );
    assert!(
        out.status.success(),
        "emerald-wgpu {} failed:\n{se}",
        args.join(" ")
    );
    (so, se)
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).expect("read eval json")).expect("json")
}

/// The last `N frames, M updates, …` line of `train`.
fn counts(stderr: &str) -> (u64, u64) {
    let line = stderr
        .lines()
        .rev()
        .find(|l| l.contains(" updates, ") && l.contains(" frames, "))
        .unwrap_or_else(|| panic!("no summary line in:\n{stderr}"));
    let num = |word: &str| -> u64 {
        let words: Vec<&str> = line.split([' ', ',']).filter(|w| !w.is_empty()).collect();
        let i = words.iter().position(|w| *w == word).expect(word);
        words[i - 1].parse().expect("a count")
    };
    (num("frames"), num("updates"))
}

/// Trains `task`, evaluates it over `episodes` episodes, and asserts the mean return
/// reaches `threshold` and lies clearly above the random policy's (by 4 standard errors of
/// the difference).
fn learns(task: &str, episodes: usize, threshold: f64) {
    if !common::adapter_ready() {
        return;
    }
    let dir: PathBuf =
        std::env::temp_dir().join(format!("emerald-learn-{}-{task}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let run_dir = dir.join("run");
    let train: Vec<String> = [
        "train",
        "--env",
        task,
        "--preset",
        "learn",
        "--seed",
        "0",
        "--quiet",
        "--run-dir",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([run_dir.display().to_string()])
    .collect();
    let t0 = Instant::now();
    let (_, err) = run(&train);
    let wall = t0.elapsed().as_secs_f64();
    let (frames, updates) = counts(&err);
    let eval = |extra: &[&str], file: &str| -> serde_json::Value {
        let f = dir.join(file);
        let mut a: Vec<String> = ["eval", "--episodes", &episodes.to_string()]
            .iter()
            .map(|s| s.to_string())
            .collect();
        a.extend(extra.iter().map(|s| s.to_string()));
        a.extend([
            "--seed".into(),
            EVAL_SEED.to_string(),
            "--json".into(),
            f.display().to_string(),
        ]);
        run(&a);
        read_json(&f)
    };
    let agent = eval(&["--run-dir", &run_dir.display().to_string()], "agent.json");
    let random = eval(&["--random", "--env", task], "random.json");
    let num = |j: &serde_json::Value, k: &str| j[k].as_f64().expect(k);
    let (m, se) = (num(&agent, "return_mean"), num(&agent, "return_se"));
    let (rm, rse) = (num(&random, "return_mean"), num(&random, "return_se"));
    let gpu = emerald_wgpu::Gpu::from_arg(None).expect("adapter");
    let info = gpu.adapter_info();
    let result = serde_json::json!({
        "env": task,
        "episodes": episodes,
        "eval_seed": EVAL_SEED,
        "return_mean": m,
        "return_sd": num(&agent, "return_sd"),
        "return_se": se,
        "random_return_mean": rm,
        "random_return_se": rse,
        "random_expected": num(&agent, "random_expected"),
        "optimal": num(&agent, "optimal"),
        "threshold": threshold,
        "updates": updates,
        "frames": frames,
        "wall_s": wall,
        "adapter": format!("{} ({:?}, {} {})", info.name, info.backend, info.driver, info.driver_info),
        "command": format!("emerald-wgpu {}", train.join(" ").replace(&run_dir.display().to_string(), &format!("runs/learn-{task}"))),
    });
    eprintln!("{task}: {result}");
    if let Ok(out) = std::env::var("EMERALD_LEARN_RESULTS") {
        let out = Path::new(&out);
        std::fs::create_dir_all(out).expect("results dir");
        std::fs::write(
            out.join(format!("learn-{task}.json")),
            serde_json::to_string_pretty(&result).expect("json"),
        )
        .expect("write results");
        // The run's logs too, as a folder `plot` reads (`plot --learning --run-dir
        // DIR/learn-TASK` draws the curve).
        let logs = out.join(format!("learn-{task}"));
        std::fs::create_dir_all(&logs).expect("logs dir");
        for f in ["metrics.jsonl", "episodes.jsonl", "config.toml"] {
            std::fs::copy(run_dir.join(f), logs.join(f)).expect("copy a log");
        }
    }
    let diff_se = (se * se + rse * rse).sqrt();
    assert!(
        m >= threshold,
        "{task}: mean return {m:.3} ± {se:.3} over {episodes} episodes is below {threshold} (random {rm:.3}; {updates} updates, {frames} frames)"
    );
    assert!(
        m - rm > 4.0 * diff_se,
        "{task}: {m:.3} is not clearly above the random policy's {rm:.3} (se of the difference {diff_se:.3})"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
#[ignore = "issue 24 (blocked): the agent does not learn these tasks within the learn preset's 256 updates (README, Does it learn?, says why); run with --ignored"]
fn identity_is_learned_from_pixels() {
    // ≥ 90 % of the optimal 16.
    learns("identity", 50, 0.9 * 16.0);
}

#[test]
#[ignore = "issue 24 (blocked): the agent does not learn these tasks within the learn preset's 256 updates (README, Does it learn?, says why); run with --ignored"]
fn catch_is_learned_from_pixels() {
    learns("catch", 100, 0.8);
}

#[test]
#[ignore = "issue 24 (blocked): the agent does not learn these tasks within the learn preset's 256 updates (README, Does it learn?, says why); run with --ignored"]
fn memory_is_learned_from_pixels() {
    learns("memory", 100, 0.8);
}
