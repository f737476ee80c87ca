//! Choosing kernel variants on a device: the order of `variants` (forced, recorded, tuned,
//! rule), the one-time autotune and its cache.
//!
//! Autotune: the first time a family is needed on an adapter whose policy tunes, every
//! variant the adapter can run is timed on a few shapes of each class (the model's own:
//! the MaskGIT linears, the thin im2col GEMMs, the per-head products; an imagination query
//! step), the fastest per class is kept, and the choice is written to
//! `$EMERALD_CACHE_DIR` (default `$XDG_CACHE_HOME/emerald-wgpu`, else `~/.cache/emerald-wgpu`)
//! `/kernels.json`, keyed by the adapter, its driver and driver version, and a hash of the
//! kernel sources: a new driver or a new binary's kernels tune again.

use super::gpu::Gpu;
use super::ops;
use super::variants::{self, Choice, FAMILIES, Source};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

/// Environment variable: the directory of the autotune cache.
pub const CACHE_ENV: &str = "EMERALD_CACHE_DIR";

/// The directory of the autotune cache.
pub fn cache_dir() -> PathBuf {
    if let Some(d) = std::env::var_os(CACHE_ENV).filter(|v| !v.is_empty()) {
        return PathBuf::from(d);
    }
    std::env::var_os("XDG_CACHE_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(|| PathBuf::from(".cache"))
        .join("emerald-wgpu")
}

/// The autotune cache file.
pub fn cache_file() -> PathBuf {
    cache_dir().join("kernels.json")
}

/// One timing of the autotune.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Timing {
    pub family: String,
    pub class: String,
    pub variant: String,
    pub shape: String,
    pub seconds: f64,
}

/// What identifies an adapter for the cache.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq, Eq)]
pub struct AdapterKey {
    pub adapter: String,
    pub backend: String,
    pub vendor: u32,
    pub device: u32,
    pub driver: String,
    pub driver_info: String,
    /// FNV-1a of every kernel source and the variant table.
    pub kernels: String,
}

impl AdapterKey {
    pub fn of(info: &wgpu::AdapterInfo) -> AdapterKey {
        AdapterKey {
            adapter: info.name.clone(),
            backend: format!("{:?}", info.backend),
            vendor: info.vendor,
            device: info.device,
            driver: info.driver.clone(),
            driver_info: info.driver_info.clone(),
            kernels: kernels_hash(),
        }
    }
}

fn kernels_hash() -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for &b in bytes {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for (name, src) in super::kernels::SHADERS
        .iter()
        .chain(super::kernels::INCLUDES)
    {
        eat(name.as_bytes());
        eat(src.as_bytes());
    }
    for f in FAMILIES {
        for v in f.variants {
            eat(f.name.as_bytes());
            eat(v.name.as_bytes());
        }
    }
    format!("{h:016x}")
}

/// One adapter's tuned choices.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CacheEntry {
    pub key: AdapterKey,
    /// `family.class=variant,…`
    pub choices: String,
    pub timings: Vec<Timing>,
    /// Seconds the tuning took, per family.
    pub tuned_seconds: Vec<(String, f64)>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Cache {
    pub entries: Vec<CacheEntry>,
}

impl Cache {
    /// The cache file's contents; a missing or unreadable file is an empty cache (it is
    /// only a cache: the worst case is tuning again).
    pub fn load() -> Cache {
        std::fs::read_to_string(cache_file())
            .ok()
            .and_then(|t| serde_json::from_str(&t).ok())
            .unwrap_or_default()
    }

    pub fn entry(&self, key: &AdapterKey) -> Option<&CacheEntry> {
        self.entries.iter().find(|e| &e.key == key)
    }

    /// Writes the cache atomically (a temporary file renamed into place).
    pub fn save(&self) -> Result<()> {
        let dir = cache_dir();
        let io = |e: std::io::Error| {
            Error::Invalid(format!(
                "writing the kernel autotune cache in {}: {e} (set {CACHE_ENV} to a writable directory)",
                dir.display()
            ))
        };
        std::fs::create_dir_all(&dir).map_err(io)?;
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::Invalid(format!("autotune cache: {e}")))?;
        crate::files::write_atomic(&cache_file(), text.as_bytes()).map_err(io)
    }
}

impl Gpu {
    /// Why `family`'s `variant` cannot run on this adapter, or `None`.
    pub fn variant_unsupported(&self, family: &str, variant: &str) -> Option<String> {
        let v = variants::family(family)?
            .variants
            .iter()
            .find(|v| v.name == variant)?;
        let info = self.adapter_info();
        variants::unsupported(
            v,
            info.backend,
            self.limits(),
            self.features(),
            (info.subgroup_min_size, info.subgroup_max_size),
        )
    }

    fn runnable(&self, family: &str) -> Vec<&'static str> {
        variants::family(family)
            .map(|f| {
                f.variants
                    .iter()
                    .filter(|v| self.variant_unsupported(family, v.name).is_none())
                    .map(|v| v.name)
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Refuses forced variants (`EMERALD_KERNELS`) this adapter cannot run.
    pub(crate) fn check_forced(&self) -> Result<()> {
        for f in FAMILIES {
            for c in f.classes {
                let forced = self.0.selection.borrow().forced(f.name, c);
                if let Some(v) = forced {
                    self.set_choice(f.name, c, v, Source::Forced)?;
                }
            }
        }
        Ok(())
    }

    /// The variant of (family, class) on this device, decided once (see `variants`).
    pub fn variant(&self, family: &'static str, class: &'static str) -> Result<&'static str> {
        if let Some((v, _)) = self.0.selection.borrow().get(family, class) {
            return Ok(v);
        }
        let (forced, tunes, cpu) = {
            let s = self.0.selection.borrow();
            (s.forced(family, class), s.policy.tunes(), s.cpu)
        };
        if let Some(v) = forced {
            self.set_choice(family, class, v, Source::Forced)?;
            return Ok(v);
        }
        if tunes {
            self.tune_family(family, false)?;
            if let Some((v, _)) = self.0.selection.borrow().get(family, class) {
                return Ok(v);
            }
        }
        let ok = self.runnable(family);
        let v = variants::rule(family, class, cpu, |v| ok.contains(&v));
        self.set_choice(family, class, v, Source::Rule)?;
        Ok(v)
    }

    fn set_choice(
        &self,
        family: &'static str,
        class: &'static str,
        variant: &'static str,
        source: Source,
    ) -> Result<()> {
        if let Some(why) = self.variant_unsupported(family, variant) {
            return Err(Error::Invalid(format!(
                "kernel variant {family}={variant} ({source}) cannot run on {}: it {why}; \
                 choose another (`emerald-wgpu kernels` lists them)",
                self.adapter_info().name
            )));
        }
        self.0.selection.borrow_mut().set(
            Choice {
                family,
                class,
                variant,
            },
            source,
        );
        Ok(())
    }

    /// Forces variants from now on (`EMERALD_KERNELS`'s syntax), replacing earlier choices
    /// of the same (family, class): how tests run every variant on one device.
    pub fn force_kernels(&self, text: &str) -> Result<()> {
        for c in variants::parse_choices(text, "force_kernels")? {
            self.set_choice(c.family, c.class, c.variant, Source::Forced)?;
        }
        Ok(())
    }

    /// Every (family, class) decided now (tuning where the policy says), in the form runs
    /// record (`kernels` in config.toml).
    pub fn kernel_choices(&self) -> Result<String> {
        for f in FAMILIES {
            for c in f.classes {
                self.variant(f.name, c)?;
            }
        }
        Ok(variants::format_choices(
            &self
                .kernel_report()
                .into_iter()
                .map(|(c, _)| c)
                .collect::<Vec<_>>(),
        ))
    }

    /// Everything decided so far, to put back with `restore_kernel_choices`.
    pub(crate) fn kernel_choices_raw(&self) -> Vec<(Choice, Source)> {
        self.0.selection.borrow().decided.clone()
    }

    pub(crate) fn restore_kernel_choices(&self, decided: Vec<(Choice, Source)>) {
        self.0.selection.borrow_mut().decided = decided;
    }

    /// The decided choices with their sources, in `FAMILIES` order.
    pub fn kernel_report(&self) -> Vec<(Choice, Source)> {
        let s = self.0.selection.borrow();
        let mut out = Vec::new();
        for f in FAMILIES {
            for c in f.classes {
                if let Some((v, src)) = s.get(f.name, c) {
                    out.push((
                        Choice {
                            family: f.name,
                            class: c,
                            variant: v,
                        },
                        src,
                    ));
                }
            }
        }
        out
    }

    /// Applies a run's recorded choices (`kernels` of its config.toml), so a resumed run
    /// computes with the kernels it started with. `EMERALD_KERNELS` still wins; a recorded
    /// variant this adapter cannot run is left to the usual order. Returns what was not
    /// applied and why, for the caller to say.
    pub fn apply_recorded_kernels(&self, text: &str) -> Result<Vec<String>> {
        let mut notes = Vec::new();
        for c in variants::parse_recorded(text, "the run's recorded `kernels`")? {
            let forced = self.0.selection.borrow().forced(c.family, c.class);
            if let Some(f) = forced.filter(|f| *f != c.variant) {
                notes.push(format!(
                    "{}.{}: the run recorded {}, EMERALD_KERNELS forces {f}",
                    c.family, c.class, c.variant
                ));
                continue;
            }
            if let Some(why) = self.variant_unsupported(c.family, c.variant) {
                notes.push(format!(
                    "{}.{}: the run recorded {}, which this adapter cannot run ({why})",
                    c.family, c.class, c.variant
                ));
                continue;
            }
            self.set_choice(c.family, c.class, c.variant, Source::Recorded)?;
        }
        Ok(notes)
    }

    /// Tunes every family now, ignoring the cache, and writes the result into it.
    pub fn retune(&self) -> Result<Vec<Timing>> {
        let mut all = Vec::new();
        for f in FAMILIES {
            all.extend(self.tune_family(f.name, true)?);
        }
        Ok(all)
    }

    /// Decides every class of `family` from the cache or, when it has no entry for this
    /// adapter (or `fresh`), by timing; forced and recorded choices are kept.
    fn tune_family(&self, family: &'static str, fresh: bool) -> Result<Vec<Timing>> {
        let key = AdapterKey::of(self.adapter_info());
        let mut cache = Cache::load();
        let f = variants::family(family)
            .ok_or_else(|| Error::Invalid(format!("no kernel family `{family}`")))?;
        if !fresh {
            let cached = cache
                .entry(&key)
                .and_then(|e| variants::parse_choices(&e.choices, "the autotune cache").ok())
                .unwrap_or_default();
            let mine: Vec<&Choice> = cached.iter().filter(|c| c.family == family).collect();
            if mine.len() == f.classes.len()
                && mine
                    .iter()
                    .all(|c| self.variant_unsupported(c.family, c.variant).is_none())
            {
                for c in mine {
                    self.keep_or_set(c.family, c.class, c.variant)?;
                }
                return Ok(Vec::new());
            }
        }
        let cpu = self.0.selection.borrow().cpu;
        let mut runnable = self.runnable(family);
        // On a CPU adapter only the variants shaped for it (the rule's candidates per class).
        if cpu {
            runnable.retain(|v| {
                f.classes
                    .iter()
                    .any(|c| variants::candidates(family, c, true).contains(v))
            });
        }
        eprintln!(
            "tuning `{family}` kernels on {} (once per adapter and driver; cached in {}): \
             timing {} …",
            self.adapter_info().name,
            cache_file().display(),
            runnable.join(", ")
        );
        let t0 = Instant::now();
        // A family is first used wherever a model first needs it, often inside the
        // caller's open tape; the timings record and run tapes of their own.
        let timings = self.tape_aside(|| match family {
            "matmul" => tune_matmul(self, &runnable),
            "attention" => tune_attention(self, &runnable),
            "conv" => tune_conv(self, &runnable),
            "maskgit" => tune_maskgit(self, &runnable),
            "mha" => tune_mha(self, &runnable),
            _ => Ok(Vec::new()),
        })?;
        let secs = t0.elapsed().as_secs_f64();
        let mut picked = Vec::new();
        for class in f.classes {
            let v = pick_variant(family, class, cpu, &runnable, &timings);
            picked.push(Choice {
                family,
                class,
                variant: v,
            });
        }
        eprintln!(
            "tuned `{family}` in {secs:.1} s: {}",
            picked
                .iter()
                .map(|c| format!("{}={}", c.class, c.variant))
                .collect::<Vec<_>>()
                .join(", ")
        );
        for c in &picked {
            self.keep_or_set(c.family, c.class, c.variant)?;
        }
        // Merge into this adapter's entry.
        let mut entry = cache.entry(&key).cloned().unwrap_or(CacheEntry {
            key: key.clone(),
            choices: String::new(),
            timings: Vec::new(),
            tuned_seconds: Vec::new(),
        });
        let mut choices =
            variants::parse_choices(&entry.choices, "the autotune cache").unwrap_or_default();
        choices.retain(|c| c.family != family);
        choices.extend(picked);
        entry.choices = variants::format_choices(&choices);
        entry.timings.retain(|t| t.family != family);
        entry.timings.extend(timings.iter().cloned());
        entry.tuned_seconds.retain(|(f, _)| f != family);
        entry.tuned_seconds.push((family.to_string(), secs));
        cache.entries.retain(|e| e.key != key);
        cache.entries.push(entry);
        if let Err(e) = cache.save() {
            eprintln!("warning: {e}; the choice holds for this process only");
        }
        Ok(timings)
    }

    /// Sets a tuned choice unless a forced or recorded one already holds.
    fn keep_or_set(
        &self,
        family: &'static str,
        class: &'static str,
        variant: &'static str,
    ) -> Result<()> {
        let (held, forced) = {
            let s = self.0.selection.borrow();
            (s.get(family, class), s.forced(family, class))
        };
        match (held, forced) {
            (Some((_, Source::Forced | Source::Recorded)), _) => Ok(()),
            (_, Some(f)) => self.set_choice(family, class, f, Source::Forced),
            _ => self.set_choice(family, class, variant, Source::Tuned),
        }
    }
}

/// The tuned variant of (family, class): the one with the least total time over the class's
/// shapes among those timed (on a CPU adapter, the rule's candidates), except that on a CPU
/// adapter the rule's own variant stays unless another is faster than `RULE_MARGIN` of its
/// time: the rule was chosen by whole updates (BENCHMARKS.md) and a product timed alone
/// misses what a variant does around it (its extra dispatches, the caches it leaves), so it
/// must not flip on the noise of one machine-minute (±40 % between runs here, issue 43).
fn pick_variant(
    family: &'static str,
    class: &'static str,
    cpu: bool,
    runnable: &[&'static str],
    timings: &[Timing],
) -> &'static str {
    let total_of = |v: &str| -> f64 {
        timings
            .iter()
            .filter(|t| t.family == family && t.class == class && t.variant == v)
            .map(|t| t.seconds)
            .sum()
    };
    let shaped = |v: &str| !cpu || variants::candidates(family, class, true).contains(&v);
    let mut best: Option<(&'static str, f64)> = None;
    for &v in runnable.iter().filter(|v| shaped(v)) {
        let total = total_of(v);
        if total > 0.0 && best.is_none_or(|(_, b)| total < b) {
            best = Some((v, total));
        }
    }
    let rule = variants::rule(family, class, cpu, |v| runnable.contains(&v));
    let rule_total = total_of(rule);
    match best {
        Some((v, t)) if !cpu || rule_total <= 0.0 || t < RULE_MARGIN * rule_total => v,
        _ => rule,
    }
}

/// On a CPU adapter, how much faster than the rule's variant (its total time over the class's
/// shapes) a tuned one must be to replace it.
const RULE_MARGIN: f64 = 0.85;

/// Runs of `run` recorded back to back per timed submission: in an update a product is one
/// of many dispatches in one pass, never submitted and waited alone, and on lavapipe the wait
/// (0.1-0.2 ms) is larger than a small product (issue 43).
const RUNS_PER_WAIT: usize = 4;

/// Least wall time of one `run` over a few timed submissions of `RUNS_PER_WAIT` runs each,
/// within about a quarter of a second, after one untimed run (pipeline compilation, buffers).
fn time_it(gpu: &Gpu, mut run: impl FnMut() -> Result<()>) -> Result<f64> {
    run()?;
    gpu.finish()?;
    let mut best = f64::INFINITY;
    let start = Instant::now();
    for _ in 0..5 {
        let t0 = Instant::now();
        for _ in 0..RUNS_PER_WAIT {
            run()?;
        }
        gpu.finish()?;
        best = best.min(t0.elapsed().as_secs_f64() / RUNS_PER_WAIT as f64);
        if start.elapsed().as_secs_f64() > 0.25 {
            break;
        }
    }
    Ok(best)
}

/// The shapes each `matmul` class is tuned on: (label, M, K, N, B transposed).
pub const MATMUL_TUNE_SHAPES: &[(&str, &str, usize, usize, usize, bool)] = &[
    ("small", "per-head scores 16×64·64×16ᵀ ×8", 16, 64, 16, true),
    ("small", "head MLP 16×256·256×32", 16, 256, 32, false),
    (
        "thin",
        "im2col of the first conv 4096×48·48×32",
        4096,
        48,
        32,
        false,
    ),
    (
        "thin",
        "latent → tokens 32×512·512×512",
        32,
        512,
        512,
        false,
    ),
    (
        "large",
        "qkv of 64 imagined starts 64×512·512×1536",
        64,
        512,
        1536,
        false,
    ),
    (
        "large",
        "small-preset qkv 64×128·128×384",
        64,
        128,
        384,
        false,
    ),
    (
        "big",
        "MaskGIT linear 1024×256·256×768",
        1024,
        256,
        768,
        false,
    ),
    (
        "big",
        "backward-shaped 512×512·(512×512)ᵀ",
        512,
        512,
        512,
        true,
    ),
];

fn tune_matmul(gpu: &Gpu, runnable: &[&'static str]) -> Result<Vec<Timing>> {
    let mut out = Vec::new();
    for &(class, label, m, k, n, tb) in MATMUL_TUNE_SHAPES {
        let a = ops::uniform(gpu, &[m, k], 7, 1)?;
        let b = if tb {
            ops::uniform(gpu, &[n, k], 7, 2)?
        } else {
            ops::uniform(gpu, &[k, n], 7, 2)?
        };
        // B a parameter, timed in one half-precision scope: `tiled_f16` as imagination runs
        // it (the weight's f16 copy made by the untimed first run, then reused).
        let b = b.into_leaf();
        for &v in runnable {
            let s = gpu.half_precision(|| {
                time_it(gpu, || {
                    gpu.no_grad(|| ops::matmul::mm_variant(&a, &b, false, tb, Some(v)))
                        .map(drop)
                })
            })?;
            out.push(Timing {
                family: "matmul".into(),
                class: class.into(),
                variant: v.into(),
                shape: label.into(),
                seconds: s,
            });
        }
    }
    Ok(out)
}

/// A convolution forward and backward (input and weight gradients) per variant: the
/// encoder's first and last convolutions and the decoder's last transposed one, 16 frames.
fn tune_conv(gpu: &Gpu, runnable: &[&'static str]) -> Result<Vec<Timing>> {
    let mut out = Vec::new();
    // (label, H, Cin, Cout, transposed)
    for (label, h, cin, cout, transposed) in [
        ("conv 64×64×3 → 32×32×32 k4 s2", 64, 3, 32, false),
        ("conv 8×8×128 → 4×4×256 k4 s2", 8, 128, 256, false),
        ("convT 32×32×32 → 64×64×3 k4 s2", 32, 32, 3, true),
    ] {
        let x = ops::uniform(gpu, &[16, h, h, cin], 11, 1)?.into_leaf();
        let w = ops::uniform(gpu, &[4, 4, cin, cout], 11, 2)?.into_leaf();
        for &v in runnable {
            let secs = time_it(gpu, || {
                let tape = gpu.tape()?;
                let y = if transposed {
                    ops::conv2d::conv_transpose2d_variant(&x, &w, None, [4, 2, 1], v)?
                } else {
                    ops::conv2d::conv2d_variant(&x, &w, None, ops::ConvSpec::new(4, 2, 1), v)?
                };
                tape.backward(&ops::sum_all(&y)?)
            })?;
            out.push(Timing {
                family: "conv".into(),
                class: "all".into(),
                variant: v.into(),
                shape: label.into(),
                seconds: secs,
            });
        }
    }
    Ok(out)
}

fn tune_attention(gpu: &Gpu, runnable: &[&'static str]) -> Result<Vec<Timing>> {
    let mut out = Vec::new();
    // An imagination query step (starts, 1 query, 64 cached keys + 1) and a training
    // segment (16 × 64 queries over 64 memory keys + the segment), paper widths.
    for (label, b, t, s) in [
        ("imagination step, 256 starts", 256, 1, 65),
        ("training segment 16×64", 16, 64, 128),
    ] {
        let hd = 512;
        let q = ops::uniform(gpu, &[b, t, hd], 9, 1)?;
        let kv = ops::uniform(gpu, &[b, s, hd], 9, 2)?;
        let pos = ops::uniform(gpu, &[s, hd], 9, 3)?;
        let u = ops::uniform(gpu, &[hd], 9, 4)?;
        let flags = gpu.zeros(&[b, s])?;
        let cfg = ops::RelAttention {
            heads: 8,
            context: 64,
            shifted: t == 1,
            dropout: 0.0,
            seed: 0,
            stream: 0,
        };
        for &v in runnable {
            let secs = time_it(gpu, || {
                gpu.no_grad(|| {
                    ops::rel_pos_attention::rel_pos_attention_variant(
                        &q, &kv, &kv, &pos, &u, &u, &flags, &cfg, v, 0,
                    )
                })
                .map(drop)
            })?;
            out.push(Timing {
                family: "attention".into(),
                class: "all".into(),
                variant: v.into(),
                shape: label.into(),
                seconds: secs,
            });
        }
    }
    Ok(out)
}

fn tune_maskgit(gpu: &Gpu, runnable: &[&'static str]) -> Result<Vec<Timing>> {
    let mut out = Vec::new();
    // (samples, tokens): imagination's selections of the learn preset (64 starts of a 4×4×4
    // latent) and of the paper's (starts of 4×4×32 tokens).
    for (samples, len) in [(64, 64), (256, 64), (64, 512), (256, 512)] {
        let conf = ops::uniform(gpu, &[samples, len], 12, 1)?;
        let class = ops::maskgit::select_class(len);
        for &v in runnable {
            let secs = time_it(gpu, || {
                gpu.no_grad(|| {
                    ops::maskgit::maskgit_select_variant(&conf, ops::Count::Fixed(len / 2), v)
                })
                .map(drop)
            })?;
            out.push(Timing {
                family: "maskgit".into(),
                class: class.into(),
                variant: v.into(),
                shape: format!("{samples} samples × {len} tokens"),
                seconds: secs,
            });
        }
    }
    Ok(out)
}

fn tune_mha(gpu: &Gpu, runnable: &[&'static str]) -> Result<Vec<Timing>> {
    let mut out = Vec::new();
    // MaskGIT's attention over 16 positions: the learn preset's 64 starts of 2 heads of 4,
    // and the paper's 256 starts of 8 heads of 32.
    for (b, heads, d) in [(64, 2, 4), (256, 8, 32)] {
        let shape = [b, 16, heads * d];
        let q = ops::uniform(gpu, &shape, 13, 1)?;
        let kv = ops::uniform(gpu, &shape, 13, 2)?;
        for &v in runnable {
            let secs = time_it(gpu, || {
                gpu.no_grad(|| -> Result<()> {
                    if ops::heads::mha_variant(&q, &kv, &kv, heads, v)?.is_none() {
                        ops::heads::mha_products(&q, &kv, &kv, heads, 0.0, 0, 0)?;
                    }
                    Ok(())
                })
            })?;
            out.push(Timing {
                family: "mha".into(),
                class: "all".into(),
                variant: v.into(),
                shape: format!("{b} × 16 tokens, {heads} heads of {d}"),
                seconds: secs,
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cpu_adapter_keeps_the_rule_unless_another_variant_is_clearly_faster() {
        let t = |variant: &str, seconds: f64| Timing {
            family: "matmul".into(),
            class: "big".into(),
            variant: variant.into(),
            shape: "s".into(),
            seconds,
        };
        let runnable = ["packed", "shuffle", "fast", "general"];
        // The rule's is `packed`; shuffle 10 % faster: noise, the rule stays.
        let close = [t("packed", 1.0), t("shuffle", 0.9), t("fast", 2.0)];
        assert_eq!(
            pick_variant("matmul", "big", true, &runnable, &close),
            "packed"
        );
        // 20 % faster: shuffle.
        let clear = [t("packed", 1.0), t("shuffle", 0.8), t("fast", 2.0)];
        assert_eq!(
            pick_variant("matmul", "big", true, &runnable, &clear),
            "shuffle"
        );
        // A GPU takes the fastest as timed.
        let gpu = ["general", "tiled_vec4"];
        let times = [t("general", 1.0), t("tiled_vec4", 0.95)];
        assert_eq!(
            pick_variant("matmul", "big", false, &gpu, &times),
            "tiled_vec4"
        );
    }

    #[test]
    fn the_cache_key_changes_with_the_driver_version() {
        let mut info = wgpu::AdapterInfo::new(wgpu::DeviceType::DiscreteGpu, wgpu::Backend::Vulkan);
        info.name = "card".into();
        info.driver = "drv".into();
        info.driver_info = "1.0".into();
        let k1 = AdapterKey::of(&info);
        let cache = Cache {
            entries: vec![CacheEntry {
                key: k1.clone(),
                choices: "matmul=tiled".into(),
                timings: Vec::new(),
                tuned_seconds: Vec::new(),
            }],
        };
        assert!(cache.entry(&k1).is_some());
        info.driver_info = "1.1".into();
        assert!(cache.entry(&AdapterKey::of(&info)).is_none());
    }
}
