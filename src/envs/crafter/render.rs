//! The 64×64×3 observation, pixel-exact against `Env.render()` (spec crafter.md §1.5):
//! material tiles, objects alpha-blended in f32, daylight with night noise from the world
//! RNG, the sleeping tint, and the inventory rows.

use super::assets::Textures;
use super::data;
use super::game::player_ref;
use super::world::{Kind, World, inside};

pub const SIZE: usize = 64;
const UNIT: usize = 7;
const VIEW_W: usize = 9;
const VIEW_H: usize = 7;
const LW: usize = VIEW_W * UNIT; // 63
const LH: usize = VIEW_H * UNIT; // 49

/// `1 − exp(−0.5·(X² + Y²)/0.25)`, 63×49 x-major, exported from numpy.
fn vignette() -> &'static [f64] {
    static V: std::sync::OnceLock<Vec<f64>> = std::sync::OnceLock::new();
    V.get_or_init(|| {
        include_bytes!("vignette.bin")
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")))
            .collect()
    })
}

const COVERED: u8 = 255;

/// Pillow's Color(0.4) of one channel, g + 0.4·(v − g) in f32 truncated, for every
/// (luma g, value v): the same for every step, so computed once.
fn color04() -> &'static [u8] {
    static T: std::sync::OnceLock<Vec<u8>> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        let mut t = vec![0u8; 256 * 256];
        for g in 0..256i32 {
            for v in 0..256i32 {
                t[(g * 256 + v) as usize] = trunc_u8_f32(g as f32 + 0.4f32 * (v - g) as f32);
            }
        }
        t
    })
}

/// The daylight blend of one step as tables: `d·c` for every byte c, and
/// `(1 − d)·(0.5·n1 + 0.5·tint_k)` for every byte n1 and channel k. Each entry is the very
/// product the package computes, so a lookup and one addition give its exact result.
struct Light {
    day: [f64; 256],
    night: [[f64; 256]; 3],
    color: &'static [u8],
    sleeping: bool,
}

impl Light {
    fn new(d: f64, sleeping: bool) -> Light {
        const TINT: [f64; 3] = [0.0, 16.0, 64.0];
        let mut l = Light {
            day: [0.0; 256],
            night: [[0.0; 256]; 3],
            color: color04(),
            sleeping,
        };
        for v in 0..256 {
            l.day[v] = d * v as f64;
            for (row, tint) in l.night.iter_mut().zip(TINT) {
                let n2 = (1.0 - 0.5) * v as f64 + 0.5 * tint;
                row[v] = (1.0 - d) * n2;
            }
        }
        l
    }

    /// One pixel: `c` the canvas colour, `n0` the night-noised one (= c by day).
    #[inline]
    fn pixel(&self, c: [u8; 3], n0: [u8; 3]) -> [u8; 3] {
        let t = self.color;
        let g = luma(n0) as usize * 256;
        let mut out = [0f64; 3];
        for k in 0..3 {
            let n1 = t[g + n0[k] as usize] as usize;
            out[k] = self.day[c[k] as usize] + self.night[k][n1];
        }
        if self.sleeping {
            // Color(0.0) of the truncated image is its luma; then the dark-blue tint.
            let g = luma(out.map(trunc_u8)) as f64;
            out = [
                (1.0 - 0.5) * g,
                (1.0 - 0.5) * g,
                (1.0 - 0.5) * g + 0.5 * 16.0,
            ];
        }
        out.map(trunc_u8)
    }
}

/// Pillow's RGB → L: (19595 R + 38470 G + 7471 B + 2^15) >> 16.
fn luma(p: [u8; 3]) -> i32 {
    ((19595 * p[0] as u32 + 38470 * p[1] as u32 + 7471 * p[2] as u32 + 32768) >> 16) as i32
}

/// Truncation of a value known to lie in [0, 255] (numpy's and C's float → uint8 cast).
#[inline]
fn trunc_u8(x: f64) -> u8 {
    debug_assert!((0.0..256.0).contains(&x), "{x}");
    // SAFETY: every caller passes a convex combination of values in [0, 255].
    unsafe { x.to_int_unchecked::<i32>() as u8 }
}

#[inline]
fn trunc_u8_f32(x: f32) -> u8 {
    debug_assert!((0.0..256.0).contains(&x), "{x}");
    // SAFETY: g + 0.4·(v − g) lies between the bytes g and v.
    unsafe { x.to_int_unchecked::<i32>() as u8 }
}

/// Byte offset of pixel (x, y) in the 64×64×3 observation (row = y).
#[inline]
fn at(x: usize, y: usize) -> usize {
    (y * SIZE + x) * 3
}

/// `_draw_alpha` at pixel (ox, oy): RGBA textures blend in f32; RGB ones are copied.
fn draw_alpha(canvas: &mut [u8], ox: usize, oy: usize, tex: &[u8], n: usize, rgba: bool) {
    for x in 0..n {
        for y in 0..n {
            let t = &tex[(x * n + y) * 4..(x * n + y) * 4 + 4];
            let o = at(ox + x, oy + y);
            let c = &mut canvas[o..o + 3];
            if rgba {
                let a = t[3] as f32 / 255.0;
                for k in 0..3 {
                    let tv = t[k] as f32 / 255.0;
                    let cv = c[k] as f32 / 255.0;
                    let blended = a * tv + (1.0 - a) * cv;
                    c[k] = (255.0f32 * blended) as u8;
                }
            } else {
                c.copy_from_slice(&t[..3]);
            }
        }
    }
}

/// Renders into `out` (64·64·3 bytes, row = y, column = x). Draws 3087 uniforms from the
/// world RNG when daylight < 0.5, as the package does.
pub fn render(world: &mut World, tex: &Textures, out: &mut [u8]) {
    let (player, ps) = player_ref(world);
    let center = player.pos;
    let sleeping = ps.sleeping;
    let inventory = {
        let mut inv = ps.inventory;
        inv[data::item::HEALTH] = player.health;
        inv
    };
    // Drawn straight into `out` (row = y): the local view in rows 0–48, columns 0–62, the
    // inventory in rows 49–62; row 63 and column 63 stay black. `tile_key`: what each view
    // tile shows (its material, 13 outside the map, COVERED once an object is drawn on it).
    out.fill(0);
    for y in 0..LH {
        out[at(0, y)..at(LW, y)].fill(127);
    }
    let mut tile_key = [13u8; VIEW_W * VIEW_H];
    for tx in 0..VIEW_W {
        for ty in 0..VIEW_H {
            let p = (center.0 + tx as i32 - 4, center.1 + ty as i32 - 3);
            let Some(m) = world.material(p) else { continue };
            tile_key[tx * VIEW_H + ty] = m.min(12);
            let t = tex.material(m);
            for x in 0..UNIT {
                for y in 0..UNIT {
                    let s = &t.px[(x * UNIT + y) * 4..(x * UNIT + y) * 4 + 3];
                    let o = at(tx * UNIT + x, ty * UNIT + y);
                    out[o..o + 3].copy_from_slice(s);
                }
            }
        }
    }
    for o in world.objects.iter().flatten() {
        if o.removed {
            continue;
        }
        let (vx, vy) = (o.pos.0 - center.0 + 4, o.pos.1 - center.1 + 3);
        if !(0..VIEW_W as i32).contains(&vx) || !(0..VIEW_H as i32).contains(&vy) {
            continue;
        }
        let t = tex.get(texture_name(&o.kind), UNIT);
        draw_alpha(
            out,
            vx as usize * UNIT,
            vy as usize * UNIT,
            &t.px,
            UNIT,
            t.rgba,
        );
        tile_key[vx as usize * VIEW_H + vy as usize] = COVERED;
    }
    // Daylight (float64), then the sleeping tint: the package's IEEE operations in its order,
    // per pixel. By day no noise is drawn, so a pixel's result depends on its colour alone:
    // a tile no object covers is lit once per material and copied.
    let d = world.daylight;
    let light = Light::new(d, sleeping);
    if d < 0.5 {
        // Noise drawn x-major over (63, 49), as numpy fills `uniform(32, 127, (63, 49))`.
        let vig = vignette();
        let amount = 2.0 * (0.5 - d);
        for x in 0..LW {
            for y in 0..LH {
                let noise = world.rng.uniform(32.0, 127.0);
                let m = amount * vig[x * LH + y];
                let o = at(x, y);
                let c = [out[o], out[o + 1], out[o + 2]];
                let n0 = c.map(|v| trunc_u8((1.0 - m) * v as f64 + m * noise));
                out[o..o + 3].copy_from_slice(&light.pixel(c, n0));
            }
        }
    } else {
        // Tiles by material, row-major [y][x].
        let mut cache: [Option<[u8; UNIT * UNIT * 3]>; 14] = [None; 14];
        for tx in 0..VIEW_W {
            for ty in 0..VIEW_H {
                let key = tile_key[tx * VIEW_H + ty];
                if key == COVERED {
                    for y in ty * UNIT..ty * UNIT + UNIT {
                        for x in tx * UNIT..tx * UNIT + UNIT {
                            let o = at(x, y);
                            let c = [out[o], out[o + 1], out[o + 2]];
                            out[o..o + 3].copy_from_slice(&light.pixel(c, c));
                        }
                    }
                    continue;
                }
                let tile = cache[key as usize].get_or_insert_with(|| {
                    let mut t = [0u8; UNIT * UNIT * 3];
                    for y in 0..UNIT {
                        for x in 0..UNIT {
                            let o = at(tx * UNIT + x, ty * UNIT + y);
                            let c = [out[o], out[o + 1], out[o + 2]];
                            t[(y * UNIT + x) * 3..(y * UNIT + x) * 3 + 3]
                                .copy_from_slice(&light.pixel(c, c));
                        }
                    }
                    t
                });
                for y in 0..UNIT {
                    let o = at(tx * UNIT, ty * UNIT + y);
                    out[o..o + UNIT * 3].copy_from_slice(&tile[y * UNIT * 3..(y + 1) * UNIT * 3]);
                }
            }
        }
    }
    // Inventory (9×2 slots of 7 px) under the view, on black, untouched by daylight.
    for (index, &amount) in inventory.iter().enumerate() {
        if amount < 1 {
            continue;
        }
        let (ox, oy) = ((index % VIEW_W) * UNIT, LH + (index / VIEW_W) * UNIT);
        let icon = tex.get(data::ITEM_NAMES[index], 5);
        draw_alpha(out, ox, oy, &icon.px, 5, icon.rgba);
        let digit = tex.get(DIGITS[amount as usize], 4);
        draw_alpha(out, ox + 2, oy + 2, &digit.px, 4, digit.rgba);
    }
}

fn texture_name(kind: &Kind) -> &'static str {
    match kind {
        Kind::Player(p) => {
            if p.sleeping {
                "player-sleep"
            } else {
                match p.facing {
                    (-1, 0) => "player-left",
                    (1, 0) => "player-right",
                    (0, -1) => "player-up",
                    _ => "player-down",
                }
            }
        }
        Kind::Cow => "cow",
        Kind::Zombie { .. } => "zombie",
        Kind::Skeleton { .. } => "skeleton",
        Kind::Arrow { facing } => match facing {
            (-1, 0) => "arrow-left",
            (1, 0) => "arrow-right",
            (0, -1) => "arrow-up",
            _ => "arrow-down",
        },
        Kind::Plant { grown } => {
            if *grown > 300 {
                "plant-ripe"
            } else {
                "plant"
            }
        }
    }
}

const DIGITS: [&str; 10] = ["unknown", "1", "2", "3", "4", "5", "6", "7", "8", "9"];

/// `info["semantic"]`: material ids with objects drawn over them, [x][y].
pub fn semantic(world: &World, out: &mut [u8]) {
    out.copy_from_slice(&world.mat);
    for o in world.objects.iter().flatten() {
        if o.removed || !inside(o.pos) {
            continue;
        }
        out[(o.pos.0 * 64 + o.pos.1) as usize] = match o.kind {
            Kind::Player(_) => data::sem::PLAYER,
            Kind::Cow => data::sem::COW,
            Kind::Zombie { .. } => data::sem::ZOMBIE,
            Kind::Skeleton { .. } => data::sem::SKELETON,
            Kind::Arrow { .. } => data::sem::ARROW,
            Kind::Plant { .. } => data::sem::PLANT,
        };
    }
}
