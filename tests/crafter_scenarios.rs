//! Scenario tests of spec crafter.md §1.4 (each passed against the package), the timer
//! intervals and hits-to-kill of §1.3. Each scenario removes all creatures, turns balancing
//! off, edits the tiles around the player at (32, 32) facing down and steps the env.

mod common;
use common::textures;
use emerald_wgpu::envs::Env;
use emerald_wgpu::envs::crafter::data::{ach, item, mat};
use emerald_wgpu::envs::crafter::world::{Kind, Obj};
use emerald_wgpu::envs::crafter::{Crafter, CrafterConfig};

const NOOP: usize = 0;
const LEFT: usize = 1;
const DOWN: usize = 4;
const DO: usize = 5;
const SLEEP: usize = 6;
const FRONT: (i32, i32) = (32, 33);

/// A fresh world with no creatures, no balancing, grass around the player.
fn arena() -> Option<Crafter> {
    let tex = textures()?;
    let mut env = Crafter::new(CrafterConfig::default(), tex);
    env.reset(Some(0));
    env.clear_creatures();
    env.set_balancing(false);
    for x in 28..=36 {
        for y in 28..=36 {
            env.world_mut().set_material((x, y), mat::GRASS);
        }
    }
    Some(env)
}

/// Puts `kind` in front of the player, walled in by stone so it cannot move away.
fn creature_in_front(env: &mut Crafter, kind: Kind, health: i32) {
    for p in [(31, 33), (33, 33), (32, 34)] {
        env.world_mut().set_material(p, mat::STONE);
    }
    env.world_mut().add(Obj {
        pos: FRONT,
        health,
        removed: false,
        kind,
    });
}

fn health(env: &mut Crafter) -> i32 {
    *env.player_mut().0
}

#[test]
fn plants_feed_only_when_ripe_and_stay() {
    let Some(mut env) = arena() else { return };
    let id = env.world_mut().add(Obj {
        pos: FRONT,
        health: 1,
        removed: false,
        kind: Kind::Plant { grown: 301 },
    });
    env.player_mut().1.inventory[item::FOOD] = 2;
    env.step(DO);
    assert_eq!(
        env.player_mut().1.inventory[item::FOOD],
        6,
        "eat ripe plant: +4"
    );
    let plant = env.world().obj(id);
    assert!(!plant.removed);
    assert_eq!(
        plant.kind,
        Kind::Plant { grown: 1 },
        "grown reset to 0, then grew in its own update"
    );
    env.step(DO);
    assert_eq!(
        env.player_mut().1.inventory[item::FOOD],
        6,
        "unripe plant: +0"
    );
}

#[test]
fn hits_to_kill_and_food_from_cows() {
    for (sword, hits) in [
        (None, 3),
        (Some(item::WOOD_SWORD), 2),
        (Some(item::STONE_SWORD), 1),
        (Some(item::IRON_SWORD), 1),
    ] {
        let Some(mut env) = arena() else { return };
        creature_in_front(&mut env, Kind::Cow, 3);
        if let Some(s) = sword {
            env.player_mut().1.inventory[s] = 1;
        }
        env.player_mut().1.inventory[item::FOOD] = 1;
        let mut n = 0;
        while env.player_mut().1.achievements[ach::EAT_COW] == 0 {
            env.step(DO);
            n += 1;
            assert!(n < 10);
        }
        assert_eq!(n, hits, "cow hits with {sword:?}");
        assert_eq!(
            env.player_mut().1.inventory[item::FOOD],
            7,
            "cow food gain 6"
        );
        env.step(NOOP);
        assert!(
            env.world().obj_at(FRONT).is_none(),
            "the dead cow removed itself"
        );
    }
    for (sword, hits) in [
        (None, 5),
        (Some(item::WOOD_SWORD), 3),
        (Some(item::STONE_SWORD), 2),
        (Some(item::IRON_SWORD), 1),
    ] {
        let Some(mut env) = arena() else { return };
        creature_in_front(&mut env, Kind::Zombie { cooldown: 0 }, 5);
        if let Some(s) = sword {
            env.player_mut().1.inventory[s] = 1;
        }
        let mut n = 0;
        while env.player_mut().1.achievements[ach::DEFEAT_ZOMBIE] == 0 {
            env.step(DO);
            n += 1;
            assert!(n < 10);
        }
        assert_eq!(n, hits, "zombie hits with {sword:?}");
    }
    for (sword, hits) in [
        (None, 3),
        (Some(item::WOOD_SWORD), 2),
        (Some(item::STONE_SWORD), 1),
        (Some(item::IRON_SWORD), 1),
    ] {
        let Some(mut env) = arena() else { return };
        creature_in_front(&mut env, Kind::Skeleton { reload: 0 }, 3);
        if let Some(s) = sword {
            env.player_mut().1.inventory[s] = 1;
        }
        let mut n = 0;
        while env.player_mut().1.achievements[ach::DEFEAT_SKELETON] == 0 {
            env.step(DO);
            n += 1;
            assert!(n < 10);
        }
        assert_eq!(n, hits, "skeleton hits with {sword:?}");
    }
}

#[test]
fn zombie_damage_pattern_awake_and_asleep() {
    let Some(mut env) = arena() else { return };
    creature_in_front(&mut env, Kind::Zombie { cooldown: 0 }, 5);
    let mut seen = Vec::new();
    for _ in 0..13 {
        env.step(NOOP);
        seen.push(health(&mut env));
    }
    assert_eq!(seen, [7, 7, 7, 7, 7, 7, 5, 5, 5, 5, 5, 5, 3]);

    let Some(mut env) = arena() else { return };
    env.player_mut().1.inventory[item::ENERGY] = 5;
    env.step(SLEEP);
    assert!(env.player_mut().1.sleeping);
    creature_in_front(&mut env, Kind::Zombie { cooldown: 0 }, 5);
    let before = health(&mut env);
    env.step(SLEEP);
    assert_eq!(before - health(&mut env), 7, "zombie damage while sleeping");
    // The zombie acts after the player: the loss wakes the player at its next update.
    env.step(SLEEP);
    assert!(!env.player_mut().1.sleeping, "woken by damage");
    assert_eq!(
        env.player_mut().1.achievements[ach::WAKE_UP],
        0,
        "no wake-up achievement"
    );
}

#[test]
fn placing_and_crafting_follow_the_tables() {
    let Some(mut env) = arena() else { return };
    {
        let inv = &mut env.player_mut().1.inventory;
        inv[item::WOOD] = 9;
        inv[item::STONE] = 9;
        inv[item::COAL] = 2;
        inv[item::IRON] = 2;
    }
    env.step(8); // place_table
    assert_eq!(env.world().material(FRONT), Some(mat::TABLE));
    assert_eq!(
        env.player_mut().1.inventory[item::WOOD],
        7,
        "place_table uses 2 wood"
    );
    env.step(11);
    assert_eq!(
        (
            env.player_mut().1.inventory[item::WOOD_PICKAXE],
            env.player_mut().1.inventory[item::WOOD]
        ),
        (1, 6)
    );
    env.step(14);
    assert_eq!(
        (
            env.player_mut().1.inventory[item::WOOD_SWORD],
            env.player_mut().1.inventory[item::WOOD]
        ),
        (1, 5)
    );
    env.step(12);
    let inv = env.player_mut().1.inventory;
    assert_eq!(
        (inv[item::STONE_PICKAXE], inv[item::WOOD], inv[item::STONE]),
        (1, 4, 8)
    );
    // Iron tools need a furnace too: none yet.
    env.step(13);
    assert_eq!(env.player_mut().1.inventory[item::IRON_PICKAXE], 0);
    env.step(LEFT); // walks left to (31, 32): the table at (32, 33) is still diagonal-adjacent
    env.step(9); // place_furnace at (30, 32)
    assert_eq!(env.world().material((30, 32)), Some(mat::FURNACE));
    assert_eq!(
        env.player_mut().1.inventory[item::STONE],
        4,
        "furnace costs 4 stone"
    );
    env.step(13);
    let inv = env.player_mut().1.inventory;
    assert_eq!(
        (
            inv[item::IRON_PICKAXE],
            inv[item::COAL],
            inv[item::IRON],
            inv[item::WOOD]
        ),
        (1, 1, 1, 3)
    );
    let a = env.player_mut().1.achievements;
    assert_eq!(
        [
            a[ach::PLACE_TABLE],
            a[ach::MAKE_WOOD_PICKAXE],
            a[ach::PLACE_FURNACE],
            a[ach::MAKE_IRON_PICKAXE]
        ],
        [1, 1, 1, 1]
    );
}

#[test]
fn collecting_materials() {
    let Some(mut env) = arena() else { return };
    env.world_mut().set_material(FRONT, mat::TREE);
    env.step(DO);
    assert_eq!(
        env.world().material(FRONT),
        Some(mat::GRASS),
        "a collected tree becomes grass"
    );
    assert_eq!(env.player_mut().1.inventory[item::WOOD], 1);
    env.world_mut().set_material(FRONT, mat::WATER);
    env.player_mut().1.inventory[item::DRINK] = 3;
    env.step(DO);
    assert_eq!(
        (
            env.player_mut().1.inventory[item::DRINK],
            env.world().material(FRONT)
        ),
        (4, Some(mat::WATER))
    );
    env.world_mut().set_material(FRONT, mat::STONE);
    env.step(DO);
    assert_eq!(
        (
            env.world().material(FRONT),
            env.player_mut().1.inventory[item::STONE]
        ),
        (Some(mat::STONE), 0),
        "stone without pickaxe"
    );
    env.player_mut().1.inventory[item::WOOD_PICKAXE] = 1;
    env.step(DO);
    assert_eq!(
        (
            env.world().material(FRONT),
            env.player_mut().1.inventory[item::STONE]
        ),
        (Some(mat::PATH), 1),
        "stone with wood pickaxe"
    );
}

#[test]
fn walking_into_lava_kills_with_reward_minus_point_nine() {
    let Some(mut env) = arena() else { return };
    env.world_mut().set_material(FRONT, mat::LAVA);
    let t = env.step(DOWN);
    assert_eq!((t.info.inventory[item::HEALTH], t.done), (0, true));
    assert!((t.reward - -0.9).abs() < 1e-12, "{}", t.reward);
    assert_eq!(t.info.discount, 0.0);
}

/// Steps at which `value` changed by `delta` over `n` steps of `action`.
fn change_steps(
    env: &mut Crafter,
    n: usize,
    action: usize,
    value: impl Fn(&mut Crafter) -> i32,
) -> Vec<usize> {
    let mut last = value(env);
    let mut at = Vec::new();
    for t in 1..=n {
        env.step(action);
        let v = value(env);
        if v != last {
            at.push(t);
        }
        last = v;
    }
    at
}

fn intervals(at: &[usize]) -> Vec<usize> {
    at.windows(2).map(|w| w[1] - w[0]).collect()
}

#[test]
fn life_stat_timers_match_the_package() {
    // Awake: food every 26 steps, drink every 21, energy every 31.
    for (slot, every) in [(item::FOOD, 26), (item::DRINK, 21), (item::ENERGY, 31)] {
        let Some(mut env) = arena() else { return };
        let at = change_steps(&mut env, 100, NOOP, |e| e.player_mut().1.inventory[slot]);
        assert!(
            intervals(&at).iter().all(|&d| d == every),
            "slot {slot}: changes at {at:?}"
        );
        assert!(at.len() >= 3);
    }
    // Asleep, energy held at 1 so the player stays asleep: food every 51 steps, drink every 41.
    for (slot, every) in [(item::FOOD, 51), (item::DRINK, 41)] {
        let Some(mut env) = arena() else { return };
        let mut at = Vec::new();
        let mut last = env.player_mut().1.inventory[slot];
        for t in 1..=130 {
            env.player_mut().1.inventory[item::ENERGY] = 1;
            env.step(SLEEP);
            let v = env.player_mut().1.inventory[slot];
            if v != last {
                at.push(t);
            }
            last = v;
        }
        let want: Vec<usize> = (1..=130 / every).map(|k| k * every).collect();
        assert_eq!(at, want, "sleeping slot {slot}");
    }
    // Energy +1 every 11 steps asleep, from energy 1.
    let Some(mut env) = arena() else { return };
    env.player_mut().1.inventory[item::ENERGY] = 1;
    let at = change_steps(&mut env, 50, SLEEP, |e| {
        e.player_mut().1.inventory[item::ENERGY]
    });
    assert_eq!(at, vec![11, 22, 33, 44], "energy while sleeping");
    // Health +1 every 26 steps awake with needs met, every 13 asleep; −1 every 16 when starving.
    let Some(mut env) = arena() else { return };
    *env.player_mut().0 = 1;
    env.player_mut().1.last_health = 1;
    let at = change_steps(&mut env, 90, NOOP, health);
    assert_eq!(intervals(&at), vec![26, 26], "awake regeneration at {at:?}");
    let Some(mut env) = arena() else { return };
    *env.player_mut().0 = 1;
    env.player_mut().1.last_health = 1;
    env.player_mut().1.inventory[item::ENERGY] = 1;
    let at = change_steps(&mut env, 60, SLEEP, health);
    assert!(
        intervals(&at).iter().all(|&d| d == 13) && at.len() >= 3,
        "sleeping regeneration at {at:?}"
    );
    let Some(mut env) = arena() else { return };
    env.player_mut().1.inventory[item::FOOD] = 0;
    let at = change_steps(&mut env, 60, NOOP, health);
    assert!(
        intervals(&at).iter().all(|&d| d == 16) && at.len() >= 3,
        "starvation at {at:?}"
    );
}

#[test]
fn waking_up_when_rested_counts_the_achievement() {
    let Some(mut env) = arena() else { return };
    env.player_mut().1.inventory[item::ENERGY] = 8;
    let mut woke_at = None;
    for t in 1..=40 {
        env.step(SLEEP);
        if env.player_mut().1.achievements[ach::WAKE_UP] > 0 {
            woke_at = Some(t);
            break;
        }
    }
    let t = woke_at.expect("woke up");
    assert!(!env.player_mut().1.sleeping);
    // Asleep from step 1 (sleep is set before the life stats): energy 8 → 9 at step 11,
    // woken with the achievement at the next player update.
    assert_eq!(t, 12, "woke at step {t}");
}
