//! Native Crafter 1.8.3, bit-exact against the Python package with its despawn victim
//! chosen in object-insertion order (spec crafter.md §2.4): same worlds, same RNG draws,
//! same pixels.

pub mod assets;
pub mod data;
pub mod game;
pub mod noise;
pub mod render;
pub mod rng;
pub mod world;

use super::{Env, StepInfo, Transition};
use assets::Textures;
use std::sync::Arc;
use world::World;

/// `Env(seed=…, length=…, reward=…)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CrafterConfig {
    pub seed: u64,
    /// Episode step limit (the package's default 10 000); `None`: no limit (EMERALD trains
    /// without it and evaluates with it).
    pub length: Option<u64>,
    /// With `false` the returned reward is 0 (`info.reward` keeps the real one).
    pub reward: bool,
}

impl Default for CrafterConfig {
    fn default() -> Self {
        CrafterConfig {
            seed: 0,
            length: Some(10_000),
            reward: true,
        }
    }
}

pub struct Crafter {
    cfg: CrafterConfig,
    textures: Arc<Textures>,
    world: World,
    episode: u64,
    step: u64,
    last_health: i32,
    unlocked: [bool; data::NUM_ACHIEVEMENTS],
    obs: Vec<u8>,
    balancing: bool,
}

/// `1 − |cos(π·((step/300) mod 1 + 0.3))|³`, in the package's order of operations.
pub fn daylight(step: u64) -> f64 {
    let progress = (step as f64 / 300.0) % 1.0 + 0.3;
    1.0 - (std::f64::consts::PI * progress).cos().abs().powf(3.0)
}

impl Crafter {
    pub fn new(cfg: CrafterConfig, textures: Arc<Textures>) -> Crafter {
        Crafter {
            cfg,
            textures,
            world: World::new(0),
            episode: 0,
            step: 0,
            last_health: 0,
            unlocked: [false; data::NUM_ACHIEVEMENTS],
            obs: vec![0; render::SIZE * render::SIZE * 3],
            balancing: true,
        }
    }

    /// Turns chunk balancing (spawning and despawning) off or on, for scenario tests.
    pub fn set_balancing(&mut self, on: bool) {
        self.balancing = on;
    }

    /// Removes every object but the player (scenario tests).
    pub fn clear_creatures(&mut self) {
        for id in self.world.live_ids() {
            if id != game::PLAYER_ID {
                self.world.remove(id);
                self.world.purge(id);
            }
        }
    }

    /// The player object (its `health`) and state (inventory, achievements, timers).
    pub fn player_mut(&mut self) -> (&mut i32, &mut world::PlayerState) {
        let o = self.world.obj_mut(game::PLAYER_ID);
        match &mut o.kind {
            world::Kind::Player(p) => (&mut o.health, p),
            _ => unreachable!("object 1 is the player"),
        }
    }

    pub fn world(&self) -> &World {
        &self.world
    }
    /// For scenario tests: edit the world between steps.
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }
    pub fn episode(&self) -> u64 {
        self.episode
    }
    pub fn steps(&self) -> u64 {
        self.step
    }

    fn render(&mut self) {
        render::render(&mut self.world, &self.textures, &mut self.obs);
    }

    fn info(&self, reward: f64, dead: bool) -> StepInfo {
        let (p, ps) = game::player_ref(&self.world);
        let mut inventory = ps.inventory;
        inventory[data::item::HEALTH] = p.health;
        StepInfo {
            achievements: ps.achievements,
            inventory,
            player_pos: p.pos,
            discount: if dead { 0.0 } else { 1.0 },
            reward,
            lives: None,
            raw_score: None,
        }
    }
}

impl Env for Crafter {
    fn restore(&mut self, episode: u64, actions: &[usize]) -> bool {
        // Episodes are pure functions of (seed, episode number, actions): replay them.
        self.episode = episode.saturating_sub(1);
        self.reset(None);
        for &a in actions {
            self.step(a);
        }
        true
    }

    fn reset(&mut self, seed: Option<u64>) -> &[u8] {
        if let Some(s) = seed {
            self.cfg.seed = s;
            self.episode = 0;
        }
        self.episode += 1;
        self.step = 0;
        self.world = World::new(rng::episode_seed(self.cfg.seed, self.episode));
        self.world.daylight = daylight(0);
        self.world.add(game::new_player(game::CENTER));
        self.last_health = self.world.obj(game::PLAYER_ID).health;
        self.unlocked = [false; data::NUM_ACHIEVEMENTS];
        game::generate(&mut self.world);
        self.render();
        &self.obs
    }

    fn step(&mut self, action: usize) -> Transition<'_> {
        // Out-of-range actions are refused by `VecEnv::step`; here they act as noop.
        let action = if action < data::NUM_ACTIONS {
            action
        } else {
            0
        };
        self.step += 1;
        self.world.daylight = daylight(self.step);
        if let world::Kind::Player(p) = &mut self.world.obj_mut(game::PLAYER_ID).kind {
            p.action = action;
        }
        game::update_objects(&mut self.world);
        if self.balancing && self.step.is_multiple_of(10) {
            game::balance(&mut self.world);
        }
        self.render();
        let health = self.world.obj(game::PLAYER_ID).health;
        let mut reward = (health - self.last_health) as f64 / 10.0;
        self.last_health = health;
        let ach = game::player_ref(&self.world).1.achievements;
        let mut new = false;
        for (i, &count) in ach.iter().enumerate() {
            if count > 0 && !self.unlocked[i] {
                self.unlocked[i] = true;
                new = true;
            }
        }
        if new {
            reward += 1.0;
        }
        let dead = health <= 0;
        let over = self.cfg.length.is_some_and(|l| l > 0 && self.step >= l);
        let info = self.info(reward, dead);
        Transition {
            obs: &self.obs,
            reward: if self.cfg.reward { reward } else { 0.0 },
            done: dead || over,
            info,
        }
    }

    fn obs(&self) -> &[u8] {
        &self.obs
    }

    fn obs_shape(&self) -> [usize; 3] {
        [render::SIZE, render::SIZE, 3]
    }

    fn num_actions(&self) -> usize {
        data::NUM_ACTIONS
    }

    /// `info["semantic"]`, 64×64 [x][y].
    fn semantic(&self) -> Option<Vec<u8>> {
        let mut out = vec![0; 64 * 64];
        render::semantic(&self.world, &mut out);
        Some(out)
    }
}
