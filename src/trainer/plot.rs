//! `emerald-wgpu plot`: a run's curves, or several runs' overlaid, as one PNG of twelve
//! panels: training-episode and eval return against environment frames; against updates the
//! world-model and reward losses, and the diagnostics that say why a policy does or does not
//! move (issue 24): the reward head's error on the replayed batch, the imagined λ-return, the
//! return scale S, the critic's error against its λ-return targets, the policy's entropy as
//! a fraction of uniform (1 = a policy that has not moved), the normalised advantage's mean
//! and spread, and updates per second. Each panel has tick values on both axes, the raw
//! points (pale) and a smoothed line (a trailing mean of 20 points), one colour per run and
//! a legend. On the learning tasks the return panels draw the optimal and the random
//! policy's return as dashed lines. `--learning` draws instead one panel per run: its
//! training-episode return against updates, with those two lines.

use super::picture::{Anchor, Picture, Rgb, TextSize};
use crate::envs::tasks::Task;
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// A panel's size in pixels, and the layout: 4 × 3 panels under a legend strip.
const PW: usize = 420;
const PH: usize = 280;
const COLS: usize = 4;
const ROWS: usize = 3;
const LEGEND: usize = 26;
/// The picture's size: (1680, 866).
pub const SIZE: (usize, usize) = (COLS * PW, LEGEND + ROWS * PH);

/// Points averaged by the smoothed line.
const SMOOTH: usize = 20;

const WHITE: Rgb = [255, 255, 255];
const INK: Rgb = [40, 40, 40];
const GRID: Rgb = [228, 228, 228];
const AXIS: Rgb = [150, 150, 150];
/// The reference lines: optimal return (green) and the random policy's (red).
const OPTIMAL: Rgb = [0, 150, 70];
const RANDOM: Rgb = [200, 40, 40];
/// Colour-blind-safe colours (Okabe–Ito), one per run in order.
const PALETTE: [Rgb; 6] = [
    [0, 114, 178],
    [230, 159, 0],
    [0, 158, 115],
    [204, 121, 167],
    [213, 94, 0],
    [86, 180, 233],
];

/// `c` mixed two thirds of the way to white: the raw points under a run's smoothed line.
fn pale(c: Rgb) -> Rgb {
    [
        ((c[0] as u16 + 2 * 255) / 3) as u8,
        ((c[1] as u16 + 2 * 255) / 3) as u8,
        ((c[2] as u16 + 2 * 255) / 3) as u8,
    ]
}

/// Round tick positions covering [lo, hi]: steps of 1, 2 or 5 × 10ᵏ, at most `n` + 1 of them.
pub fn ticks(lo: f64, hi: f64, n: usize) -> (Vec<f64>, f64) {
    let span = (hi - lo).max(f64::MIN_POSITIVE);
    let e = (span / n as f64).log10().floor() as i32;
    // m · 10ᵉ, computed as an integer over a power of ten so that 3 × 0.2 reads 0.6.
    let at = |units: f64| {
        if e >= 0 {
            units * 10f64.powi(e)
        } else {
            units / 10f64.powi(-e)
        }
    };
    let m = [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .find(|&m| span / at(m) <= n as f64)
        .unwrap_or(10.0);
    let step = at(m);
    let mut v = Vec::new();
    let mut k = (lo / step).ceil();
    while k * step <= hi + step * 1e-9 {
        v.push(at(k * m));
        k += 1.0;
    }
    (v, step)
}

/// A tick value as text, with as many decimals as its step needs: 20K, 1.5M, 0.25, 3.
pub fn tick_label(v: f64, step: f64) -> String {
    let (scale, suffix) = if step >= 1e5 {
        (1e6, "M")
    } else if step >= 1e3 {
        (1e3, "K")
    } else {
        (1.0, "")
    };
    let decimals = (-(step / scale).log10().floor()).max(0.0) as usize;
    let s = format!("{:.*}", decimals.min(6), v / scale);
    // −0 reads as 0.
    let s = if s.trim_start_matches(['-', '0', '.']).is_empty() {
        "0".to_string()
    } else {
        s
    };
    format!("{s}{suffix}")
}

/// One run's points for a panel: the raw (x, y) and the smoothed line through them.
struct Curve {
    raw: Vec<(f64, f64)>,
    smooth: Vec<(f64, f64)>,
}

fn curve(mut raw: Vec<(f64, f64)>, log: bool) -> Curve {
    raw.retain(|p| p.0.is_finite() && p.1.is_finite() && (!log || p.1 > 0.0));
    if log {
        for p in &mut raw {
            p.1 = p.1.log10();
        }
    }
    let smooth = (0..raw.len())
        .map(|i| {
            let w = &raw[i.saturating_sub(SMOOTH - 1)..=i];
            (
                raw[i].0,
                w.iter().map(|p| p.1).sum::<f64>() / w.len() as f64,
            )
        })
        .collect();
    Curve { raw, smooth }
}

/// A horizontal reference line of a panel: its value, colour and label.
#[derive(Debug, Clone, Copy)]
struct Reference {
    y: f64,
    colour: Rgb,
    label: &'static str,
}

/// The optimal and random returns of a learning task's runs, as reference lines.
fn task_references(task: Option<Task>) -> Vec<Reference> {
    task.map(|t| {
        vec![
            Reference {
                y: t.optimal_return(),
                colour: OPTIMAL,
                label: "optimal",
            },
            Reference {
                y: t.random_return(),
                colour: RANDOM,
                label: "random",
            },
        ]
    })
    .unwrap_or_default()
}

/// A panel at (ox, oy): title, axes with ticks, one curve per run (log: y is log₁₀ of the
/// value, labelled with the value) and dashed reference lines (not with log).
#[allow(clippy::too_many_arguments)]
fn panel(
    pic: &mut Picture,
    ox: usize,
    oy: usize,
    title: &str,
    xlabel: &str,
    log: bool,
    curves: &[Curve],
    refs: &[Reference],
) {
    let (ox, oy) = (ox as i64, oy as i64);
    let (x0, x1) = (ox + 58, ox + PW as i64 - 14);
    let (y0, y1) = (oy + 24, oy + PH as i64 - 38);
    pic.text(ox + 10, oy + 6, title, INK, Anchor::Left, TextSize::Large);
    pic.text(x1, y1 + 22, xlabel, AXIS, Anchor::Right, TextSize::Small);
    let pts: Vec<(f64, f64)> = curves.iter().flat_map(|c| c.raw.iter().copied()).collect();
    if pts.is_empty() {
        pic.text(
            (x0 + x1) / 2,
            (y0 + y1) / 2,
            "no data yet",
            AXIS,
            Anchor::Center,
            TextSize::Small,
        );
        return;
    }
    let fold = |f: fn(f64, f64) -> f64, init: f64, y: bool| {
        pts.iter().map(|p| if y { p.1 } else { p.0 }).fold(init, f)
    };
    let (mut xmin, mut xmax) = (
        fold(f64::min, f64::MAX, false),
        fold(f64::max, f64::MIN, false),
    );
    let (mut ymin, mut ymax) = (
        fold(f64::min, f64::MAX, true),
        fold(f64::max, f64::MIN, true),
    );
    for r in refs {
        (ymin, ymax) = (ymin.min(r.y), ymax.max(r.y));
    }
    if xmax <= xmin {
        (xmin, xmax) = (xmin - 0.5, xmax + 0.5);
    }
    if ymax <= ymin {
        (ymin, ymax) = (ymin - 0.5, ymax + 0.5);
    }
    let pad = (ymax - ymin) * 0.05;
    (ymin, ymax) = (ymin - pad, ymax + pad);
    let sx = |x: f64| x0 + ((x - xmin) / (xmax - xmin) * (x1 - x0) as f64).round() as i64;
    let sy = |y: f64| y1 - ((y - ymin) / (ymax - ymin) * (y1 - y0) as f64).round() as i64;
    let (xt, xstep) = ticks(xmin, xmax, 5);
    for &t in &xt {
        pic.line((sx(t), y0), (sx(t), y1), GRID, 1);
        pic.line((sx(t), y1), (sx(t), y1 + 4), AXIS, 1);
        pic.text(
            sx(t),
            y1 + 7,
            &tick_label(t, xstep),
            INK,
            Anchor::Center,
            TextSize::Small,
        );
    }
    let (yt, ystep) = ticks(ymin, ymax, 5);
    for &t in &yt {
        pic.line((x0, sy(t)), (x1, sy(t)), GRID, 1);
        pic.line((x0 - 4, sy(t)), (x0, sy(t)), AXIS, 1);
        let label = if log {
            // Decades read as 0.01, 0.1, 1, 10; finer ticks with two significant digits.
            let v = 10f64.powf(t);
            let s = if ystep >= 1.0 {
                v
            } else {
                10f64.powf(v.log10().floor() - 1.0)
            };
            tick_label(v, s)
        } else {
            tick_label(t, ystep)
        };
        pic.text(
            x0 - 7,
            sy(t) - 4,
            &label,
            INK,
            Anchor::Right,
            TextSize::Small,
        );
    }
    pic.line((x0, y1), (x1, y1), AXIS, 1);
    pic.line((x0, y0), (x0, y1), AXIS, 1);
    for r in refs {
        let y = sy(r.y);
        let mut x = x0;
        while x < x1 {
            pic.line((x, y), ((x + 6).min(x1), y), r.colour, 1);
            x += 10;
        }
        pic.text(
            x1 - 2,
            y - 11,
            r.label,
            r.colour,
            Anchor::Right,
            TextSize::Small,
        );
    }
    for (i, c) in curves.iter().enumerate() {
        let col = PALETTE[i % PALETTE.len()];
        for &p in &c.raw {
            pic.rect(sx(p.0) - 1, sy(p.1) - 1, 3, 3, pale(col));
        }
    }
    for (i, c) in curves.iter().enumerate() {
        let col = PALETTE[i % PALETTE.len()];
        for w in c.smooth.windows(2) {
            pic.line((sx(w[0].0), sy(w[0].1)), (sx(w[1].0), sy(w[1].1)), col, 2);
        }
        if let [p] = c.smooth[..] {
            pic.rect(sx(p.0) - 2, sy(p.1) - 2, 5, 5, col);
        }
    }
}

fn read_jsonl(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

fn pairs(rows: &[serde_json::Value], x: &str, y: &str) -> Vec<(f64, f64)> {
    rows.iter()
        .filter_map(|r| Some((r[x].as_f64()?, r[y].as_f64()?)))
        .collect()
}

/// The learning task a run directory trained on (its config.toml's `env`), if any.
fn run_task(d: &Path) -> Option<Task> {
    let text = std::fs::read_to_string(d.join("config.toml")).ok()?;
    let t: toml::Table = text.parse().ok()?;
    Task::parse(t.get("env")?.as_str()?)
}

/// The legend strip: a swatch and the directory of each run.
fn legend(pic: &mut Picture, run_dirs: &[PathBuf]) {
    let mut x = 12i64;
    for (i, d) in run_dirs.iter().enumerate() {
        let col = PALETTE[i % PALETTE.len()];
        pic.rect(x, 9, 18, 8, col);
        let name = d.display().to_string();
        pic.text(x + 24, 8, &name, INK, Anchor::Left, TextSize::Small);
        x += 24 + Picture::text_width(&name, TextSize::Small) + 24;
    }
    pic.text(
        pic.width() as i64 - 12,
        8,
        &format!("points: raw; lines: mean of the last {SMOOTH}"),
        AXIS,
        Anchor::Right,
        TextSize::Small,
    );
}

fn logs(d: &Path) -> Result<[Vec<serde_json::Value>; 3]> {
    let metrics = read_jsonl(&d.join("metrics.jsonl"));
    let episodes = read_jsonl(&d.join("episodes.jsonl"));
    let evals = read_jsonl(&d.join("evals.jsonl"));
    if metrics.is_empty() && episodes.is_empty() {
        return Err(Error::Invalid(format!(
            "plot: {} has no metrics.jsonl or episodes.jsonl yet (is it a run directory?)",
            d.display()
        )));
    }
    Ok([metrics, episodes, evals])
}

/// Draws the curves of `run_dirs` (one colour each) into `out`.
pub fn plot(run_dirs: &[PathBuf], out: &Path) -> Result<()> {
    if run_dirs.is_empty() {
        return Err(Error::Invalid("plot: give at least one --run-dir".into()));
    }
    // (title, x label, log scale, log file, x key, y key), one panel each.
    const PANELS: [(&str, &str, bool, usize, &str, &str); COLS * ROWS] = [
        (
            "training-episode return",
            "environment frames",
            false,
            1,
            "env_frames",
            "return",
        ),
        (
            "eval return (mean of its episodes)",
            "environment frames",
            false,
            2,
            "env_frames",
            "return_mean",
        ),
        (
            "world-model loss (log scale)",
            "updates",
            true,
            0,
            "updates",
            "loss_wm",
        ),
        (
            "reward loss (log scale)",
            "updates",
            true,
            0,
            "updates",
            "loss_rew",
        ),
        (
            "reward head's error |E[r] - r|",
            "updates",
            false,
            0,
            "updates",
            "reward_error",
        ),
        (
            "imagined lambda-return",
            "updates",
            false,
            0,
            "updates",
            "imagined_return",
        ),
        (
            "return scale S",
            "updates",
            false,
            0,
            "updates",
            "return_scale",
        ),
        (
            "critic's error |v - R| on its targets",
            "updates",
            false,
            0,
            "updates",
            "critic_error",
        ),
        (
            "policy entropy / uniform's",
            "updates",
            false,
            0,
            "updates",
            "entropy_fraction",
        ),
        (
            "advantage mean (normalised)",
            "updates",
            false,
            0,
            "updates",
            "advantage_mean",
        ),
        (
            "advantage spread (sd, normalised)",
            "updates",
            false,
            0,
            "updates",
            "advantage_sd",
        ),
        (
            "updates per second",
            "updates",
            false,
            0,
            "updates",
            "updates_per_s",
        ),
    ];
    let mut panels: Vec<Vec<Curve>> = (0..PANELS.len()).map(|_| Vec::new()).collect();
    for d in run_dirs {
        let files = logs(d)?;
        for (k, p) in PANELS.iter().enumerate() {
            panels[k].push(curve(pairs(&files[p.3], p.4, p.5), p.2));
        }
    }
    // Reference lines where every run is of the same learning task.
    let tasks: Vec<Option<Task>> = run_dirs.iter().map(|d| run_task(d)).collect();
    let same = tasks.windows(2).all(|w| w[0] == w[1]);
    let returns = task_references(if same { tasks[0] } else { None });
    let uniform = [Reference {
        y: 1.0,
        colour: RANDOM,
        label: "uniform",
    }];
    let (w, h) = SIZE;
    let mut pic = Picture::new(w, h, WHITE);
    legend(&mut pic, run_dirs);
    for (k, (p, curves)) in PANELS.iter().zip(&panels).enumerate() {
        let (ox, oy) = ((k % COLS) * PW, LEGEND + (k / COLS) * PH);
        let refs: &[Reference] = match k {
            0 | 1 => &returns,
            8 => &uniform,
            _ => &[],
        };
        panel(&mut pic, ox, oy, p.0, p.1, p.2, curves, refs);
    }
    pic.save_png(out)
}

/// `plot --learning`: one panel per run, its training-episode return against updates
/// (episodes.jsonl), with the task's optimal and random returns as lines.
pub fn plot_learning(run_dirs: &[PathBuf], out: &Path) -> Result<()> {
    if run_dirs.is_empty() {
        return Err(Error::Invalid("plot: give at least one --run-dir".into()));
    }
    let cols = run_dirs.len().min(COLS);
    let rows = run_dirs.len().div_ceil(cols);
    let mut pic = Picture::new(cols * PW, LEGEND + rows * PH, WHITE);
    legend(&mut pic, run_dirs);
    for (k, d) in run_dirs.iter().enumerate() {
        let [_, episodes, _] = logs(d)?;
        let pts = pairs(&episodes, "updates", "return");
        if pts.is_empty() && !episodes.is_empty() {
            return Err(Error::Invalid(format!(
                "plot --learning: {}'s episodes.jsonl has no `updates` (a run from before they were logged)",
                d.display()
            )));
        }
        let task = run_task(d);
        let title = match task {
            Some(t) => format!("{}: training-episode return", t.name()),
            None => "training-episode return".to_string(),
        };
        let c = curve(pts, false);
        let single: Vec<Curve> = (0..k)
            .map(|_| Curve {
                raw: Vec::new(),
                smooth: Vec::new(),
            })
            .chain([c])
            .collect();
        let (ox, oy) = ((k % cols) * PW, LEGEND + (k / cols) * PH);
        panel(
            &mut pic,
            ox,
            oy,
            &title,
            "updates",
            false,
            &single,
            &task_references(task),
        );
    }
    pic.save_png(out)
}

#[cfg(test)]
mod tests {
    use super::{tick_label, ticks};

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(ticks(0.0, 97.0, 5).0, vec![0.0, 20.0, 40.0, 60.0, 80.0]);
        assert_eq!(ticks(0.13, 0.87, 5).0, vec![0.2, 0.4, 0.6, 0.8]);
        assert_eq!(ticks(-1.2, 1.2, 5).0, vec![-1.0, -0.5, 0.0, 0.5, 1.0]);
        let (t, s) = ticks(1_000.0, 11_000.0, 5);
        assert_eq!((t[0], s), (2_000.0, 2_000.0));
        assert_eq!(tick_label(20_000.0, 5_000.0), "20K");
        assert_eq!(tick_label(1_500_000.0, 500_000.0), "1.5M");
        assert_eq!(tick_label(0.25, 0.05), "0.25");
        assert_eq!(tick_label(3.0, 1.0), "3");
        assert_eq!(tick_label(-0.0, 0.5), "0");
        assert_eq!(tick_label(2.5, 0.5), "2.5");
    }
}
