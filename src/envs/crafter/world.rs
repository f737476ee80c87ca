//! The world: material map, objects in insertion order, the chunk registry, the world RNG.
//! Arrays are indexed [x][y] (x·64 + y) as in `crafter/engine.py`.

use super::data::mat;
use super::rng::Mt19937;

pub const AREA: i32 = 64;
pub const CHUNK: i32 = 12;
const CHUNKS_PER_AXIS: usize = 6;

pub type Pos = (i32, i32);

#[derive(Clone, Debug, PartialEq)]
pub struct PlayerState {
    pub facing: Pos,
    /// Slot 0 (health) is unused here: the player's health is `Obj::health`.
    pub inventory: [i32; 16],
    pub achievements: [u32; 22],
    pub action: usize,
    pub sleeping: bool,
    pub last_health: i32,
    pub hunger: f64,
    pub thirst: f64,
    pub fatigue: f64,
    pub recover: f64,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Kind {
    Player(Box<PlayerState>),
    Cow,
    Zombie { cooldown: i32 },
    Skeleton { reload: i32 },
    Arrow { facing: Pos },
    Plant { grown: i32 },
}

#[derive(Clone, Debug, PartialEq)]
pub struct Obj {
    pub pos: Pos,
    /// Clamped at 0 by every write (`Object.health` setter).
    pub health: i32,
    pub removed: bool,
    pub kind: Kind,
}

impl Obj {
    pub fn set_health(&mut self, h: i32) {
        self.health = h.max(0);
    }
}

#[derive(Clone)]
pub struct Chunk {
    pub key: (i32, i32, i32, i32),
    /// Ids of the objects in the chunk (a set in Python; kept in id order here).
    pub members: Vec<u32>,
}

#[derive(Clone)]
pub struct World {
    pub mat: Vec<u8>,
    obj_map: Vec<u32>,
    /// Index 0 is never used, as `world._objects = [None]`.
    pub objects: Vec<Option<Obj>>,
    pub chunks: Vec<Chunk>,
    chunk_slot: [i16; CHUNKS_PER_AXIS * CHUNKS_PER_AXIS],
    pub rng: Mt19937,
    pub daylight: f64,
}

pub fn inside(p: Pos) -> bool {
    (0..AREA).contains(&p.0) && (0..AREA).contains(&p.1)
}

fn cell(p: Pos) -> usize {
    (p.0 * AREA + p.1) as usize
}

pub fn chunk_key(p: Pos) -> (i32, i32, i32, i32) {
    let xmin = p.0.div_euclid(CHUNK) * CHUNK;
    let ymin = p.1.div_euclid(CHUNK) * CHUNK;
    (
        xmin,
        (xmin + CHUNK).min(AREA),
        ymin,
        (ymin + CHUNK).min(AREA),
    )
}

impl World {
    pub fn new(seed: u32) -> World {
        World {
            mat: vec![mat::NONE; (AREA * AREA) as usize],
            obj_map: vec![0; (AREA * AREA) as usize],
            objects: vec![None],
            chunks: Vec::new(),
            chunk_slot: [-1; CHUNKS_PER_AXIS * CHUNKS_PER_AXIS],
            rng: Mt19937::new(seed),
            daylight: 0.0,
        }
    }

    /// Material at `p`, `None` outside the map.
    pub fn material(&self, p: Pos) -> Option<u8> {
        inside(p).then(|| self.mat[cell(p)])
    }

    pub fn set_material(&mut self, p: Pos, m: u8) {
        let c = cell(p);
        self.mat[c] = m;
    }

    /// Id of the object at `p` (also one that removed itself this turn is gone from here).
    pub fn obj_at(&self, p: Pos) -> Option<u32> {
        if !inside(p) {
            return None;
        }
        let id = self.obj_map[cell(p)];
        (id != 0).then_some(id)
    }

    pub fn obj(&self, id: u32) -> &Obj {
        self.objects[id as usize].as_ref().expect("live object id")
    }

    pub fn obj_mut(&mut self, id: u32) -> &mut Obj {
        self.objects[id as usize].as_mut().expect("live object id")
    }

    fn chunk_mut(&mut self, p: Pos) -> &mut Chunk {
        let key = chunk_key(p);
        let slot = (key.0 / CHUNK) as usize * CHUNKS_PER_AXIS + (key.2 / CHUNK) as usize;
        if self.chunk_slot[slot] < 0 {
            self.chunk_slot[slot] = self.chunks.len() as i16;
            self.chunks.push(Chunk {
                key,
                members: Vec::new(),
            });
        }
        let i = self.chunk_slot[slot] as usize;
        &mut self.chunks[i]
    }

    pub fn add(&mut self, obj: Obj) -> u32 {
        let id = self.objects.len() as u32;
        let p = obj.pos;
        debug_assert_eq!(self.obj_map[cell(p)], 0, "cell {p:?} taken");
        self.obj_map[cell(p)] = id;
        self.objects.push(Some(obj));
        let ch = self.chunk_mut(p);
        let at = ch.members.partition_point(|&m| m < id);
        ch.members.insert(at, id);
        id
    }

    /// Marks the object removed and frees its cell; the caller purges the slot once the
    /// object's own update (which continues after removing itself) is over.
    pub fn remove(&mut self, id: u32) {
        let (p, removed) = {
            let o = self.obj(id);
            (o.pos, o.removed)
        };
        if removed {
            return;
        }
        self.obj_map[cell(p)] = 0;
        let ch = self.chunk_mut(p);
        if let Ok(i) = ch.members.binary_search(&id) {
            ch.members.remove(i);
        }
        self.obj_mut(id).removed = true;
    }

    pub fn purge(&mut self, id: u32) {
        if self.objects[id as usize]
            .as_ref()
            .is_some_and(|o| o.removed)
        {
            self.objects[id as usize] = None;
        }
    }

    pub fn move_obj(&mut self, id: u32, to: Pos) {
        let (from, removed) = {
            let o = self.obj(id);
            (o.pos, o.removed)
        };
        if removed {
            return;
        }
        self.obj_map[cell(to)] = id;
        self.obj_map[cell(from)] = 0;
        if chunk_key(from) != chunk_key(to) {
            let ch = self.chunk_mut(from);
            if let Ok(i) = ch.members.binary_search(&id) {
                ch.members.remove(i);
            }
            let ch = self.chunk_mut(to);
            let at = ch.members.partition_point(|&m| m < id);
            ch.members.insert(at, id);
        }
        self.obj_mut(id).pos = to;
    }

    /// Ids of the live objects in insertion order (`world.objects`).
    pub fn live_ids(&self) -> Vec<u32> {
        self.objects
            .iter()
            .enumerate()
            .filter(|(_, o)| o.as_ref().is_some_and(|o| !o.removed))
            .map(|(i, _)| i as u32)
            .collect()
    }

    /// Cells of material `m` in the rectangle, counted.
    pub fn count_in(&self, key: (i32, i32, i32, i32), m: u8) -> usize {
        let mut n = 0;
        for x in key.0..key.1 {
            for y in key.2..key.3 {
                n += (self.mat[cell((x, y))] == m) as usize;
            }
        }
        n
    }

    /// The materials of the 3×3 square around `p`, as numpy slicing gives them: a start
    /// index of −1 makes the slice empty (so crafting at row or column 0 finds nothing).
    pub fn nearby_has(&self, p: Pos, m: u8) -> bool {
        let (x, y) = p;
        if x - 1 < 0 || y - 1 < 0 {
            return false;
        }
        for xx in x - 1..=(x + 1).min(AREA - 1) {
            for yy in y - 1..=(y + 1).min(AREA - 1) {
                if self.mat[cell((xx, yy))] == m {
                    return true;
                }
            }
        }
        false
    }
}
