//! `emerald-wgpu plot`: the curves of a run as one PNG of four panels: episode return
//! (each episode, and the mean of the last 20) and evaluation score against environment
//! frames, the world-model loss (log10) and the collected frames per second against updates
//! and frames. Axis ends are printed in a built-in 3×5 pixel font.

use crate::error::{Error, Result};
use std::path::Path;

const W: usize = 400;
const H: usize = 250;
const MARGIN: usize = 30;

/// 3×5 glyphs, rows top to bottom, 3 bits each (MSB left).
fn glyph(c: char) -> [u8; 5] {
    match c.to_ascii_uppercase() {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '-' => [0, 0, 7, 0, 0],
        '%' => [5, 1, 2, 4, 5],
        '/' => [1, 1, 2, 4, 4],
        'A' => [2, 5, 7, 5, 5],
        'C' => [7, 4, 4, 4, 7],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 7, 4, 7],
        'F' => [7, 4, 7, 4, 4],
        'G' => [7, 4, 5, 5, 7],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [7, 5, 5, 5, 7],
        'P' => [7, 5, 7, 4, 4],
        'R' => [6, 5, 6, 5, 5],
        'S' => [7, 4, 7, 1, 7],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        _ => [0; 5],
    }
}

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = (y as usize * self.w + x as usize) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }
    fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: [u8; 3]) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            self.set(x, y, c);
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }
    /// Text at (x, y), glyphs scaled ×2.
    fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3]) {
        for (k, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            for (r, bits) in g.iter().enumerate() {
                for col in 0..3 {
                    if bits >> (2 - col) & 1 == 1 {
                        for (ox, oy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                            self.set(x + (k as i64) * 8 + col * 2 + ox, y + r as i64 * 2 + oy, c);
                        }
                    }
                }
            }
        }
    }
}

fn short(v: f64) -> String {
    let a = v.abs();
    if a >= 1e6 {
        format!("{:.1}M", v / 1e6)
    } else if a >= 1e3 {
        format!("{:.1}K", v / 1e3)
    } else if a >= 10.0 || a == 0.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.2}")
    }
}

/// A curve: its (x, y) points, its colour, and whether its points are joined.
type Series<'a> = (&'a [(f64, f64)], [u8; 3], bool);

/// One panel at (ox, oy).
fn panel(cv: &mut Canvas, ox: usize, oy: usize, title: &str, series: &[Series<'_>]) {
    let (x0, y0) = ((ox + MARGIN) as i64, (oy + H - MARGIN) as i64);
    let (x1, y1) = ((ox + W - 10) as i64, (oy + 20) as i64);
    let grey = [150, 150, 150];
    cv.line((x0, y0), (x1, y0), grey);
    cv.line((x0, y0), (x0, y1), grey);
    cv.text(x0 + 4, (oy + 4) as i64, title, [230, 230, 230]);
    let pts: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|(s, _, _)| s.iter().copied())
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect();
    if pts.is_empty() {
        cv.text(x0 + 40, (oy + H / 2) as i64, "NO DATA", grey);
        return;
    }
    let (mut xmin, mut xmax, mut ymin, mut ymax) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in &pts {
        (xmin, xmax, ymin, ymax) = (xmin.min(x), xmax.max(x), ymin.min(y), ymax.max(y));
    }
    if xmax <= xmin {
        xmax = xmin + 1.0;
    }
    if ymax <= ymin {
        ymax = ymin + 1.0;
    }
    cv.text(ox as i64 + 2, y1, &short(ymax), grey);
    cv.text(ox as i64 + 2, y0 - 10, &short(ymin), grey);
    cv.text(x1 - 50, y0 + 6, &short(xmax), grey);
    let map = |(x, y): (f64, f64)| {
        (
            x0 + ((x - xmin) / (xmax - xmin) * (x1 - x0) as f64) as i64,
            y0 - ((y - ymin) / (ymax - ymin) * (y0 - y1) as f64) as i64,
        )
    };
    for (s, c, join) in series {
        let mut last = None;
        for &p in s.iter().filter(|p| p.0.is_finite() && p.1.is_finite()) {
            let q = map(p);
            match (join, last) {
                (true, Some(l)) => cv.line(l, q, *c),
                _ => cv.set(q.0, q.1, *c),
            }
            last = Some(q);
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

/// Draws the curves of `run_dir` into `out`.
pub fn plot(run_dir: &Path, out: &Path) -> Result<()> {
    let metrics = read_jsonl(&run_dir.join("metrics.jsonl"));
    let episodes = read_jsonl(&run_dir.join("episodes.jsonl"));
    let evals = read_jsonl(&run_dir.join("evals.jsonl"));
    if metrics.is_empty() && episodes.is_empty() {
        return Err(Error::Invalid(format!(
            "plot: {} has no metrics.jsonl or episodes.jsonl yet (is it a run directory?)",
            run_dir.display()
        )));
    }
    let rets = pairs(&episodes, "env_frames", "return");
    let avg: Vec<(f64, f64)> = (0..rets.len())
        .map(|i| {
            let w = &rets[i.saturating_sub(19)..=i];
            (
                rets[i].0,
                w.iter().map(|p| p.1).sum::<f64>() / w.len() as f64,
            )
        })
        .collect();
    let loss: Vec<(f64, f64)> = pairs(&metrics, "updates", "loss_wm")
        .into_iter()
        .filter(|p| p.1 > 0.0)
        .map(|(x, y)| (x, y.log10()))
        .collect();
    let mut cv = Canvas {
        w: 2 * W,
        h: 2 * H,
        px: vec![24; 2 * W * 2 * H * 3],
    };
    panel(
        &mut cv,
        0,
        0,
        "RETURN / FRAMES",
        &[(&rets, [90, 90, 160], false), (&avg, [120, 200, 255], true)],
    );
    panel(
        &mut cv,
        W,
        0,
        "EVAL SCORE % / FRAMES",
        &[(&pairs(&evals, "env_frames", "score"), [120, 230, 120], true)],
    );
    panel(
        &mut cv,
        0,
        H,
        "WM LOSS LOG10 / UPDATES",
        &[(&loss, [255, 170, 80], true)],
    );
    panel(
        &mut cv,
        W,
        H,
        "FPS / FRAMES",
        &[(&pairs(&metrics, "env_frames", "fps"), [230, 120, 230], true)],
    );
    let file = std::fs::File::create(out)
        .map_err(|e| Error::Invalid(format!("--out {}: {e}", out.display())))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), cv.w as u32, cv.h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()
        .and_then(|mut w| w.write_image_data(&cv.px))
        .map_err(|e| Error::Invalid(format!("writing {}: {e}", out.display())))
}
