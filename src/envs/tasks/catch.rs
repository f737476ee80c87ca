//! `catch`: bsuite's Catch on a `ROWS` × `COLUMNS` board. A ball starts in a random column
//! of the top row and falls one row a step; the paddle starts in the middle of the bottom
//! row and moves left, stays or moves right (actions 0, 1, 2). When the ball reaches the
//! bottom row (after `ROWS − 1` steps) the episode ends in a terminal state with reward +1
//! if the paddle is under it, −1 otherwise; every other step gives 0. Optimal +1, random
//! 2·P(catch) − 1 = −0.6.
//!
//! What it tests: a delayed reward, the continuation head, and credit assignment over the
//! 9 steps of an episode (the imagination horizon or the critic must carry it).

use super::canvas::{self, Canvas};
use super::{Draws, Game, Outcome};

pub const ROWS: usize = 10;
pub const COLUMNS: usize = 5;
pub const ACTIONS: usize = 3;

/// Pixels of one board cell (12 wide, 6 tall: the 5 × 10 board fills 60 × 60 of the frame).
const CELL_W: usize = 12;
const CELL_H: usize = 6;
const ORIGIN: usize = 2;

pub const BALL: canvas::Rgb = [250, 250, 250];
pub const PADDLE: canvas::Rgb = [60, 200, 230];

pub struct Catch {
    pub ball: (usize, usize),
    pub paddle: usize,
}

impl Game for Catch {
    const ACTIONS: usize = ACTIONS;

    fn start(draws: &mut Draws) -> Catch {
        Catch {
            ball: (draws.below(COLUMNS), 0),
            paddle: COLUMNS / 2,
        }
    }

    fn step(&mut self, action: usize, _: &mut Draws) -> Outcome {
        self.paddle = (self.paddle + action).saturating_sub(1).min(COLUMNS - 1);
        self.ball.1 += 1;
        let done = self.ball.1 >= ROWS - 1;
        let reward = match (done, self.ball.0 == self.paddle) {
            (false, _) => 0.0,
            (true, true) => 1.0,
            (true, false) => -1.0,
        };
        Outcome {
            reward,
            done,
            terminal: done,
        }
    }

    fn draw(&self, c: &mut Canvas) {
        c.clear(canvas::BACKGROUND);
        let cell = |col: usize, row: usize| (ORIGIN + col * CELL_W, ORIGIN + row * CELL_H);
        let (bx, by) = cell(self.ball.0, self.ball.1);
        c.rect(bx + 1, by, bx + CELL_W - 1, by + CELL_H, BALL);
        let (px, py) = cell(self.paddle, ROWS - 1);
        c.rect(px, py + 1, px + CELL_W, py + CELL_H, PADDLE);
    }
}

/// P(the ball is caught) under a uniform random policy, exactly: the paddle's distribution
/// after `ROWS − 1` uniform moves (clamped at the walls), against the ball's uniform column.
pub fn random_catch_probability() -> f64 {
    let mut p = [0.0f64; COLUMNS];
    p[COLUMNS / 2] = 1.0;
    for _ in 0..ROWS - 1 {
        let mut q = [0.0; COLUMNS];
        for (x, &px) in p.iter().enumerate() {
            for a in 0..ACTIONS {
                q[(x + a).saturating_sub(1).min(COLUMNS - 1)] += px / ACTIONS as f64;
            }
        }
        p = q;
    }
    p.iter().map(|px| px / COLUMNS as f64).sum()
}

#[cfg(test)]
mod tests {
    use super::super::{Task, test_util::play};
    use super::*;

    /// (ball column, paddle column) read back from the frame.
    fn read(obs: &[u8]) -> (usize, usize) {
        let at = |x: usize, y: usize| {
            let i = (y * canvas::SIZE + x) * 3;
            [obs[i], obs[i + 1], obs[i + 2]]
        };
        let mut ball = None;
        for row in 0..ROWS {
            for col in 0..COLUMNS {
                let (x, y) = (
                    ORIGIN + col * CELL_W + CELL_W / 2,
                    ORIGIN + row * CELL_H + 2,
                );
                if at(x, y) == BALL {
                    ball = Some(col);
                }
            }
        }
        let y = ORIGIN + (ROWS - 1) * CELL_H + 4;
        let paddle = (0..COLUMNS)
            .find(|&c| at(ORIGIN + c * CELL_W + 1, y) == PADDLE)
            .expect("a paddle");
        (ball.expect("a ball"), paddle)
    }

    #[test]
    fn random_policy_catches_one_ball_in_five() {
        // Whatever the paddle's distribution, a uniform ball column meets it with 1/5.
        assert!((random_catch_probability() - 0.2).abs() < 1e-12);
        assert!((Task::Catch.random_return() + 0.6).abs() < 1e-12);
    }

    #[test]
    fn following_the_ball_always_catches_it_and_fleeing_never() {
        let toward = |o: &[u8], _| {
            let (b, p) = read(o);
            (1 + b.cmp(&p) as i64) as usize
        };
        let rets = play(Task::Catch, 11, 200, |o, t| toward(o, t));
        assert!(rets.iter().all(|&r| r == 1.0), "{rets:?}");
        let away = |o: &[u8], _| {
            let (b, _) = read(o);
            if b < 2 { 2 } else { 0 }
        };
        let rets = play(Task::Catch, 11, 200, away);
        assert!(rets.iter().all(|&r| r == -1.0), "{rets:?}");
    }

    #[test]
    fn an_episode_is_nine_steps_ending_in_a_terminal_state() {
        let mut env = Task::Catch.make(2);
        env.reset(Some(2));
        for k in 1..ROWS {
            let s = env.step(1);
            assert_eq!(s.done, k == ROWS - 1, "step {k}");
            assert_eq!(s.info.discount, if k == ROWS - 1 { 0.0 } else { 1.0 });
            if k < ROWS - 1 {
                assert_eq!(s.reward, 0.0);
            }
        }
    }
}
