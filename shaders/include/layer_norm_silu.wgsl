// σ(v) of the SiLU that follows a layer norm, split by sign so exp never overflows, without
// a branch: layer_norm.wgsl's and fused_mlp.wgsl's (one formula, so the fused MLP's SiLU is
// the layer norm's bit for bit).
fn sig(v: f32) -> f32 {
    let e = exp(-abs(v));
    return select(e / (1.0 + e), 1.0 / (1.0 + e), v >= 0.0);
}
