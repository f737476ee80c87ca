//! Batched matmul with either operand transposed, and the Linear layer (`linear`): the
//! variants of engine/variants.rs in `shaders/matmul.wgsl` (general, fast, tiled,
//! tiled_vec4), `shaders/matmul_shuffle.wgsl` (shuffle, packed, for llvmpipe's 8-lane SIMD
//! groups) and `shaders/matmul_pack.wgsl` (packed's operand tiles).

use super::same_gpu;
use crate::engine::gpu::Binding;
use crate::engine::params::Params;
use crate::engine::pool::GpuBuffer;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// Below this many multiply-adds the general kernel is used: the fast one's 64×64 tile
/// wastes most of its work on small outputs.
const FAST_MIN_MACS: usize = 1 << 15;

/// Longest K one dispatch takes: the general kernel loops K times (plus its unrolled inner
/// loops) within lavapipe's 65535 loop iterations per invocation.
const MAX_K: usize = 8192;

struct Dims {
    batch_a: Vec<usize>,
    batch_b: Vec<usize>,
    m: usize,
    k: usize,
    n: usize,
}

fn dims(a: &Tensor, b: &Tensor, ta: bool, tb: bool) -> Result<Dims> {
    let (ra, rb) = (a.rank(), b.rank());
    if ra < 2 || rb < 2 {
        return Err(Error::Shape(format!(
            "matmul: `{}` {:?} and `{}` {:?} must both have rank ≥ 2 (reshape a vector to [1, n] or [n, 1])",
            a.name(),
            a.shape(),
            b.name(),
            b.shape()
        )));
    }
    let (am, ak) = (a.shape()[ra - 2], a.shape()[ra - 1]);
    let (bk, bn) = (b.shape()[rb - 2], b.shape()[rb - 1]);
    let (m, k) = if ta { (ak, am) } else { (am, ak) };
    let (k2, n) = if tb { (bn, bk) } else { (bk, bn) };
    let batch_a = a.shape()[..ra - 2].to_vec();
    let batch_b = b.shape()[..rb - 2].to_vec();
    let batch_ok = batch_a.is_empty() || batch_b.is_empty() || batch_a == batch_b;
    if k != k2 || !batch_ok {
        return Err(Error::Shape(format!(
            "matmul: `{}` {:?}{} · `{}` {:?}{}: inner dimensions {k} and {k2} must agree, and \
             batch dimensions must be equal or absent on one side",
            a.name(),
            a.shape(),
            if ta { "ᵀ" } else { "" },
            b.name(),
            b.shape(),
            if tb { "ᵀ" } else { "" },
        )));
    }
    Ok(Dims {
        batch_a,
        batch_b,
        m,
        k,
        n,
    })
}

/// The `matmul` shape class (engine/variants.rs) of a product of `batch` (M, K)·(K, N).
pub fn shape_class(batch: usize, m: usize, k: usize, n: usize) -> &'static str {
    if batch * m * n * k < 1 << 18 || m < 16 || n < 16 {
        "small"
    } else if m < 64 || n < 64 {
        "thin"
    } else if m >= BIG_SIDE && n >= BIG_SIDE && k >= BIG_K && batch * m * n * k >= BIG_MACS {
        "big"
    } else {
        "large"
    }
}

/// The `big` class's bounds: M and N at least 128, K at least 32, 2^23 multiply-adds.
/// Measured on lavapipe (examples/matmul_variants, BENCHMARKS.md issue 25): `packed` is
/// 1.3× `shuffle` at 1024×64·64×192, 1.6× at 128×512·512×512, 1.9–2.2× on the
/// convolutions' GEMMs and 2.6–3.3× on the paper model's transformer and MaskGIT products,
/// but only 0.94–1.08× with 64 rows (qkv of 64 imagined starts, the small preset's
/// B 4 × T 16 rows), where its extra dispatches and unfused bias cost what it gains.
const BIG_SIDE: usize = 128;
const BIG_K: usize = 32;
const BIG_MACS: usize = 1 << 23;

/// C = op(A)·op(B) with no tape; output (batch…, M, N), with the device's `matmul` variant
/// for the shape class.
/// Always f32: backward products call it (training stays f32, engine/half.rs).
fn mm_raw(a: &Tensor, b: &Tensor, ta: bool, tb: bool) -> Result<Tensor> {
    Ok(mm_inner(a, b, ta, tb, None, None, false, false)?.0)
}

/// `mm_raw` with a named `matmul` variant (`None`: the device's choice); tuning times each.
/// Inside a half-precision scope an unrecorded product may use f16 (`tiled_f16`).
pub(crate) fn mm_variant(
    a: &Tensor,
    b: &Tensor,
    ta: bool,
    tb: bool,
    variant: Option<&'static str>,
) -> Result<Tensor> {
    Ok(mm_inner(a, b, ta, tb, variant, None, false, half_ok(&[a, b]))?.0)
}

/// Whether a product of `inputs` may take f16 operands: inside `Gpu::half_precision` and
/// not recorded (no gradient flows through it).
fn half_ok(inputs: &[&Tensor]) -> bool {
    inputs
        .first()
        .is_some_and(|t| t.gpu().half_active() && !t.gpu().wants_grad(inputs))
}

/// `mm_variant` that adds `bias` (N) to every row in the kernel's store where the variant
/// can (`shuffle`), then with `relu` takes max(·, 0) there too; the flag says whether it
/// did (else the caller adds the bias and applies the ReLU). `half`: the caller's
/// `half_ok` — f16 operands where the variant is `tiled_f16`.
#[allow(clippy::too_many_arguments)]
fn mm_inner(
    a: &Tensor,
    b: &Tensor,
    ta: bool,
    tb: bool,
    variant: Option<&'static str>,
    bias: Option<&Tensor>,
    relu: bool,
    half: bool,
) -> Result<(Tensor, bool)> {
    let d = dims(a, b, ta, tb)?;
    let (m, k, n) = (d.m, d.k, d.n);
    // A weight shared over the batch with A untransposed: fold the batch into M (one GEMM).
    if d.batch_b.is_empty() && !d.batch_a.is_empty() && !ta {
        let rows: usize = d.batch_a.iter().product::<usize>() * m;
        let a2 = super::reshape(&a.detach(), &[rows, k])?;
        let (c, fused) = mm_inner(&a2, b, false, tb, variant, bias, relu, half)?;
        let mut out = d.batch_a.clone();
        out.extend([m, n]);
        return Ok((super::reshape(&c, &out)?, fused));
    }
    let batch_dims = if d.batch_a.is_empty() {
        &d.batch_b
    } else {
        &d.batch_a
    };
    let batch: usize = batch_dims.iter().product();
    if batch > 65535 {
        return Err(Error::Shape(format!(
            "matmul: batch of {batch} matrices is above the 65535 one dispatch can take; \
             fold the batch into rows or split it"
        )));
    }
    let mut out = batch_dims.clone();
    out.extend([m, n]);
    let gpu = a.gpu();
    let c = gpu.empty("matmul", &out, false)?;
    if m == 0 || n == 0 {
        return Ok((c, false));
    }
    if k == 0 {
        super::fill_into(&c, 0.0)?;
        return Ok((c, false));
    }
    if k > MAX_K {
        // Split K: C = Σ_j op(A)[:, K_j] · op(B)[K_j, :] (see the loop limit in the shader).
        let (ka, kb) = (
            if ta { a.rank() - 2 } else { a.rank() - 1 },
            if tb { b.rank() - 1 } else { b.rank() - 2 },
        );
        let mut acc: Option<Tensor> = None;
        let mut start = 0;
        while start < k {
            let len = MAX_K.min(k - start);
            let ap = super::slice(&a.detach(), ka, start, len)?;
            let bp = super::slice(&b.detach(), kb, start, len)?;
            let part = mm_inner(&ap, &bp, ta, tb, variant, None, false, half)?.0;
            acc = Some(match acc {
                None => part,
                Some(c) => super::add(&c, &part)?,
            });
            start += len;
        }
        return Ok((
            acc.ok_or_else(|| Error::Shape("matmul: empty K".into()))?,
            false,
        ));
    }
    let mut variant = match variant {
        Some(v) => v,
        None => gpu.variant("matmul", shape_class(batch, m, k, n))?,
    };
    let a_sb = if d.batch_a.is_empty() { 0 } else { m * k };
    let b_sb = if d.batch_b.is_empty() { 0 } else { k * n };
    let (a_sm, a_sk) = if ta { (1, m) } else { (k, 1) };
    let (b_sk, b_sn) = if tb { (1, k) } else { (n, 1) };
    let strided = Strided {
        m,
        n,
        k,
        batch,
        off_a: a.off(),
        off_b: b.off(),
        off_c: c.off(),
        a_sb,
        a_sm,
        a_sk,
        b_sb,
        b_sk,
        b_sn,
        ..Strided::plain(m, n)
    };
    if variant == "packed" && packed(&strided, a, b, &c)? {
        return Ok((c, false));
    }
    if variant == "tiled_f16" {
        if half {
            tiled_f16(&strided, a, b, &c)?;
            return Ok((c, false));
        }
        // f32 everywhere else: tiled_vec4's kernels, or general's where the adapter lacks them.
        variant = match gpu.variant_unsupported("matmul", "tiled_vec4") {
            None => "tiled_vec4",
            Some(_) => "general",
        };
    }
    if variant == "shuffle" || variant == "packed" {
        let bias = bias.filter(|t| t.shape() == [n] && batch == 1);
        shuffle(&strided, a, b, &c, bias, relu && bias.is_some())?;
        return Ok((c, bias.is_some()));
    }
    // vec4 loads: A rows along K and B along N (or K when transposed) in whole quads.
    let vec4_ok = k % 4 == 0 && (tb || n % 4 == 0) && b.off().is_multiple_of(4);
    let fast_ok = vec4_ok && m * n * k >= FAST_MIN_MACS && m >= 16 && n >= 16;
    let vec4_entry = match variant {
        "fast" if fast_ok => Some(("matmul_fast", 64)),
        "tiled_vec4" if vec4_ok => Some(("matmul_tiled_vec4", 64)),
        _ => None,
    };
    if let Some((entry, tile)) = vec4_entry {
        // The vec4 kernels want A rows contiguous along K: transpose a transposed A first
        // (O(MK) next to the O(MNK) product).
        let a_c = if ta {
            let r = a.rank();
            let mut perm: Vec<usize> = (0..r).collect();
            perm.swap(r - 1, r - 2);
            gpu.no_grad(|| super::permute(&a.detach(), &perm))?
        } else {
            a.clone()
        };
        if a_c.off() % 4 == 0 {
            let (b_sk, b_sn) = if tb { (1, k) } else { (n, 1) };
            let p = Params::new()
                .u(m)
                .u(n)
                .u(k)
                .u(batch)
                .u(a_c.off())
                .u(b.off())
                .u(c.off())
                .u(a_sb)
                .u(k)
                .u(1)
                .u(b_sb)
                .u(b_sk)
                .u(b_sn);
            let groups = [
                n.div_ceil(tile) as u32,
                m.div_ceil(tile) as u32,
                batch as u32,
            ];
            gpu.dispatch(
                "matmul",
                entry,
                &[("BT", if tb { 1.0 } else { 0.0 })],
                &[a_c.buf(), b.buf(), c.buf()],
                &p,
                groups,
            )?;
            return Ok((c, false));
        }
    }
    let (entry, tile) = match variant {
        "tiled" | "tiled_vec4" => ("matmul_tiled", 64),
        "general" | "fast" => ("matmul_general", 32),
        v => {
            return Err(Error::Invalid(format!(
                "matmul: no variant `{v}` (general, fast, tiled, tiled_vec4, shuffle, packed)"
            )));
        }
    };
    let groups = [
        n.div_ceil(tile) as u32,
        m.div_ceil(tile) as u32,
        batch as u32,
    ];
    gpu.dispatch(
        "matmul",
        entry,
        &[],
        &[a.buf(), b.buf(), c.buf()],
        &strided.params(),
        groups,
    )?;
    Ok((c, false))
}

/// Products at most this wide take `shuffle`'s (and `implicit`'s) one-column-per-lane
/// kernels, `_n1`: bit for bit the 4-column ones, without 24 of every 32 columns computed
/// and thrown away.
pub(crate) const NARROW_N: usize = 8;

/// Records `matmul_shuffle` for `s` (+ `bias` (N) in the store when given, then max(·, 0)
/// with `relu`).
fn shuffle(
    s: &Strided,
    a: &Tensor,
    b: &Tensor,
    c: &Tensor,
    bias: Option<&Tensor>,
    relu: bool,
) -> Result<()> {
    let wgy = s.m.div_ceil(SHUFFLE_ROWS).next_power_of_two().min(4);
    // Without a bias the binding still needs a buffer: A's (read-only, like the bias).
    let (bias_buf, bias_off) = bias.map_or((a.buf(), 0), |t| (t.buf(), t.off()));
    let quads = |xs: &[usize]| xs.iter().all(|x| x % 4 == 0);
    // B's rows as vec4s when its columns are contiguous quads; a transposed B's along K.
    let b4 = s.b_sn == 1 && quads(&[s.n, s.off_b, s.b_sb, s.b_sb1, s.b_sk]);
    let bt4 = s.b_sk == 1 && quads(&[s.k, s.off_b, s.b_sb, s.b_sb1, s.b_sn]);
    let narrow = s.n <= NARROW_N;
    let entry = if narrow {
        "matmul_shuffle_n1"
    } else if b4 {
        "matmul_shuffle_b4"
    } else if bt4 {
        "matmul_shuffle_bt4"
    } else {
        "matmul_shuffle"
    };
    let groups = [
        s.n.div_ceil(if narrow { 8 } else { 32 }) as u32,
        s.m.div_ceil(SHUFFLE_ROWS * wgy) as u32,
        s.batch as u32,
    ];
    let p = s.shuffle_params(bias_off);
    let mut consts = vec![
        ("WGY", wgy as f64),
        ("BIAS", f64::from(u8::from(bias.is_some()))),
    ];
    // Only a fused ReLU names RELU: the other pipelines keep their keys.
    if relu {
        consts.push(("RELU", 1.0));
    }
    a.gpu().dispatch(
        "matmul_shuffle",
        entry,
        &consts,
        &[a.buf(), b.buf(), c.buf(), bias_buf],
        &p,
        groups,
    )
}

/// Multi-head attention's two products without permuting heads, when the device's matmul
/// for them is `shuffle` and no tape records: q, k, v (B, T|S, H·D) are read in place and
/// the output written as (B, T, H·D). `None` (nothing recorded) otherwise.
pub(crate) fn heads_in_place(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    heads: usize,
    probs: impl FnOnce(&Tensor) -> Result<Tensor>,
) -> Result<Option<Tensor>> {
    let gpu = q.gpu();
    let (b, t, hd) = (q.shape()[0], q.shape()[1], q.shape()[2]);
    let s = k.shape()[1];
    let d = hd / heads;
    let nb = b * heads;
    let shuffle_for = |m, kk, n| -> Result<bool> {
        Ok(gpu.variant("matmul", shape_class(nb, m, kk, n))? == "shuffle")
    };
    if gpu.wants_grad(&[q, k, v]) || !shuffle_for(t, d, s)? || !shuffle_for(t, s, d)? {
        return Ok(None);
    }
    // scores (B, H, T, S) = q_h · k_hᵀ
    let scores = gpu.empty("attention scores", &[b, heads, t, s], false)?;
    let sq = Strided {
        k: d,
        batch: nb,
        off_a: q.off(),
        off_b: k.off(),
        off_c: scores.off(),
        a_sb: t * hd,
        a_sm: hd,
        a_sk: 1,
        b_sb: s * hd,
        b_sk: 1,
        b_sn: hd,
        nb1: heads,
        a_sb1: d,
        b_sb1: d,
        c_sb0: heads * t * s,
        c_sb1: t * s,
        ..Strided::plain(t, s)
    };
    shuffle(&sq, q, k, &scores, None, false)?;
    let a = probs(&scores)?; // (B, H, T, S), contiguous
    // out (B, T, H·D): head h's columns h·D.. of each row
    let out = gpu.empty("attention", &[b, t, hd], false)?;
    let so = Strided {
        k: s,
        batch: nb,
        off_a: a.off(),
        off_b: v.off(),
        off_c: out.off(),
        a_sb: heads * t * s,
        a_sm: s,
        a_sk: 1,
        b_sb: s * hd,
        b_sk: hd,
        b_sn: 1,
        nb1: heads,
        a_sb1: t * s,
        b_sb1: d,
        c_sb0: t * hd,
        c_sb1: d,
        c_sm: hd,
        ..Strided::plain(t, d)
    };
    shuffle(&so, &a, v, &out, None, false)?;
    Ok(Some(out))
}

/// Rows of C per lane in `matmul_shuffle.wgsl` (its `R`).
pub(super) const SHUFFLE_ROWS: usize = 32;
/// f32 values in one uniform tile of `matmul_packed` (64 KiB).
const TILE: usize = 16384;
/// K tiles one `matmul_packed` dispatch binds.
const PACKED_KB: usize = 4;

/// One product's shape and element strides, as the `Mm` block of the matmul kernels:
/// C[b][i][j] = Σ_k A[off_a + b·a_sb + i·a_sm + k·a_sk] · B[off_b + b·b_sb + k·b_sk + j·b_sn].
pub(super) struct Strided {
    pub(super) m: usize,
    pub(super) n: usize,
    pub(super) k: usize,
    pub(super) batch: usize,
    pub(super) off_a: usize,
    pub(super) off_b: usize,
    pub(super) off_c: usize,
    pub(super) a_sb: usize,
    pub(super) a_sm: usize,
    pub(super) a_sk: usize,
    pub(super) b_sb: usize,
    pub(super) b_sk: usize,
    pub(super) b_sn: usize,
    /// `shuffle` only: the batch as (batch / nb1, batch % nb1) with second strides, and C's
    /// strides (see `matmul_shuffle.wgsl`).
    pub(super) nb1: usize,
    pub(super) a_sb1: usize,
    pub(super) b_sb1: usize,
    pub(super) c_sb0: usize,
    pub(super) c_sb1: usize,
    pub(super) c_sm: usize,
    /// `shuffle` only: the bias of batch element z at `off_bias + (z / nb1)·bias_sb`.
    pub(super) bias_sb: usize,
}

impl Strided {
    /// A contiguous (M, N) C per batch element and one batch level; the rest to be set.
    pub(super) fn plain(m: usize, n: usize) -> Strided {
        Strided {
            m,
            n,
            k: 0,
            batch: 1,
            off_a: 0,
            off_b: 0,
            off_c: 0,
            a_sb: 0,
            a_sm: 0,
            a_sk: 0,
            b_sb: 0,
            b_sk: 0,
            b_sn: 0,
            nb1: 1,
            a_sb1: 0,
            b_sb1: 0,
            c_sb0: m * n,
            c_sb1: 0,
            c_sm: n,
            bias_sb: 0,
        }
    }

    /// The whole `Mm` block as `matmul_shuffle.wgsl` reads it, the bias at `bias_off`.
    pub(super) fn shuffle_params(&self, bias_off: usize) -> Params {
        self.params()
            .u(bias_off)
            .u(self.nb1)
            .u(self.a_sb1)
            .u(self.b_sb1)
            .u(self.c_sb0)
            .u(self.c_sb1)
            .u(self.c_sm)
            .u(self.bias_sb)
    }

    fn params(&self) -> Params {
        Params::new()
            .u(self.m)
            .u(self.n)
            .u(self.k)
            .u(self.batch)
            .u(self.off_a)
            .u(self.off_b)
            .u(self.off_c)
            .u(self.a_sb)
            .u(self.a_sm)
            .u(self.a_sk)
            .u(self.b_sb)
            .u(self.b_sk)
            .u(self.b_sn)
    }
}

/// The tiling of one `packed` product (M, K)·(K, N): MT × KC tiles of A, KC × NT of B, and
/// the blocks along M, K and N. NT is 32, 64 or 128 (as narrow as N allows), KC at most 128
/// and a multiple of 8, and MT a multiple of 32 rows with MT · KC within one 64 KiB tile
/// (336 rows at K = 48: fewer dispatches for thin products).
#[derive(Clone, Copy, Debug)]
pub(super) struct PackedTiles {
    pub(super) mt: usize,
    pub(super) kc: usize,
    pub(super) nt: usize,
    pub(super) nbm: usize,
    pub(super) nbk: usize,
    pub(super) nbn: usize,
}

impl PackedTiles {
    pub(super) fn new(m: usize, k: usize, n: usize) -> PackedTiles {
        let nt = if n <= 32 {
            32
        } else if n <= 64 {
            64
        } else {
            128
        };
        let kc = k.next_multiple_of(8).min(128);
        let groups = (TILE / (kc * SHUFFLE_ROWS))
            .min(m.div_ceil(SHUFFLE_ROWS))
            .max(1);
        let mt = groups * SHUFFLE_ROWS;
        PackedTiles {
            mt,
            kc,
            nt,
            nbm: m.div_ceil(mt),
            nbk: k.div_ceil(kc),
            nbn: n.div_ceil(nt),
        }
    }
    /// Tiles of packed A and of packed B (one batch element).
    pub(super) fn a_tiles(&self) -> usize {
        self.nbm * self.nbk
    }
    pub(super) fn b_tiles(&self) -> usize {
        self.nbn * self.nbk
    }
    /// Floats of the two packed operands' buffers for `batch_a` / `batch_b` elements.
    pub(super) fn floats(&self, batch_a: usize, batch_b: usize) -> (usize, usize) {
        (
            batch_a * self.a_tiles() * TILE,
            batch_b * self.b_tiles() * TILE,
        )
    }
}

/// One operand for `matmul_pack` / `conv_pack`: a (rows, cols) matrix at `off` with batch,
/// row and column strides (`conv_pack` addresses by its geometry instead).
pub(super) struct PackSrc {
    pub(super) rows: usize,
    pub(super) cols: usize,
    pub(super) off: usize,
    pub(super) sb: usize,
    pub(super) sr: usize,
    pub(super) sc: usize,
    pub(super) batch: usize,
}

/// Packs `src` as op(A) (`is_a`: MT × KC tiles, row-block-major) or op(B) (KC × NT tiles,
/// column-block-major) of the tiling `t` into `dst`, with the kernel `entry` of
/// `matmul_pack.wgsl` and its override constants.
pub(super) fn pack_operand(
    entry: &str,
    consts: &[(&str, f64)],
    src: &Tensor,
    dst: &GpuBuffer,
    m: &PackSrc,
    t: &PackedTiles,
    is_a: bool,
) -> Result<()> {
    // (tile rows, tile cols, tiles along columns, tiles per batch element, block strides)
    let (tr, tc, nbc, blocks, bs_r, bs_c) = if is_a {
        (t.mt, t.kc, t.nbk, t.a_tiles(), t.nbk, 1)
    } else {
        (t.kc, t.nt, t.nbn, t.b_tiles(), 1, t.nbk)
    };
    let p = Params::new()
        .u(m.rows)
        .u(m.cols)
        .u(m.off)
        .u(m.sb)
        .u(m.sr)
        .u(m.sc)
        .u(tr)
        .u(tc)
        .u(nbc)
        .u(blocks)
        .u(bs_r)
        .u(bs_c);
    let groups = [
        (tr * tc / 4).div_ceil(64) as u32,
        blocks as u32,
        m.batch as u32,
    ];
    src.gpu()
        .dispatch("matmul_pack", entry, consts, &[src.buf(), dst], &p, groups)
}

/// `matmul_packed` over every block of one (M, N) product: A's tiles from tile `ta0` of
/// `pa`, B's from `tb0` of `pb`, C row-major at `off_c` of `c`, added into C when `accum`
/// (else the first K group overwrites it).
#[allow(clippy::too_many_arguments)]
pub(super) fn packed_blocks(
    pa: &GpuBuffer,
    ta0: usize,
    pb: &GpuBuffer,
    tb0: usize,
    c: &Tensor,
    off_c: usize,
    (m, n): (usize, usize),
    t: &PackedTiles,
    accum: bool,
) -> Result<()> {
    let gpu = c.gpu();
    let tile_at = |buf, i: usize| Binding {
        buf,
        offset: (i * TILE * 4) as u64,
        size: Some((TILE * 4) as u64),
    };
    let consts = [("CG", (t.nt / 32) as f64)];
    for mb in 0..t.nbm {
        for nb in 0..t.nbn {
            for kg in (0..t.nbk).step_by(PACKED_KB) {
                let nk = PACKED_KB.min(t.nbk - kg);
                let mut binds = Vec::with_capacity(2 * PACKED_KB + 1);
                // Unused bindings repeat the group's first tile (the kernel skips them).
                for j in 0..PACKED_KB {
                    let kb = kg + if j < nk { j } else { 0 };
                    binds.push(tile_at(pa, ta0 + mb * t.nbk + kb));
                }
                for j in 0..PACKED_KB {
                    let kb = kg + if j < nk { j } else { 0 };
                    binds.push(tile_at(pb, tb0 + nb * t.nbk + kb));
                }
                binds.push(Binding {
                    buf: c.buf(),
                    offset: 0,
                    size: None,
                });
                let p = Params::new()
                    .u(m)
                    .u(n)
                    .u(t.kc)
                    .u(nk)
                    .u(usize::from(accum || kg > 0))
                    .u(off_c)
                    .u(mb * t.mt)
                    .u(nb * t.nt);
                let groups = [(t.mt / SHUFFLE_ROWS) as u32, 1, 1];
                gpu.dispatch_bindings(
                    "matmul_shuffle",
                    "matmul_packed",
                    &consts,
                    &binds,
                    &p,
                    groups,
                )?;
            }
        }
    }
    Ok(())
}

/// The `tiled_f16` product (half-precision scopes only, engine/half.rs): op(B) as a
/// contiguous f16 copy (a parameter's cached for the scope), op(A) rounded to f16 as the
/// kernel loads it, f32 accumulation; C contiguous.
fn tiled_f16(s: &Strided, a: &Tensor, b: &Tensor, c: &Tensor) -> Result<()> {
    let batch_b = if s.b_sb == 0 { 1 } else { s.batch };
    let b16 = crate::engine::half::f16_operand(
        b,
        [s.k, s.n, batch_b],
        [s.off_b, s.b_sb, s.b_sk, s.b_sn],
    )?;
    let p = Params::new()
        .u(s.m)
        .u(s.n)
        .u(s.k)
        .u(s.batch)
        .u(s.off_a)
        .u(0)
        .u(s.off_c)
        .u(s.a_sb)
        .u(s.a_sm)
        .u(s.a_sk)
        .u(if batch_b == 1 { 0 } else { s.k * s.n })
        .u(s.n)
        .u(1);
    let groups = [
        s.n.div_ceil(64) as u32,
        s.m.div_ceil(64) as u32,
        s.batch as u32,
    ];
    a.gpu().dispatch(
        "matmul_f16",
        "matmul_tiled_f16",
        &[],
        &[a.buf(), &b16, c.buf()],
        &p,
        groups,
    )
}

/// The `packed` matmul: op(A) and op(B) packed on the device into zero-padded uniform tiles
/// (`matmul_pack`), then a dispatch of `matmul_packed` per (batch, MT × NT block of C, 4 K
/// tiles). Returns false, recording nothing, when the packed operands would exceed the
/// largest binding (the caller then runs `shuffle`).
fn packed(s: &Strided, a: &Tensor, b: &Tensor, c: &Tensor) -> Result<bool> {
    let gpu = a.gpu();
    let t = PackedTiles::new(s.m, s.k, s.n);
    // An operand shared over the batch (batch stride 0) is packed once.
    let batch_a = if s.a_sb == 0 { 1 } else { s.batch };
    let batch_b = if s.b_sb == 0 { 1 } else { s.batch };
    let (fa, fb) = t.floats(batch_a, batch_b);
    if fa.max(fb) * 4 > gpu.max_tensor_bytes().0 as usize {
        return Ok(false);
    }
    let pa = gpu.alloc("matmul packed A", fa, false)?;
    let pb = gpu.alloc("matmul packed B", fb, false)?;
    let src_a = PackSrc {
        rows: s.m,
        cols: s.k,
        off: s.off_a,
        sb: s.a_sb,
        sr: s.a_sm,
        sc: s.a_sk,
        batch: batch_a,
    };
    let src_b = PackSrc {
        rows: s.k,
        cols: s.n,
        off: s.off_b,
        sb: s.b_sb,
        sr: s.b_sk,
        sc: s.b_sn,
        batch: batch_b,
    };
    pack_operand("matmul_pack", &[], a, &pa, &src_a, &t, true)?;
    pack_operand("matmul_pack", &[], b, &pb, &src_b, &t, false)?;
    for bi in 0..s.batch {
        let ta0 = if batch_a == 1 { 0 } else { bi * t.a_tiles() };
        let tb0 = if batch_b == 1 { 0 } else { bi * t.b_tiles() };
        let off_c = s.off_c + bi * s.m * s.n;
        packed_blocks(&pa, ta0, &pb, tb0, c, off_c, (s.m, s.n), &t, false)?;
    }
    Ok(true)
}

/// `op(a) · op(b)` where op transposes the last two axes when `ta`/`tb` is set.
/// a (…, M, K) [or (…, K, M)], b (…, K, N) [or (…, N, K)] → (…, M, N); batch dimensions
/// equal, or absent on one side (shared over the other's batch).
pub fn matmul(a: &Tensor, b: &Tensor, ta: bool, tb: bool) -> Result<Tensor> {
    same_gpu("matmul", a, b)?;
    let c0 = mm_inner(a, b, ta, tb, None, None, false, half_ok(&[a, b]))?.0;
    let gpu = a.gpu();
    if !gpu.wants_grad(&[a, b]) {
        return Ok(c0);
    }
    let y = gpu.wrap(
        "matmul",
        c0.0.buf.clone(),
        c0.off(),
        c0.shape().to_vec(),
        true,
    );
    let (ad, bd) = (a.detach(), b.detach());
    gpu.record(
        &y,
        vec![a.clone(), b.clone()],
        Box::new(move |g, needs| {
            let mut r = vec![None, None];
            if needs[0] {
                let da = match (ta, tb) {
                    (false, false) => mm_raw(g, &bd, false, true)?,
                    (false, true) => mm_raw(g, &bd, false, false)?,
                    (true, false) => mm_raw(&bd, g, false, true)?,
                    (true, true) => mm_raw(&bd, g, true, true)?,
                };
                r[0] = Some(super::sum_to(&da, ad.shape())?);
            }
            if needs[1] && bd.rank() == 2 && ad.rank() > 2 && !ta {
                // Shared weight: fold the batch into rows, so the sum over it is the GEMM's.
                let rows = ad.numel() / ad.shape()[ad.rank() - 1];
                let a2 = super::reshape(&ad, &[rows, ad.shape()[ad.rank() - 1]])?;
                let g2 = super::reshape(g, &[rows, g.shape()[g.rank() - 1]])?;
                r[1] = Some(if tb {
                    mm_raw(&g2, &a2, true, false)?
                } else {
                    mm_raw(&a2, &g2, true, false)?
                });
            } else if needs[1] {
                let db = match (ta, tb) {
                    (false, false) => mm_raw(&ad, g, true, false)?,
                    (false, true) => mm_raw(g, &ad, true, false)?,
                    (true, false) => mm_raw(&ad, g, false, false)?,
                    (true, true) => mm_raw(g, &ad, true, true)?,
                };
                r[1] = Some(fold_batch(&db, bd.shape())?);
            }
            Ok(r)
        }),
    );
    Ok(y)
}

/// A Linear layer: x (…, in) · w (in, out) + b (out). Where the device's matmul variant
/// can (`shuffle`), the bias is added in the product's store, with no dispatch and no pass
/// over the output of its own; elsewhere it is a broadcast add after the product. The
/// gradient: dx = g·wᵀ, dw = xᵀ·g over all rows, db = Σ_rows g.
pub fn linear(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    let Some(b) = b else {
        return matmul(x, w, false, false);
    };
    linear_act(x, w, b, false)
}

/// `relu(linear(x, w, b))` (a feed-forward block's first layer), the ReLU in the product's
/// store where the bias is: the same f32 values as the two ops, one pass fewer.
pub fn linear_relu(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    linear_act(x, w, b, true)
}

fn linear_act(x: &Tensor, w: &Tensor, b: &Tensor, relu: bool) -> Result<Tensor> {
    same_gpu("linear", x, w)?;
    same_gpu("linear", x, b)?;
    let fits = w.rank() == 2
        && x.rank() >= 2
        && x.shape()[x.rank() - 1] == w.shape()[0]
        && b.shape() == [w.shape()[1]];
    if !fits {
        // The unfused ops name what is wrong with the shapes.
        let y = matmul(x, w, false, false)?.add(b)?;
        return if relu { y.relu() } else { Ok(y) };
    }
    let gpu = x.gpu();
    let half = half_ok(&[x, w, b]);
    let (c0, fused) = mm_inner(x, w, false, false, None, Some(b), relu, half)?;
    let c0 = if fused {
        c0
    } else {
        gpu.no_grad(|| {
            let y = super::add(&c0, &b.detach())?;
            if relu { y.relu() } else { Ok(y) }
        })?
    };
    if !gpu.wants_grad(&[x, w, b]) {
        return Ok(c0);
    }
    let y = gpu.wrap(
        "linear",
        c0.0.buf.clone(),
        c0.off(),
        c0.shape().to_vec(),
        true,
    );
    let (xd, wd, yd) = (x.detach(), w.detach(), c0.detach());
    let (inp, out) = (w.shape()[0], w.shape()[1]);
    gpu.record(
        &y,
        vec![x.clone(), w.clone(), b.clone()],
        Box::new(move |g, needs| {
            let rows = xd.numel() / inp;
            // Through the ReLU: g·[y > 0], which is g·[x·w + b > 0].
            let g = if relu {
                super::elementwise::unary_backward(&yd, &yd, g, super::UnaryOp::Relu)?
            } else {
                g.clone()
            };
            let g2 = super::reshape(&g, &[rows, out])?;
            let mut r = vec![None, None, None];
            if needs[0] {
                r[0] = Some(super::reshape(&mm_raw(&g2, &wd, false, true)?, xd.shape())?);
            }
            if needs[1] {
                let x2 = super::reshape(&xd, &[rows, inp])?;
                r[1] = Some(mm_raw(&x2, &g2, true, false)?);
            }
            if needs[2] {
                r[2] = Some(g2.sum(0, false)?);
            }
            Ok(r)
        }),
    );
    Ok(y)
}

/// Several Linear layers of one input, x (…, in) → [x·w_i + b_i] (…, out) each, as one
/// `shuffle` dispatch over a batch of products when the layers' weights and biases lie
/// evenly strided in one buffer (a parameter group declares a block's query, key and value
/// layers one after the other: `optim::ParamGroup`), without gradient, and the device
/// chooses `shuffle` for one such product; `None` otherwise (the caller runs each layer).
/// The same f32 values as each `linear`.
pub fn linear_stack(x: &Tensor, layers: &[(&Tensor, &Tensor)]) -> Result<Option<Vec<Tensor>>> {
    let Some(&(w0, b0)) = layers.first() else {
        return Ok(Some(Vec::new()));
    };
    let gpu = x.gpu();
    let (inp, out) = match w0.shape() {
        &[i, o] => (i, o),
        _ => return Ok(None),
    };
    // Layer i's weight and bias at i·stride past the first's, in the first's buffers.
    let stride = match layers.get(1) {
        Some(&(w1, _)) => w1.off().saturating_sub(w0.off()),
        None => 0,
    };
    let even = layers.iter().enumerate().all(|(i, &(w, b))| {
        w.same_buffer(w0)
            && b.same_buffer(b0)
            && w.shape() == [inp, out]
            && b.shape() == [out]
            && w.off() == w0.off() + i * stride
            && b.off() == b0.off() + i * stride
    }) && (layers.len() == 1 || stride > 0);
    let rows = x.numel() / inp.max(1);
    if !even
        || x.rank() < 2
        || x.shape()[x.rank() - 1] != inp
        || gpu.wants_grad(&[x])
        || layers.iter().any(|&(w, b)| gpu.wants_grad(&[w, b]))
        || layers.len() > 65535
        || gpu.variant("matmul", shape_class(1, rows, inp, out))? != "shuffle"
    {
        return Ok(None);
    }
    let st = stride;
    let n_l = layers.len();
    let c = gpu.empty("linear stack", &[n_l, rows, out], false)?;
    let s = Strided {
        k: inp,
        batch: n_l,
        off_a: x.off(),
        off_b: w0.off(),
        off_c: c.off(),
        a_sm: inp,
        a_sk: 1,
        b_sb: st,
        b_sk: out,
        b_sn: 1,
        bias_sb: st,
        ..Strided::plain(rows, out)
    };
    shuffle(&s, x, w0, &c, Some(b0), false)?;
    let mut shape = x.shape().to_vec();
    *shape.last_mut().unwrap_or(&mut 0) = out;
    Ok(Some(
        (0..n_l)
            .map(|i| c.view("linear stack", i * rows * out, &shape))
            .collect(),
    ))
}

/// Sums a per-batch gradient over the batch when the operand had no batch dimensions.
fn fold_batch(d: &Tensor, shape: &[usize]) -> Result<Tensor> {
    if d.shape() == shape {
        return Ok(d.clone());
    }
    super::sum_to(d, shape)
}

#[cfg(test)]
mod tests {
    use super::shape_class;

    #[test]
    fn shape_classes_put_big_products_in_big_and_64_row_ones_not() {
        // (batch, M, K, N) → class
        for (s, want) in [
            ((8, 16, 64, 16), "small"),
            ((1, 4096, 48, 32), "thin"),
            ((1, 64, 512, 1536), "large"),  // qkv of 64 imagined starts
            ((1, 64, 128, 384), "large"),   // the small preset's qkv (B 4 × T 16 rows)
            ((1, 1024, 64, 192), "big"),    // the small preset's MaskGIT linear
            ((1, 1024, 256, 768), "big"),   // paper MaskGIT linear
            ((1, 1024, 512, 1536), "big"),  // paper qkv of a B16 × T64 batch
            ((1, 16384, 64, 512), "big"),   // a convolution's input-gradient GEMM
            ((1, 128, 512, 128), "big"),    // the smallest sides, 2^23 multiply-adds
            ((1, 128, 511, 128), "large"),  // under 2^23
            ((1, 4096, 31, 4096), "large"), // K under the bound
            ((1, 127, 1024, 1024), "large"),
        ] {
            assert_eq!(shape_class(s.0, s.1, s.2, s.3), want, "{s:?}");
        }
    }
}
