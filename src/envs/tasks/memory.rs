//! `memory`: bsuite's MemoryChain from pixels. The first frame shows a cue (one of two
//! symbols), then `BLANKS` blank frames, then a query frame; there are two actions. At the
//! query the episode ends in a terminal state with reward +1 if the action names the cue
//! and −1 otherwise; every other step gives 0, whatever the action. The query comes
//! `BLANKS + 1` = 8 steps after the cue, so the cue must be remembered across 8 steps —
//! inside the temporal transformer's context (the `learn` preset's is 16) when acting and
//! when training. Optimal +1, random 0.
//!
//! What it tests: the transformer's memory, in acting (the KV cache) and in training and
//! imagination (the cache each imagination start gets).

use super::canvas::{self, Canvas};
use super::{Draws, Game, Outcome};

pub const ACTIONS: usize = 2;
/// Blank frames between the cue and the query.
pub const BLANKS: usize = 7;

pub const QUERY: canvas::Rgb = [250, 250, 250];

pub struct Memory {
    pub cue: usize,
    /// Frames shown so far: 0 the cue, 1..=BLANKS blank, BLANKS + 1 the query.
    pub t: usize,
}

impl Game for Memory {
    const ACTIONS: usize = ACTIONS;

    fn start(draws: &mut Draws) -> Memory {
        Memory {
            cue: draws.below(2),
            t: 0,
        }
    }

    fn step(&mut self, action: usize, _: &mut Draws) -> Outcome {
        if self.t == BLANKS + 1 {
            return Outcome {
                reward: if action == self.cue { 1.0 } else { -1.0 },
                done: true,
                terminal: true,
            };
        }
        self.t += 1;
        Outcome {
            reward: 0.0,
            done: false,
            terminal: false,
        }
    }

    fn draw(&self, c: &mut Canvas) {
        c.clear(canvas::BACKGROUND);
        if self.t == 0 {
            canvas::symbol(c, self.cue);
        } else if self.t == BLANKS + 1 {
            c.frame(4, 4, 60, 60, 6, QUERY);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::{Task, test_util};
    use super::*;
    use test_util::play;

    /// The cue a frame shows.
    fn cue_of(obs: &[u8]) -> usize {
        test_util::symbol_shown(obs).expect("a cue colour at the centre")
    }

    #[test]
    fn remembering_the_cue_earns_one_and_guessing_the_other_minus_one() {
        let mut cue = 0;
        let rets = play(Task::Memory, 4, 100, |o, t| {
            if t == 0 {
                cue = cue_of(o);
                assert!(cue < 2);
            }
            cue
        });
        assert!(rets.iter().all(|&r| r == 1.0));
        let mut cue = 0;
        let rets = play(Task::Memory, 4, 100, |o, t| {
            if t == 0 {
                cue = cue_of(o);
            }
            1 - cue
        });
        assert!(rets.iter().all(|&r| r == -1.0));
    }

    #[test]
    fn the_query_comes_eight_steps_after_the_cue_and_blank_frames_tell_nothing() {
        let mut env = Task::Memory.make(9);
        let first = env.reset(Some(9)).to_vec();
        let mut blank = None;
        for k in 1..=BLANKS + 1 {
            let s = env.step(k % 2);
            assert!(!s.done && s.reward == 0.0);
            let o = s.obs.to_vec();
            if k <= BLANKS {
                let b = blank.get_or_insert_with(|| o.clone());
                assert_eq!(*b, o, "blank frame {k}");
                assert_ne!(o, first);
            } else {
                let i = (5 * canvas::SIZE + 5) * 3;
                assert_eq!(o[i..i + 3], QUERY);
            }
        }
        let s = env.step(0);
        assert!(s.done && s.info.discount == 0.0 && s.reward.abs() == 1.0);
    }
}
