// A MaskGIT token's confidence (spec emerald.md §5): ln softmax(logits)·stoch + Gumbel, the
// Gumbel of token t drawn from (key0, key1) as −ln(−ln u), u the open-interval uniform of
// counter t. The including kernel says where the rows live: `conf_logit(i)` and
// `conf_stoch(i)` read element i of its logits and of its one-hot samples, so the
// confidence kernel and the fused decoding step (categorical.wgsl) compute it alike.
// Needs `//! include threefry` first.

fn token_confidence(lb: u32, sb: u32, k: u32, t: u32, key0: u32, key1: u32) -> f32 {
    var m = conf_logit(lb);
    for (var c = 1u; c < k; c = c + 1u) { m = max(m, conf_logit(lb + c)); }
    var z = 0.0;
    var sel = 0.0;
    for (var c = 0u; c < k; c = c + 1u) {
        let e = exp(conf_logit(lb + c) - m);
        z = z + e;
        sel = sel + e * conf_stoch(sb + c);
    }
    let u = (f32(threefry(key0, key1, t, 0u).x >> 8u) + 0.5) * (1.0 / 16777216.0);
    return log(sel / z) - log(-log(u));
}
