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

/// One pixel through the daylight and sleep transforms: `c` the canvas colour, `n0` the
/// night-noised one (= c by day).
#[inline]
fn lit(c: [u8; 3], n0: [u8; 3], d: f64, sleeping: bool) -> [u8; 3] {
    const TINT: [f64; 3] = [0.0, 16.0, 64.0];
    let g = luma(n0);
    let mut out = [0f64; 3];
    for k in 0..3 {
        // Pillow's Color(0.4): g + 0.4·(v − g) in f32, truncated.
        let n1 = trunc_u8_f32(g as f32 + 0.4f32 * (n0[k] as i32 - g) as f32);
        let n2 = (1.0 - 0.5) * n1 as f64 + 0.5 * TINT[k];
        out[k] = d * c[k] as f64 + (1.0 - d) * n2;
    }
    if sleeping {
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

/// `_draw_alpha`: RGBA textures blend in f32; RGB ones are copied.
fn draw_alpha(
    canvas: &mut [u8],
    cw: usize,
    ox: usize,
    oy: usize,
    tex: &[u8],
    n: usize,
    rgba: bool,
) {
    for x in 0..n {
        for y in 0..n {
            let t = &tex[(x * n + y) * 4..(x * n + y) * 4 + 4];
            let c = &mut canvas[((ox + x) * cw + oy + y) * 3..((ox + x) * cw + oy + y) * 3 + 3];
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
    // Local view, [x][y] with y fastest, 63×49. `tile_key`: what each tile shows (its
    // material, 13 outside the map, COVERED once an object is drawn on it).
    let mut canvas = vec![127u8; LW * LH * 3];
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
                    let o = ((tx * UNIT + x) * LH + ty * UNIT + y) * 3;
                    canvas[o..o + 3].copy_from_slice(s);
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
        let name = match &o.kind {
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
        };
        let t = tex.get(name, UNIT);
        draw_alpha(
            &mut canvas,
            LH,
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
    const N: usize = LW * LH;
    let d = world.daylight;
    if d < 0.5 {
        let vig = vignette();
        let amount = 2.0 * (0.5 - d);
        for i in 0..N {
            let noise = world.rng.uniform(32.0, 127.0);
            let m = amount * vig[i];
            let px = &mut canvas[i * 3..i * 3 + 3];
            let c = [px[0], px[1], px[2]];
            let n0 = c.map(|v| trunc_u8((1.0 - m) * v as f64 + m * noise));
            px.copy_from_slice(&lit(c, n0, d, sleeping));
        }
    } else {
        let mut cache: [Option<[u8; UNIT * UNIT * 3]>; 14] = [None; 14];
        for tx in 0..VIEW_W {
            for ty in 0..VIEW_H {
                let key = tile_key[tx * VIEW_H + ty];
                if key == COVERED {
                    for x in tx * UNIT..tx * UNIT + UNIT {
                        for y in ty * UNIT..ty * UNIT + UNIT {
                            let px = &mut canvas[(x * LH + y) * 3..(x * LH + y) * 3 + 3];
                            let c = [px[0], px[1], px[2]];
                            px.copy_from_slice(&lit(c, c, d, sleeping));
                        }
                    }
                    continue;
                }
                let tile = cache[key as usize].get_or_insert_with(|| {
                    let mut t = [0u8; UNIT * UNIT * 3];
                    for x in 0..UNIT {
                        for y in 0..UNIT {
                            let o = ((tx * UNIT + x) * LH + ty * UNIT + y) * 3;
                            let c = [canvas[o], canvas[o + 1], canvas[o + 2]];
                            t[(x * UNIT + y) * 3..(x * UNIT + y) * 3 + 3]
                                .copy_from_slice(&lit(c, c, d, sleeping));
                        }
                    }
                    t
                });
                for x in 0..UNIT {
                    let o = ((tx * UNIT + x) * LH + ty * UNIT) * 3;
                    canvas[o..o + UNIT * 3]
                        .copy_from_slice(&tile[x * UNIT * 3..(x + 1) * UNIT * 3]);
                }
            }
        }
    }
    // Inventory (9×2 slots of 7 px) under the view.
    const IH: usize = 2 * UNIT;
    let mut items = vec![0u8; LW * IH * 3];
    for (index, &amount) in inventory.iter().enumerate() {
        if amount < 1 {
            continue;
        }
        let (sx, sy) = (index % VIEW_W, index / VIEW_W);
        let icon = tex.get(data::ITEM_NAMES[index], 5);
        draw_alpha(&mut items, IH, sx * UNIT, sy * UNIT, &icon.px, 5, icon.rgba);
        let digit = tex.get(DIGITS[amount as usize], 4);
        draw_alpha(
            &mut items,
            IH,
            sx * UNIT + 2,
            sy * UNIT + 2,
            &digit.px,
            4,
            digit.rgba,
        );
    }
    out.fill(0);
    for x in 0..LW {
        for y in 0..LH {
            for k in 0..3 {
                out[(y * SIZE + x) * 3 + k] = canvas[(x * LH + y) * 3 + k];
            }
        }
        for y in 0..IH {
            for k in 0..3 {
                out[((LH + y) * SIZE + x) * 3 + k] = items[(x * IH + y) * 3 + k];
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
