//! `identity`: Stable-Baselines3's IdentityEnv from pixels. Every frame shows one of
//! `SYMBOLS` symbols (a colour and a shape each); the right action is that symbol's index:
//! reward 1 for it, 0 otherwise. The symbol is drawn anew every step; an episode lasts
//! `LENGTH` steps and ends by that time limit (nothing on screen tells the time, so it is
//! not a terminal state). Optimal return `LENGTH`, random `LENGTH / SYMBOLS`.
//!
//! What it tests: encoder → latent → actor, and the reward head on (z, h) — the reward of
//! a step depends on the frame shown and the action taken, nothing else.

use super::canvas::{self, Canvas};
use super::{Draws, Game, Outcome};

pub const SYMBOLS: usize = 4;
pub const LENGTH: usize = 16;

pub struct Identity {
    pub symbol: usize,
    t: usize,
}

impl Game for Identity {
    const ACTIONS: usize = SYMBOLS;

    fn start(draws: &mut Draws) -> Identity {
        Identity {
            symbol: draws.below(SYMBOLS),
            t: 0,
        }
    }

    fn step(&mut self, action: usize, draws: &mut Draws) -> Outcome {
        let reward = if action == self.symbol { 1.0 } else { 0.0 };
        self.t += 1;
        self.symbol = draws.below(SYMBOLS);
        Outcome {
            reward,
            done: self.t >= LENGTH,
            terminal: false,
        }
    }

    fn draw(&self, c: &mut Canvas) {
        canvas::symbol(c, self.symbol);
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Task, test_util};
    use super::*;
    use test_util::play;

    fn symbol_of(obs: &[u8]) -> usize {
        test_util::symbol_shown(obs).expect("a symbol colour at the centre")
    }

    #[test]
    fn the_right_action_earns_length_and_a_wrong_one_nothing() {
        let best = play(Task::Identity, 3, 50, |o, _| symbol_of(o));
        assert!(best.iter().all(|&r| r == LENGTH as f64));
        let worst = play(Task::Identity, 3, 50, |o, _| (symbol_of(o) + 1) % SYMBOLS);
        assert!(worst.iter().all(|&r| r == 0.0));
    }

    #[test]
    fn symbols_look_different_and_all_appear() {
        let mut frames: Vec<Vec<u8>> = Vec::new();
        let mut c = Canvas::new();
        for s in 0..SYMBOLS {
            Identity { symbol: s, t: 0 }.draw(&mut c);
            frames.push(c.pixels().to_vec());
        }
        for a in 0..SYMBOLS {
            for b in a + 1..SYMBOLS {
                let differ = frames[a]
                    .chunks_exact(3)
                    .zip(frames[b].chunks_exact(3))
                    .filter(|(p, q)| p != q)
                    .count();
                assert!(
                    differ > 500,
                    "symbols {a} and {b} differ in {differ} pixels"
                );
            }
        }
        let mut seen = [0usize; SYMBOLS];
        play(Task::Identity, 8, 100, |o, _| {
            seen[symbol_of(o)] += 1;
            0
        });
        // 1 600 draws of 4 symbols: each near 400.
        assert!(seen.iter().all(|&n| (320..480).contains(&n)), "{seen:?}");
    }
}
