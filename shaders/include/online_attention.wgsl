// One query's attention over keys shared across a SIMD group of 8 lanes, with the softmax
// taken online (running max and sum; Milakov & Gimelshein 2018): lane c holds key and value
// row s0 + c in `kr`, `vr`, and every lane folds each of the 8 into its own running sums.
// `subgroupShuffle(x, c)` with c a literal is a vector permute on llvmpipe. The including
// kernel says the head width (`att_head_dim()`, ≤ MAXD) and the score scale
// (`att_scale()`); `mha_fused` and the fused MaskGIT pass share this code, so both compute
// the same f32 values.

const MAXD: u32 = 32u;
var<private> qr: array<f32, MAXD>;
var<private> kr: array<f32, MAXD>;
var<private> vr: array<f32, MAXD>;
var<private> acc: array<f32, MAXD>;
// The running max of the scores and the sum of exp(score − max).
var<private> run_max: f32;
var<private> run_sum: f32;

// Key s0 + c (held by lane c; `live`: below the key count). c is a literal at every call.
fn attend(c: u32, live: bool) {
    let dh = att_head_dim();
    var sc = 0.0;
    for (var d = 0u; d < dh; d = d + 1u) {
        sc = sc + qr[d] * subgroupShuffle(kr[d], c);
    }
    sc = sc * att_scale();
    let mx = select(run_max, max(run_max, sc), live);
    let corr = exp(run_max - mx);
    let e = select(0.0, exp(sc - mx), live);
    run_sum = run_sum * corr + e;
    for (var d = 0u; d < dh; d = d + 1u) {
        acc[d] = acc[d] * corr + e * subgroupShuffle(vr[d], c);
    }
    run_max = mx;
}

// The 8 keys s0 .. s0 + 7 of the group's lanes, those at or past `keys` skipped.
fn attend8(s0: u32, keys: u32) {
    attend(0u, true);
    attend(1u, s0 + 1u < keys);
    attend(2u, s0 + 2u < keys);
    attend(3u, s0 + 3u < keys);
    attend(4u, s0 + 4u < keys);
    attend(5u, s0 + 5u < keys);
    attend(6u, s0 + 6u < keys);
    attend(7u, s0 + 7u < keys);
}
