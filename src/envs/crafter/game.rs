//! World generation and the rules of one step (spec crafter.md §1.2, `crafter/env.py`,
//! `objects.py`, `worldgen.py`), with every draw of the world RNG in the package's order.

use super::data::{self, ach, item, mat};
use super::noise::OpenSimplex;
use super::world::{Kind, Obj, PlayerState, Pos, World};

pub const CENTER: Pos = (32, 32);
/// Objects farther than this (L1) from the player are frozen: 2·max(view) with view (9, 9).
pub const UPDATE_RADIUS: i32 = 18;
pub const PLAYER_ID: u32 = 1;

const DIRS: [Pos; 4] = [(-1, 0), (1, 0), (0, -1), (0, 1)];

fn l1(a: Pos, b: Pos) -> i32 {
    (a.0 - b.0).abs() + (a.1 - b.1).abs()
}

fn add(a: Pos, b: Pos) -> Pos {
    (a.0 + b.0, a.1 + b.1)
}

/// `Object.toward`: the unit step along the long (or short) axis, (0, 0) possible.
fn toward(from: Pos, to: Pos, long_axis: bool) -> Pos {
    let (dx, dy) = (to.0 - from.0, to.1 - from.1);
    let cond = if long_axis {
        dx.abs() > dy.abs()
    } else {
        dx.abs() <= dy.abs()
    };
    if cond {
        (dx.signum(), 0)
    } else {
        (0, dy.signum())
    }
}

pub fn new_player(pos: Pos) -> Obj {
    Obj {
        pos,
        health: data::INITIAL_INVENTORY[item::HEALTH],
        removed: false,
        kind: Kind::Player(Box::new(PlayerState {
            facing: (0, 1),
            inventory: data::INITIAL_INVENTORY,
            achievements: [0; 22],
            action: 0,
            sleeping: false,
            last_health: data::INITIAL_INVENTORY[item::HEALTH],
            hunger: 0.0,
            thirst: 0.0,
            fatigue: 0.0,
            recover: 0.0,
        })),
    }
}

fn creature(pos: Pos, kind: Kind) -> Obj {
    let health = match kind {
        Kind::Cow => 3,
        Kind::Zombie { .. } => 5,
        Kind::Skeleton { .. } => 3,
        Kind::Plant { .. } => 1,
        _ => 0,
    };
    Obj {
        pos,
        health,
        removed: false,
        kind,
    }
}

/// `_simplex`: Σ w·noise3(x/size, y/size, z) over (size, weight) in order, ÷ Σw if normalised.
fn simplex(n: &OpenSimplex, x: f64, y: f64, z: f64, sizes: &[(f64, f64)], normalize: bool) -> f64 {
    let mut value = 0.0;
    let mut total = 0.0;
    for &(size, weight) in sizes {
        value += weight * n.noise3(x / size, y / size, z);
        total += weight;
    }
    if normalize { value / total } else { value }
}

fn s1(n: &OpenSimplex, x: f64, y: f64, z: f64, size: f64) -> f64 {
    simplex(n, x, y, z, &[(size, 1.0)], true)
}

/// `worldgen.generate_world`: materials for every cell, then objects (x outer, y inner).
pub fn generate(world: &mut World) {
    let seed = world.rng.randint((1 << 31) - 1) as i64;
    let noise = OpenSimplex::new(seed);
    let mut tunnels = vec![false; 64 * 64];
    let (px, py) = CENTER;
    for x in 0..64 {
        for y in 0..64 {
            let (xf, yf) = (x as f64, y as f64);
            let d2 = ((x - px) * (x - px) + (y - py) * (y - py)) as f64;
            let mut start = 4.0 - d2.sqrt();
            start += 2.0 * s1(&noise, xf, yf, 8.0, 3.0);
            start = 1.0 / (1.0 + (-start).exp());
            let mut water = simplex(&noise, xf, yf, 3.0, &[(15.0, 1.0), (5.0, 0.15)], false) + 0.1;
            water -= 2.0 * start;
            let mut mountain = simplex(&noise, xf, yf, 0.0, &[(15.0, 1.0), (5.0, 0.3)], true);
            mountain -= 4.0 * start + 0.3 * water;
            let m = if start > 0.5 {
                mat::GRASS
            } else if mountain > 0.15 {
                if s1(&noise, xf, yf, 6.0, 7.0) > 0.15 && mountain > 0.3 {
                    mat::PATH
                } else if s1(&noise, 2.0 * xf, yf / 5.0, 7.0, 3.0) > 0.4
                    || s1(&noise, xf / 5.0, 2.0 * yf, 7.0, 3.0) > 0.4
                {
                    // Horizontal, then vertical tunnel (the second noise only if the first fails).
                    tunnels[(x * 64 + y) as usize] = true;
                    mat::PATH
                } else if s1(&noise, xf, yf, 1.0, 8.0) > 0.0 && world.rng.uniform01() > 0.85 {
                    mat::COAL
                } else if s1(&noise, xf, yf, 2.0, 6.0) > 0.4 && world.rng.uniform01() > 0.75 {
                    mat::IRON
                } else if mountain > 0.18 && world.rng.uniform01() > 0.994 {
                    mat::DIAMOND
                } else if mountain > 0.3 && s1(&noise, xf, yf, 6.0, 5.0) > 0.35 {
                    mat::LAVA
                } else {
                    mat::STONE
                }
            } else if 0.25 < water && water <= 0.35 && s1(&noise, xf, yf, 4.0, 9.0) > -0.2 {
                mat::SAND
            } else if 0.3 < water {
                mat::WATER
            } else if s1(&noise, xf, yf, 5.0, 7.0) > 0.0 && world.rng.uniform01() > 0.8 {
                mat::TREE
            } else {
                mat::GRASS
            };
            world.set_material((x, y), m);
        }
    }
    for x in 0..64 {
        for y in 0..64 {
            let d2 = ((x - px) * (x - px) + (y - py) * (y - py)) as f64;
            let dist = d2.sqrt();
            let m = world.mat[(x * 64 + y) as usize];
            if !data::walkable(m) {
                continue;
            }
            if dist > 3.0 && m == mat::GRASS && world.rng.uniform01() > 0.985 {
                world.add(creature((x, y), Kind::Cow));
            } else if dist > 10.0 && world.rng.uniform01() > 0.993 {
                world.add(creature((x, y), Kind::Zombie { cooldown: 0 }));
            } else if m == mat::PATH
                && tunnels[(x * 64 + y) as usize]
                && world.rng.uniform01() > 0.95
            {
                world.add(creature((x, y), Kind::Skeleton { reload: 0 }));
            }
        }
    }
}

/// `Object.is_free` with the creatures' walkable set (or `ok` for other sets).
fn is_free(world: &World, p: Pos, ok: fn(u8) -> bool) -> bool {
    world.obj_at(p).is_none() && world.material(p).is_some_and(ok)
}

/// `Object.move`: true when the target was free (even for an object that removed itself,
/// whose move is then a no-op, as in the package).
fn try_move(world: &mut World, id: u32, dir: Pos, ok: fn(u8) -> bool) -> bool {
    let target = add(world.obj(id).pos, dir);
    if is_free(world, target, ok) {
        world.move_obj(id, target);
        true
    } else {
        false
    }
}

fn random_dir(world: &mut World) -> Pos {
    DIRS[world.rng.randint(4) as usize]
}

fn player_walkable(m: u8) -> bool {
    data::walkable(m) || m == mat::LAVA
}

fn player_state(world: &mut World) -> &mut PlayerState {
    match &mut world.obj_mut(PLAYER_ID).kind {
        Kind::Player(p) => p,
        _ => unreachable!("object 1 is the player"),
    }
}

pub fn player_ref(world: &World) -> (&Obj, &PlayerState) {
    let o = world.obj(PLAYER_ID);
    match &o.kind {
        Kind::Player(p) => (o, p),
        _ => unreachable!("object 1 is the player"),
    }
}

fn update_player(world: &mut World) {
    let (pos, facing, mut action, sleeping, energy) = {
        let (o, p) = player_ref(world);
        (
            o.pos,
            p.facing,
            p.action,
            p.sleeping,
            p.inventory[item::ENERGY],
        )
    };
    let target = add(pos, facing);
    if sleeping {
        if energy < data::ITEM_MAX {
            action = 6; // sleep
        } else {
            let p = player_state(world);
            p.sleeping = false;
            p.achievements[ach::WAKE_UP] += 1;
        }
    }
    match action {
        0 => {}
        1..=4 => {
            let dir = DIRS[action - 1];
            player_state(world).facing = dir;
            try_move(world, PLAYER_ID, dir, player_walkable);
            let here = world.obj(PLAYER_ID).pos;
            if world.material(here) == Some(mat::LAVA) {
                world.obj_mut(PLAYER_ID).set_health(0);
            }
        }
        5 => match world.obj_at(target) {
            Some(id) => do_object(world, id),
            None => do_material(world, target),
        },
        6 if player_ref(world).1.inventory[item::ENERGY] < data::ITEM_MAX => {
            player_state(world).sleeping = true;
        }
        7..=10 => place(world, action, target),
        11..=16 => make(world, action),
        _ => {}
    }
    // Life stats, then health regeneration or degeneration.
    {
        let p = player_state(world);
        p.hunger += if p.sleeping { 0.5 } else { 1.0 };
        if p.hunger > 25.0 {
            p.hunger = 0.0;
            p.inventory[item::FOOD] -= 1;
        }
        p.thirst += if p.sleeping { 0.5 } else { 1.0 };
        if p.thirst > 20.0 {
            p.thirst = 0.0;
            p.inventory[item::DRINK] -= 1;
        }
        if p.sleeping {
            p.fatigue = (p.fatigue - 1.0).min(0.0);
        } else {
            p.fatigue += 1.0;
        }
        if p.fatigue < -10.0 {
            p.fatigue = 0.0;
            p.inventory[item::ENERGY] += 1;
        }
        if p.fatigue > 30.0 {
            p.fatigue = 0.0;
            p.inventory[item::ENERGY] -= 1;
        }
    }
    let delta = {
        let p = player_state(world);
        let needs = p.inventory[item::FOOD] > 0
            && p.inventory[item::DRINK] > 0
            && (p.inventory[item::ENERGY] > 0 || p.sleeping);
        if needs {
            p.recover += if p.sleeping { 2.0 } else { 1.0 };
        } else {
            p.recover -= if p.sleeping { 0.5 } else { 1.0 };
        }
        if p.recover > 25.0 {
            p.recover = 0.0;
            1
        } else if p.recover < -15.0 {
            p.recover = 0.0;
            -1
        } else {
            0
        }
    };
    if delta != 0 {
        let o = world.obj_mut(PLAYER_ID);
        let h = o.health + delta;
        o.set_health(h);
    }
    // Clamp every inventory count to [0, max], health included.
    let h = world.obj(PLAYER_ID).health.clamp(0, data::ITEM_MAX);
    world.obj_mut(PLAYER_ID).health = h;
    let p = player_state(world);
    for v in p.inventory.iter_mut() {
        *v = (*v).clamp(0, data::ITEM_MAX);
    }
    // Woken by any loss of health since the previous player update.
    if h < p.last_health {
        p.sleeping = false;
    }
    p.last_health = h;
}

fn do_object(world: &mut World, id: u32) {
    let inv = player_ref(world).1.inventory;
    let mut damage = 1;
    if inv[item::WOOD_SWORD] > 0 {
        damage = damage.max(2);
    }
    if inv[item::STONE_SWORD] > 0 {
        damage = damage.max(3);
    }
    if inv[item::IRON_SWORD] > 0 {
        damage = damage.max(5);
    }
    // Only the variant matters here (never the player's boxed state).
    let kind = match &world.obj(id).kind {
        Kind::Player(_) => return,
        k => k.clone(),
    };
    match kind {
        Kind::Plant { grown } if grown > 300 => {
            world.obj_mut(id).kind = Kind::Plant { grown: 0 };
            let p = player_state(world);
            p.inventory[item::FOOD] += 4;
            p.achievements[ach::EAT_PLANT] += 1;
        }
        Kind::Zombie { .. } | Kind::Skeleton { .. } | Kind::Cow => {
            let o = world.obj_mut(id);
            let h = o.health - damage;
            o.set_health(h);
            if o.health <= 0 {
                let p = player_state(world);
                match kind {
                    Kind::Zombie { .. } => p.achievements[ach::DEFEAT_ZOMBIE] += 1,
                    Kind::Skeleton { .. } => p.achievements[ach::DEFEAT_SKELETON] += 1,
                    _ => {
                        p.inventory[item::FOOD] += 6;
                        p.achievements[ach::EAT_COW] += 1;
                        p.hunger = 0.0;
                    }
                }
            }
        }
        _ => {}
    }
}

fn do_material(world: &mut World, target: Pos) {
    let Some(m) = world.material(target) else {
        return;
    };
    if m == mat::WATER {
        player_state(world).thirst = 0.0;
    }
    let Some(rule) = data::COLLECT.iter().find(|c| c.material == m) else {
        return;
    };
    if let Some((it, n)) = rule.require
        && player_ref(world).1.inventory[it] < n
    {
        return;
    }
    world.set_material(target, rule.leaves);
    if world.rng.uniform01() <= rule.probability {
        let p = player_state(world);
        p.inventory[rule.receive] += 1;
        p.achievements[rule.achievement] += 1;
    }
}

fn place(world: &mut World, action: usize, target: Pos) {
    if world.obj_at(target).is_some() {
        return;
    }
    let Some(m) = world.material(target) else {
        return;
    };
    let (uses, allowed, achievement): ((usize, i32), &[u8], usize) = match action {
        7 => (
            (item::STONE, 1),
            &[mat::GRASS, mat::SAND, mat::PATH, mat::WATER, mat::LAVA],
            ach::PLACE_STONE,
        ),
        8 => (
            (item::WOOD, 2),
            &[mat::GRASS, mat::SAND, mat::PATH],
            ach::PLACE_TABLE,
        ),
        9 => (
            (item::STONE, 4),
            &[mat::GRASS, mat::SAND, mat::PATH],
            ach::PLACE_FURNACE,
        ),
        _ => ((item::SAPLING, 1), &[mat::GRASS], ach::PLACE_PLANT),
    };
    if !allowed.contains(&m) || player_ref(world).1.inventory[uses.0] < uses.1 {
        return;
    }
    player_state(world).inventory[uses.0] -= uses.1;
    match action {
        7 => world.set_material(target, mat::STONE),
        8 => world.set_material(target, mat::TABLE),
        9 => world.set_material(target, mat::FURNACE),
        _ => {
            world.add(creature(target, Kind::Plant { grown: 0 }));
        }
    }
    player_state(world).achievements[achievement] += 1;
}

fn make(world: &mut World, action: usize) {
    let rule = match action {
        11 => &data::MAKE_WOOD_PICKAXE,
        12 => &data::MAKE_STONE_PICKAXE,
        13 => &data::MAKE_IRON_PICKAXE,
        14 => &data::MAKE_WOOD_SWORD,
        15 => &data::MAKE_STONE_SWORD,
        _ => &data::MAKE_IRON_SWORD,
    };
    let pos = world.obj(PLAYER_ID).pos;
    if !world.nearby_has(pos, mat::TABLE) || (rule.furnace && !world.nearby_has(pos, mat::FURNACE))
    {
        return;
    }
    let inv = player_ref(world).1.inventory;
    if rule.uses.iter().any(|&(it, n)| inv[it] < n) {
        return;
    }
    let p = player_state(world);
    for &(it, n) in rule.uses {
        p.inventory[it] -= n;
    }
    p.inventory[rule.gives] += 1;
    p.achievements[rule.achievement] += 1;
}

fn update_cow(world: &mut World, id: u32) {
    if world.obj(id).health <= 0 {
        world.remove(id);
    }
    if world.rng.uniform01() < 0.5 {
        let d = random_dir(world);
        try_move(world, id, d, data::walkable);
    }
}

fn damage_player(world: &mut World, amount: i32) {
    let o = world.obj_mut(PLAYER_ID);
    let h = o.health - amount;
    o.set_health(h);
}

fn update_zombie(world: &mut World, id: u32) {
    if world.obj(id).health <= 0 {
        world.remove(id);
    }
    let player = world.obj(PLAYER_ID).pos;
    let dist = l1(world.obj(id).pos, player);
    if dist <= 8 && world.rng.uniform01() < 0.9 {
        let long = world.rng.uniform01() < 0.8;
        let d = toward(world.obj(id).pos, player, long);
        try_move(world, id, d, data::walkable);
    } else {
        let d = random_dir(world);
        try_move(world, id, d, data::walkable);
    }
    let dist = l1(world.obj(id).pos, world.obj(PLAYER_ID).pos);
    if dist <= 1 {
        let cooldown = match world.obj(id).kind {
            Kind::Zombie { cooldown } => cooldown,
            _ => 0,
        };
        if cooldown > 0 {
            world.obj_mut(id).kind = Kind::Zombie {
                cooldown: cooldown - 1,
            };
        } else {
            let sleeping = player_ref(world).1.sleeping;
            damage_player(world, if sleeping { 7 } else { 2 });
            world.obj_mut(id).kind = Kind::Zombie { cooldown: 5 };
        }
    }
}

fn update_skeleton(world: &mut World, id: u32) {
    if world.obj(id).health <= 0 {
        world.remove(id);
    }
    let reload = match world.obj(id).kind {
        Kind::Skeleton { reload } => (reload - 1).max(0),
        _ => 0,
    };
    world.obj_mut(id).kind = Kind::Skeleton { reload };
    let player = world.obj(PLAYER_ID).pos;
    let pos = world.obj(id).pos;
    let dist = l1(pos, player);
    if dist <= 3 {
        let long = world.rng.uniform01() < 0.6;
        let t = toward(pos, player, long);
        if try_move(world, id, (-t.0, -t.1), data::walkable) {
            return;
        }
    }
    if dist <= 5 && world.rng.uniform01() < 0.5 {
        let pos = world.obj(id).pos;
        let dir = toward(pos, world.obj(PLAYER_ID).pos, true);
        let reload = match world.obj(id).kind {
            Kind::Skeleton { reload } => reload,
            _ => 0,
        };
        if reload > 0 || dir == (0, 0) {
            return;
        }
        let at = add(pos, dir);
        if is_free(world, at, data::arrow_passes) {
            world.add(Obj {
                pos: at,
                health: 0,
                removed: false,
                kind: Kind::Arrow { facing: dir },
            });
            world.obj_mut(id).kind = Kind::Skeleton { reload: 4 };
        }
    } else if dist <= 8 && world.rng.uniform01() < 0.3 {
        let long = world.rng.uniform01() < 0.6;
        let d = toward(world.obj(id).pos, world.obj(PLAYER_ID).pos, long);
        try_move(world, id, d, data::walkable);
    } else if world.rng.uniform01() < 0.2 {
        let d = random_dir(world);
        try_move(world, id, d, data::walkable);
    }
}

fn update_arrow(world: &mut World, id: u32, facing: Pos) {
    let target = add(world.obj(id).pos, facing);
    if let Some(other) = world.obj_at(target) {
        let o = world.obj_mut(other);
        let h = o.health - 2;
        o.set_health(h);
        world.remove(id);
        return;
    }
    let m = world.material(target);
    if !m.is_some_and(data::arrow_passes) {
        world.remove(id);
        if matches!(m, Some(mat::TABLE) | Some(mat::FURNACE)) {
            world.set_material(target, mat::PATH);
        }
    } else {
        try_move(world, id, facing, data::arrow_passes);
    }
}

fn update_plant(world: &mut World, id: u32) {
    if let Kind::Plant { grown } = &mut world.obj_mut(id).kind {
        *grown += 1;
    }
    let pos = world.obj(id).pos;
    let near_creature = DIRS.iter().any(|&d| {
        world.obj_at(add(pos, d)).is_some_and(|o| {
            matches!(
                world.obj(o).kind,
                Kind::Zombie { .. } | Kind::Skeleton { .. } | Kind::Cow
            )
        })
    });
    if near_creature {
        let o = world.obj_mut(id);
        let h = o.health - 1;
        o.set_health(h);
    }
    if world.obj(id).health <= 0 {
        world.remove(id);
    }
}

/// Every object within reach updates, in insertion order over the list as it was at the
/// start of the step (objects added now wait for the next step).
pub fn update_objects(world: &mut World) {
    for id in world.live_ids() {
        let player = world.obj(PLAYER_ID).pos;
        if l1(player, world.obj(id).pos) >= UPDATE_RADIUS {
            continue;
        }
        match &world.obj(id).kind {
            Kind::Player(_) => update_player(world),
            Kind::Cow => update_cow(world, id),
            Kind::Zombie { .. } => update_zombie(world, id),
            Kind::Skeleton { .. } => update_skeleton(world, id),
            &Kind::Arrow { facing } => update_arrow(world, id, facing),
            Kind::Plant { .. } => update_plant(world, id),
        }
        world.purge(id);
    }
    // Objects hit by others never remove themselves outside their own update, so every
    // removed object was purged above.
}

/// `Env._balance_chunk` for every registered chunk, in registry order.
pub fn balance(world: &mut World) {
    let light = world.daylight;
    for ci in 0..world.chunks.len() {
        // Zombie, skeleton, cow (spawn dist, despawn dist, p spawn, p despawn).
        balance_kind(world, ci, 0, mat::GRASS, 6, 0, 0.3, 0.4, |space| {
            (
                if space < 50 { 0.0 } else { 3.5 - 3.0 * light },
                3.5 - 3.0 * light,
            )
        });
        balance_kind(world, ci, 1, mat::PATH, 7, 7, 0.1, 0.1, |space| {
            (if space < 6 { 0.0 } else { 1.0 }, 2.0)
        });
        balance_kind(world, ci, 2, mat::GRASS, 5, 5, 0.01, 0.1, |space| {
            (if space < 30 { 0.0 } else { 1.0 }, 1.5 + light)
        });
    }
}

#[allow(clippy::too_many_arguments)]
fn balance_kind(
    world: &mut World,
    ci: usize,
    which: u8,
    material: u8,
    spawn_dist: i32,
    despawn_dist: i32,
    p_spawn: f64,
    p_despawn: f64,
    target: impl Fn(usize) -> (f64, f64),
) {
    let is_kind = |k: &Kind| match which {
        0 => matches!(k, Kind::Zombie { .. }),
        1 => matches!(k, Kind::Skeleton { .. }),
        _ => matches!(k, Kind::Cow),
    };
    let key = world.chunks[ci].key;
    // Insertion order (the deterministic rule of spec §2.4): members are kept sorted by id.
    let creatures: Vec<u32> = world.chunks[ci]
        .members
        .iter()
        .copied()
        .filter(|&id| is_kind(&world.obj(id).kind))
        .collect();
    let space = world.count_in(key, material);
    let (tmin, tmax) = target(space);
    let n = creatures.len() as i64;
    let player = world.obj(PLAYER_ID).pos;
    if n < tmin as i64 && world.rng.uniform01() < p_spawn {
        let i = world.rng.randint(space as u64) as usize;
        let mut k = 0;
        let mut cell = None;
        'find: for x in key.0..key.1 {
            for y in key.2..key.3 {
                if world.mat[(x * 64 + y) as usize] == material {
                    if k == i {
                        cell = Some((x, y));
                        break 'find;
                    }
                    k += 1;
                }
            }
        }
        let Some(pos) = cell else { return };
        if world.obj_at(pos).is_none() && l1(player, pos) >= spawn_dist {
            let kind = match which {
                0 => Kind::Zombie { cooldown: 0 },
                1 => Kind::Skeleton { reload: 0 },
                _ => Kind::Cow,
            };
            world.add(creature(pos, kind));
        }
    } else if n > tmax as i64 && world.rng.uniform01() < p_despawn {
        let victim = creatures[world.rng.randint(n as u64) as usize];
        if l1(player, world.obj(victim).pos) >= despawn_dist {
            world.remove(victim);
            world.purge(victim);
        }
    }
}
