//! The backend translation test (kernels-tests/backends.rs) translates the pipelines of
//! `kernels-tests/pipelines.txt`; this test keeps that catalogue true: a short `tiny`
//! training run and `dream` on this adapter, under the CPU rule and under the GPU rule,
//! compile no pipeline the catalogue lacks (issue 17).

mod common;

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_emerald-wgpu");
const CATALOGUE: &str = include_str!("../kernels-tests/pipelines.txt");

#[test]
fn every_pipeline_a_run_compiles_is_in_the_catalogue() {
    if !common::trainer_ready() {
        return;
    }
    let known: std::collections::HashSet<&str> = CATALOGUE
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .collect();
    let dir = std::env::temp_dir().join(format!("emerald-catalogue-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let log = dir.join("pipelines.log");
    for (i, kernels) in ["", "matmul=tiled_vec4,attention=wg64"].iter().enumerate() {
        let run = dir.join(format!("run{i}"));
        let run_s = run.display().to_string();
        let png = dir.join(format!("dream{i}.png")).display().to_string();
        let commands: [&[&str]; 2] = [
            &[
                "train",
                "--preset",
                "tiny",
                "--steps",
                "40",
                "--quiet",
                "--run-dir",
                run_s.as_str(),
            ],
            &[
                "dream",
                "--run-dir",
                run_s.as_str(),
                "--out",
                png.as_str(),
                "--context",
                "4",
                "--horizon",
                "4",
            ],
        ];
        for args in commands {
            let out = Command::new(BIN)
                .args(args)
                .env("EMERALD_PIPELINE_LOG", &log)
                .env("EMERALD_KERNELS", kernels)
                .env("EMERALD_TUNE", "off")
                .env_remove("EMERALD_SHADERS_DIR")
                .output()
                .expect("run the binary");
            assert!(
                out.status.success(),
                "{args:?} with EMERALD_KERNELS={kernels}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
    let compiled = std::fs::read_to_string(&log).expect("the pipeline log was written");
    let _ = std::fs::remove_dir_all(&dir);
    let lines: Vec<&str> = compiled.lines().collect();
    assert!(lines.len() > 20, "only {} pipelines logged", lines.len());
    let missing: Vec<&&str> = lines.iter().filter(|l| !known.contains(**l)).collect();
    assert!(
        missing.is_empty(),
        "pipelines the engine compiles that kernels-tests/pipelines.txt lacks (the backend \
         translation test never sees them); run tools/harvest-pipelines.sh:\n{}",
        missing
            .iter()
            .map(|l| format!("  {l}"))
            .collect::<Vec<_>>()
            .join("\n")
    );
}
