//! `emerald-wgpu plot`: a run's curves, or several runs' overlaid, as one PNG of six panels:
//! training-episode return and eval return against environment frames; world-model loss,
//! reward loss, actor entropy and imagined λ-return against updates. Each panel has tick
//! values on both axes, the raw points (pale) and a smoothed line (a trailing mean of 20
//! points), one colour per run and a legend.

use super::picture::{Anchor, Picture, Rgb, TextSize};
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// A panel's size in pixels, and the layout: 3 × 2 panels under a legend strip.
const PW: usize = 420;
const PH: usize = 280;
const COLS: usize = 3;
const LEGEND: usize = 26;
/// The picture's size: (1260, 586).
pub const SIZE: (usize, usize) = (COLS * PW, LEGEND + 2 * PH);

/// Points averaged by the smoothed line.
const SMOOTH: usize = 20;

const WHITE: Rgb = [255, 255, 255];
const INK: Rgb = [40, 40, 40];
const GRID: Rgb = [228, 228, 228];
const AXIS: Rgb = [150, 150, 150];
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

/// A panel at (ox, oy): title, axes with ticks, one curve per run (log: y is log₁₀ of the
/// value, labelled with the value).
fn panel(
    pic: &mut Picture,
    ox: usize,
    oy: usize,
    title: &str,
    xlabel: &str,
    log: bool,
    curves: &[Curve],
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

/// Draws the curves of `run_dirs` (one colour each) into `out`.
pub fn plot(run_dirs: &[PathBuf], out: &Path) -> Result<()> {
    if run_dirs.is_empty() {
        return Err(Error::Invalid("plot: give at least one --run-dir".into()));
    }
    // Per panel, one curve per run.
    let mut panels: Vec<Vec<Curve>> = (0..6).map(|_| Vec::new()).collect();
    for d in run_dirs {
        let metrics = read_jsonl(&d.join("metrics.jsonl"));
        let episodes = read_jsonl(&d.join("episodes.jsonl"));
        let evals = read_jsonl(&d.join("evals.jsonl"));
        if metrics.is_empty() && episodes.is_empty() {
            return Err(Error::Invalid(format!(
                "plot: {} has no metrics.jsonl or episodes.jsonl yet (is it a run directory?)",
                d.display()
            )));
        }
        panels[0].push(curve(pairs(&episodes, "env_frames", "return"), false));
        panels[1].push(curve(pairs(&evals, "env_frames", "return_mean"), false));
        panels[2].push(curve(pairs(&metrics, "updates", "loss_wm"), true));
        panels[3].push(curve(pairs(&metrics, "updates", "loss_rew"), true));
        panels[4].push(curve(pairs(&metrics, "updates", "entropy"), false));
        panels[5].push(curve(pairs(&metrics, "updates", "imagined_return"), false));
    }
    let (w, h) = SIZE;
    let mut pic = Picture::new(w, h, WHITE);
    // The legend: a swatch and the directory of each run.
    let mut x = 12i64;
    for (i, d) in run_dirs.iter().enumerate() {
        let col = PALETTE[i % PALETTE.len()];
        pic.rect(x, 9, 18, 8, col);
        let name = d.display().to_string();
        pic.text(x + 24, 8, &name, INK, Anchor::Left, TextSize::Small);
        x += 24 + 6 * name.chars().count() as i64 + 24;
    }
    pic.text(
        w as i64 - 12,
        8,
        &format!("points: raw; lines: mean of the last {SMOOTH}"),
        AXIS,
        Anchor::Right,
        TextSize::Small,
    );
    let titles: [(&str, &str, bool); 6] = [
        ("training-episode return", "environment frames", false),
        (
            "eval return (mean of its episodes)",
            "environment frames",
            false,
        ),
        ("world-model loss (log scale)", "updates", true),
        ("reward loss (log scale)", "updates", true),
        ("actor entropy (nats)", "updates", false),
        ("imagined lambda-return", "updates", false),
    ];
    for (k, ((title, xlabel, log), curves)) in titles.iter().zip(&panels).enumerate() {
        let (ox, oy) = ((k % COLS) * PW, LEGEND + (k / COLS) * PH);
        panel(&mut pic, ox, oy, title, xlabel, *log, curves);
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
