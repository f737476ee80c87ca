//! The same machine's BLAS as a baseline: numpy's matmul (OpenBLAS or MKL) timed on the same
//! shapes in the same run, so that a figure can be quoted as a ratio (machines differ by 2×
//! and runs by ±40 %; a ratio from one run does not).

use super::MatmulShape;
use std::path::PathBuf;
use std::process::Command;

/// Times each shape with numpy (float32, median of up to 9 runs within about a second after
/// an untimed one) and returns GFLOP/s per shape. The interpreter: `$EMERALD_PYTHON`, the
/// project's venv (`$EMERALD_VENV`, the cache's venv), then `python3`, the first that imports
/// numpy. `Err` says why there is no baseline (no interpreter with numpy, or it failed).
pub fn numpy_gflops(shapes: &[MatmulShape]) -> Result<Vec<f64>, String> {
    let py = interpreter().ok_or_else(|| {
        "no Python with numpy found (set EMERALD_PYTHON to one, or run tools/setup-python.sh)"
            .to_string()
    })?;
    let list: Vec<String> = shapes
        .iter()
        .map(|s| format!("({},{},{},{},{})", s.batch, s.m, s.k, s.n, u8::from(s.tb)))
        .collect();
    let script = format!(
        "import numpy as np, time\n\
         for (bt, m, k, n, tb) in [{}]:\n\
         \x20   a = np.random.rand(bt, m, k).astype(np.float32)\n\
         \x20   b = np.random.rand(bt, n, k).astype(np.float32) if tb else np.random.rand(bt, k, n).astype(np.float32)\n\
         \x20   f = (lambda: a @ b.transpose(0, 2, 1)) if tb else (lambda: a @ b)\n\
         \x20   f()\n\
         \x20   t = []; t0 = time.perf_counter()\n\
         \x20   while len(t) < 9 and (len(t) < 3 or time.perf_counter() - t0 < 1.0):\n\
         \x20       s = time.perf_counter(); f(); t.append(time.perf_counter() - s)\n\
         \x20   t.sort(); print(2.0 * bt * m * k * n / t[len(t) // 2] / 1e9)\n",
        list.join(",")
    );
    let out = Command::new(&py)
        .args(["-c", &script])
        .output()
        .map_err(|e| format!("{}: {e}", py.display()))?;
    if !out.status.success() {
        return Err(format!(
            "{} failed: {}",
            py.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let v: Vec<f64> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.trim().parse().ok())
        .collect();
    if v.len() != shapes.len() {
        return Err(format!(
            "{} printed {} figures for {} shapes",
            py.display(),
            v.len(),
            shapes.len()
        ));
    }
    Ok(v)
}

fn interpreter() -> Option<PathBuf> {
    let mut cands: Vec<PathBuf> = Vec::new();
    if let Some(p) = std::env::var_os("EMERALD_PYTHON").filter(|p| !p.is_empty()) {
        cands.push(PathBuf::from(p));
    }
    let venv = crate::envs::python::venv::venv_dir();
    cands.push(venv.join("bin").join("python"));
    cands.push(PathBuf::from(".venv/bin/python"));
    cands.push(PathBuf::from("python3"));
    cands.into_iter().find(|p| {
        Command::new(p)
            .args(["-c", "import numpy"])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false)
    })
}
