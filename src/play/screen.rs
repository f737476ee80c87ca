//! The picture `play` shows: the 64×64 frame scaled ×7 by nearest neighbour, and beside it
//! a panel — episode, step, reward and return, step time; Crafter's inventory and
//! achievements; the agent's action probabilities as bars and its value; in a dream the
//! predicted reward and continuation; the keys.

use super::{Mode, Session};
use crate::trainer::picture::{Anchor, Picture, Rgb, TextSize};

/// Scale of the frame and where it sits.
pub const SCALE: usize = 7;
pub const FRAME_X: usize = 8;
pub const FRAME_Y: usize = 8;
const SIDE: usize = 64;
const PANEL_X: i64 = (FRAME_X + SIDE * SCALE + 12) as i64;
/// The window's size in pixels (tall enough for Crafter's agent panel with every
/// achievement unlocked).
pub const WIDTH: usize = FRAME_X + SIDE * SCALE + 12 + 300;
pub const HEIGHT: usize = 540;

/// The window's background, which the panel's text is drawn on.
pub const BACK: Rgb = [22, 22, 26];
const INK: Rgb = [225, 225, 225];
const DIM: Rgb = [140, 140, 150];
const GREEN: Rgb = [70, 200, 100];
const RED: Rgb = [230, 80, 80];
const BAR: Rgb = [80, 140, 230];
const BAR_TOP: Rgb = [240, 190, 60];

/// No text is drawn right of this: the window's edge less a margin (a tests/play.rs check
/// reads the strip beyond it off the screen).
pub const PANEL_RIGHT: i64 = WIDTH as i64 - 6;
/// The second of the panel's two columns starts this far right of the first; an item
/// wider than a column less a gap takes a whole line.
const COLUMN: i64 = 150;
const COLUMN_GAP: i64 = 6;

/// `s` broken at spaces into lines at most `width` pixels wide at `size` (a word wider
/// than that alone is cut where it must be).
fn wrap(s: &str, width: i64, size: TextSize) -> Vec<String> {
    let fits = |t: &str| Picture::text_width(t, size) <= width;
    let mut lines: Vec<String> = Vec::new();
    let mut cur = String::new();
    for word in s.split(' ') {
        let joined = if cur.is_empty() {
            word.to_string()
        } else {
            format!("{cur} {word}")
        };
        if fits(&joined) {
            cur = joined;
            continue;
        }
        if !cur.is_empty() {
            lines.push(std::mem::take(&mut cur));
        }
        // The word alone: cut it into pieces that fit.
        for ch in word.chars() {
            let mut next = cur.clone();
            next.push(ch);
            if !fits(&next) && !cur.is_empty() {
                lines.push(std::mem::take(&mut cur));
                next = ch.to_string();
            }
            cur = next;
        }
    }
    if !cur.is_empty() || lines.is_empty() {
        lines.push(cur);
    }
    lines
}

/// What the window adds to the session's state: its title line and whether it is paused.
pub struct Overlay<'a> {
    pub title: &'a str,
    pub paused: bool,
    /// A line about the step rate ("5 steps/s", "one step per key").
    pub pace: &'a str,
}

/// Where the panel's next line goes; its methods lay text out to fit the panel.
struct Cursor<'a> {
    pic: &'a mut Picture,
    y: i64,
}

impl Cursor<'_> {
    /// `s` at the panel's left edge, on as many lines as it needs to fit.
    fn wrapped(&mut self, s: &str, c: Rgb, size: TextSize, step: i64) {
        for l in wrap(s, PANEL_RIGHT - PANEL_X, size) {
            self.pic.text(PANEL_X, self.y, &l, c, Anchor::Left, size);
            self.y += step;
        }
    }
    fn line(&mut self, s: &str, c: Rgb) {
        self.wrapped(s, c, TextSize::Small, 11);
    }
    fn title(&mut self, s: &str) {
        self.y += 3;
        self.wrapped(s, DIM, TextSize::Small, 11);
    }
    /// Items in two columns, in order; one too wide for a column gets a line of its own.
    fn columns(&mut self, items: &[String], c: Rgb) {
        let fits = |s: &str| Picture::text_width(s, TextSize::Small) <= COLUMN - COLUMN_GAP;
        let mut i = 0;
        while i < items.len() {
            let a = &items[i];
            if !fits(a) {
                self.wrapped(a, c, TextSize::Small, 10);
                i += 1;
                continue;
            }
            self.pic
                .text(PANEL_X, self.y, a, c, Anchor::Left, TextSize::Small);
            if let Some(b) = items.get(i + 1).filter(|b| fits(b)) {
                self.pic.text(
                    PANEL_X + COLUMN,
                    self.y,
                    b,
                    c,
                    Anchor::Left,
                    TextSize::Small,
                );
                i += 1;
            }
            i += 1;
            self.y += 10;
        }
    }
}

/// Rewards are shown to two decimals: a smaller one (a dream's predicted −0.0001) is shown,
/// and marked, as none rather than as "−0.00" in red.
fn shown(v: f64) -> f64 {
    if v.abs() < 0.005 { 0.0 } else { v }
}

fn signed(v: f64) -> String {
    let v = shown(v);
    if v == 0.0 {
        "0".into()
    } else {
        format!("{v:+.2}")
    }
}

/// The window's picture for the session's current state.
pub fn draw(s: &Session, o: &Overlay) -> Picture {
    let sh = s.shown();
    let mut pic = Picture::new(WIDTH, HEIGHT, BACK);
    if sh.frame.len() == SIDE * SIDE * 3 {
        pic.blit_scaled(FRAME_X, FRAME_Y, SIDE, SIDE, &sh.frame, SCALE);
    }
    // A reward is marked by a border round the frame for the step it came on.
    let mark = if shown(sh.reward) > 0.0 {
        Some(GREEN)
    } else if shown(sh.reward) < 0.0 {
        Some(RED)
    } else {
        None
    };
    if let Some(c) = mark {
        let (x, y, side) = (
            FRAME_X as i64 - 4,
            FRAME_Y as i64 - 4,
            (SIDE * SCALE + 8) as u32,
        );
        pic.rect(x, y, side, 3, c);
        pic.rect(x, y + side as i64 - 3, side, 3, c);
        pic.rect(x, y, 3, side, c);
        pic.rect(x + side as i64 - 3, y, 3, side, c);
    }
    let mut c = Cursor {
        pic: &mut pic,
        y: FRAME_Y as i64,
    };
    c.wrapped(o.title, INK, TextSize::Large, 14);
    c.y += 2;
    c.line(
        &format!(
            "episode {}   step {}   return {:.2}",
            sh.episode,
            sh.step,
            shown(sh.ret)
        ),
        INK,
    );
    let rc = mark.unwrap_or(INK);
    let reward = match (s.mode, sh.predicted) {
        (Mode::Dream, Some((r, cont))) => {
            format!("predicted reward {}   continue {cont:.2}", signed(r as f64))
        }
        _ => format!("reward {}", signed(sh.reward)),
    };
    c.line(&reward, rc);
    if sh.done {
        c.line("episode over: a new one has started", RED);
    }
    c.line(
        &format!("last action {}", sh.last_action.as_deref().unwrap_or("–")),
        INK,
    );
    let state = if o.paused { "   PAUSED" } else { "" };
    c.line(
        &format!("step {:.1} ms   {}{state}", sh.step_ms, o.pace),
        DIM,
    );
    if let (Some(p), Mode::Agent { greedy }) = (&sh.policy, s.mode) {
        c.title(&format!(
            "policy ({}), value {}",
            if greedy {
                "its mode is taken"
            } else {
                "sampled"
            },
            sh.value.map_or("–".into(), |v| format!("{v:.2}"))
        ));
        let best = p
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i);
        for (a, &pr) in p.iter().enumerate() {
            let name: String = s.action_name(a).chars().take(18).collect();
            c.pic
                .text(PANEL_X, c.y, &name, INK, Anchor::Left, TextSize::Small);
            let w = (pr.clamp(0.0, 1.0) * 120.0).round() as u32;
            let col = if a == best { BAR_TOP } else { BAR };
            c.pic.rect(PANEL_X + 114, c.y + 1, w.max(1), 8, col);
            c.pic.text(
                PANEL_X + 240,
                c.y,
                &format!("{:.0}%", 100.0 * pr),
                DIM,
                Anchor::Left,
                TextSize::Small,
            );
            c.y += 10;
        }
    }
    if s.is_crafter()
        && let Some(info) = &sh.info
    {
        let (inv, ach) = Session::crafter_lines(info);
        c.title("inventory");
        c.columns(&inv, INK);
        c.title(&format!("achievements {}/22", ach.len()));
        let ach: Vec<String> = ach.iter().map(|a| a.to_string()).collect();
        c.columns(&ach, GREEN);
    }
    c.title("keys");
    let mut help: Vec<String> = match s.mode {
        Mode::Agent { .. } => vec![],
        _ => s
            .bindings
            .iter()
            .map(|b| format!("{:<5} {}", b.key, b.label))
            .collect(),
    };
    match s.mode {
        Mode::Agent { .. } => {
            help.push("space pause".into());
            help.push(".     one step".into());
        }
        Mode::Dream => help.push("enter back to a real frame".into()),
        Mode::Human => {}
    }
    help.push("esc   quit".into());
    c.columns(&help, DIM);
    pic
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrapped_lines_fit_keep_every_word_and_cut_only_a_word_too_long_alone() {
        let w = COLUMN - COLUMN_GAP;
        let s = "enter back to a real frame";
        let lines = wrap(s, w, TextSize::Small);
        assert_eq!(lines, ["enter back to a real", "frame"]);
        assert_eq!(wrap("esc   quit", w, TextSize::Small), ["esc   quit"]);
        let long = "x".repeat(60);
        let lines = wrap(&format!("a {long} b"), w, TextSize::Small);
        assert_eq!(lines.concat().replace(' ', ""), format!("a{long}b"));
        for l in &lines {
            assert!(Picture::text_width(l, TextSize::Small) <= w, "{l}");
        }
        assert_eq!(lines.len(), 4, "{lines:?}");
        assert_eq!(wrap("", w, TextSize::Small), [""]);
        assert_eq!(Picture::text_width("abc", TextSize::Small), 18);
        assert_eq!(Picture::text_width("abc", TextSize::Large), 21);
    }
}
