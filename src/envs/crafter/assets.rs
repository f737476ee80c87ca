//! Crafter's textures, read at run time from the `crafter` package's `assets/` folder (MIT,
//! not committed here) and scaled with Pillow's NEAREST tables (spec crafter.md §1.5).
//!
//! Where the folder comes from, first found wins: an explicit path (`--crafter-assets`), the
//! `CRAFTER_ASSETS` environment variable, the `crafter` package of `python3` (or of the
//! project's `.venv`), then a one-time `pip download crafter==1.8.3` into
//! `$XDG_CACHE_HOME/emerald-wgpu` (or `~/.cache/emerald-wgpu`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

pub const ASSETS_ENV: &str = "CRAFTER_ASSETS";
const CRAFTER_VERSION: &str = "1.8.3";

/// Pillow NEAREST source indices for 16 → n pixels (accumulated in floating point there,
/// hence 7 and not 8 at index 3 of the 7-pixel table).
fn nearest(n: usize) -> &'static [usize] {
    match n {
        7 => &[1, 3, 5, 7, 10, 12, 14],
        5 => &[1, 4, 8, 11, 14],
        4 => &[2, 6, 10, 14],
        _ => &[],
    }
}

/// A texture scaled to n×n, [x][y] RGBA (alpha 255 for RGB files, which are copied, not blended).
pub struct Tex {
    pub px: Vec<u8>,
    pub rgba: bool,
}

pub struct Textures {
    /// Per name (in `NAMES` order), the 7-, 5- and 4-pixel versions.
    scaled: Vec<[Tex; 3]>,
    index: HashMap<&'static str, usize>,
    pub dir: PathBuf,
}

fn size_slot(n: usize) -> usize {
    match n {
        7 => 0,
        5 => 1,
        _ => 2,
    }
}

/// Index of `unknown` in `NAMES`.
const UNKNOWN: usize = 0;

/// Every texture the game draws (spec §1.5: 48 files). The first 13 are the materials in id
/// order, id 0 being `unknown`.
const NAMES: [&str; 48] = [
    "unknown",
    "water",
    "grass",
    "stone",
    "path",
    "sand",
    "tree",
    "lava",
    "coal",
    "iron",
    "diamond",
    "table",
    "furnace",
    "player-left",
    "player-right",
    "player-up",
    "player-down",
    "player-sleep",
    "cow",
    "zombie",
    "skeleton",
    "arrow-left",
    "arrow-right",
    "arrow-up",
    "arrow-down",
    "plant",
    "plant-ripe",
    "health",
    "food",
    "drink",
    "energy",
    "sapling",
    "wood",
    "wood_pickaxe",
    "stone_pickaxe",
    "iron_pickaxe",
    "wood_sword",
    "stone_sword",
    "iron_sword",
    "1",
    "2",
    "3",
    "4",
    "5",
    "6",
    "7",
    "8",
    "9",
];

fn decode_png(path: &Path) -> Result<(usize, usize, Vec<u8>, bool), String> {
    let file = std::fs::File::open(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = dec
        .read_info()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let (channels, rgba) = match info.color_type {
        png::ColorType::Rgba => (4, true),
        png::ColorType::Rgb => (3, false),
        png::ColorType::GrayscaleAlpha => (2, true),
        png::ColorType::Grayscale => (1, false),
        other => {
            return Err(format!(
                "{}: unsupported colour type {other:?}",
                path.display()
            ));
        }
    };
    let mut out = Vec::with_capacity(w * h * 4);
    for p in buf[..w * h * channels].chunks_exact(channels) {
        match channels {
            4 => out.extend_from_slice(p),
            3 => out.extend_from_slice(&[p[0], p[1], p[2], 255]),
            2 => out.extend_from_slice(&[p[0], p[0], p[0], p[1]]),
            _ => out.extend_from_slice(&[p[0], p[0], p[0], 255]),
        }
    }
    Ok((w, h, out, rgba))
}

impl Textures {
    /// Loads and scales every texture of `dir`.
    pub fn load(dir: &Path) -> Result<Textures, String> {
        let mut scaled = Vec::with_capacity(NAMES.len());
        let mut index = HashMap::new();
        for name in NAMES {
            let path = dir.join(format!("{name}.png"));
            let (w, h, px, rgba) = decode_png(&path)?;
            if (w, h) != (16, 16) {
                return Err(format!("{}: expected 16×16, found {w}×{h}", path.display()));
            }
            let sizes = [7usize, 5, 4].map(|n| {
                let t = nearest(n);
                let mut out = vec![0u8; n * n * 4];
                for x in 0..n {
                    for y in 0..n {
                        // [x][y] takes source column T[x], row T[y].
                        let s = (t[y] * 16 + t[x]) * 4;
                        out[(x * n + y) * 4..(x * n + y) * 4 + 4].copy_from_slice(&px[s..s + 4]);
                    }
                }
                Tex { px: out, rgba }
            });
            index.insert(name, scaled.len());
            scaled.push(sizes);
        }
        Ok(Textures {
            scaled,
            index,
            dir: dir.to_path_buf(),
        })
    }

    /// The texture `name` at n×n (n = 7, 5 or 4); unknown names draw `unknown`.
    pub fn get(&self, name: &str, n: usize) -> &Tex {
        let i = self.index.get(name).copied().unwrap_or(UNKNOWN);
        &self.scaled[i][size_slot(n)]
    }

    /// Material `id`'s 7-pixel tile (ids 0–12 are the first 13 names).
    pub fn material(&self, id: u8) -> &Tex {
        &self.scaled[(id as usize).min(12)][0]
    }

    /// Finds the assets folder (see the module docs) and loads it.
    pub fn find(explicit: Option<&Path>) -> Result<Textures, String> {
        let dir = find_assets(explicit)?;
        Textures::load(&dir)
    }
}

fn has_assets(d: &Path) -> bool {
    d.join("grass.png").is_file() && d.join("player-down.png").is_file()
}

fn python_assets(python: &str) -> Option<PathBuf> {
    let out = Command::new(python)
        .args([
            "-c",
            "import crafter, pathlib; print(pathlib.Path(crafter.__file__).parent / 'assets')",
        ])
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let p = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    has_assets(&p).then_some(p)
}

pub fn cache_dir() -> PathBuf {
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(std::env::temp_dir);
    base.join("emerald-wgpu")
        .join(format!("crafter-{CRAFTER_VERSION}"))
}

/// The assets folder, or an error listing everything that was tried.
pub fn find_assets(explicit: Option<&Path>) -> Result<PathBuf, String> {
    let mut tried = Vec::new();
    if let Some(d) = explicit {
        if has_assets(d) {
            return Ok(d.to_path_buf());
        }
        return Err(format!(
            "--crafter-assets {}: no Crafter textures there (expected grass.png, player-down.png, …)",
            d.display()
        ));
    }
    if let Some(d) = std::env::var_os(ASSETS_ENV) {
        let d = PathBuf::from(d);
        if has_assets(&d) {
            return Ok(d);
        }
        tried.push(format!("{ASSETS_ENV}={} (no textures there)", d.display()));
    } else {
        tried.push(format!("{ASSETS_ENV} (not set)"));
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    for py in [venv.to_string_lossy().to_string(), "python3".to_string()] {
        if let Some(d) = python_assets(&py) {
            return Ok(d);
        }
        tried.push(format!("`{py} -c 'import crafter'` (no crafter package)"));
    }
    let cache = cache_dir();
    let assets = cache.join("crafter").join("assets");
    if has_assets(&assets) {
        return Ok(assets);
    }
    match fetch_wheel(&cache) {
        Ok(()) if has_assets(&assets) => return Ok(assets),
        Ok(()) => tried.push(format!(
            "pip download into {} (no assets in the wheel)",
            cache.display()
        )),
        Err(e) => tried.push(format!(
            "pip download crafter=={CRAFTER_VERSION} into {} ({e})",
            cache.display()
        )),
    }
    Err(format!(
        "Crafter's textures were not found. Tried: {}. Fix: pass --crafter-assets DIR (the \
         `assets` folder of the crafter {CRAFTER_VERSION} package), set {ASSETS_ENV}, or \
         `pip install crafter=={CRAFTER_VERSION}`",
        tried.join("; ")
    ))
}

/// `pip download crafter==1.8.3 --no-deps` and unpack the wheel (a zip) with Python's zipfile.
fn fetch_wheel(cache: &Path) -> Result<(), String> {
    std::fs::create_dir_all(cache).map_err(|e| format!("creating {}: {e}", cache.display()))?;
    eprintln!(
        "fetching Crafter {CRAFTER_VERSION}'s textures once into {}",
        cache.display()
    );
    let status = Command::new("python3")
        .args([
            "-m",
            "pip",
            "download",
            "--quiet",
            "--no-deps",
            "--only-binary=:all:",
        ])
        .arg(format!("crafter=={CRAFTER_VERSION}"))
        .arg("-d")
        .arg(cache)
        .status()
        .map_err(|e| format!("running python3 -m pip: {e}"))?;
    if !status.success() {
        return Err(format!("pip exited with {status}"));
    }
    let wheel = std::fs::read_dir(cache)
        .map_err(|e| e.to_string())?
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "whl"))
        .ok_or("pip left no wheel")?;
    let status = Command::new("python3")
        .args(["-m", "zipfile", "-e"])
        .arg(&wheel)
        .arg(cache)
        .status()
        .map_err(|e| format!("unpacking {}: {e}", wheel.display()))?;
    if !status.success() {
        return Err(format!("unpacking {} failed", wheel.display()));
    }
    Ok(())
}
