// Adam with clipping by the global L2 norm of a parameter group, with no readback:
//   1. `sumsq_partial`: each of G workgroups sums g² over a strided share of one chunk
//      (a chunk is one flat buffer of the group; a group has one chunk unless it exceeds a
//      binding) into partials[part_off + workgroup].
//   2. `sumsq_final`: one workgroup adds all partials of the group: norm[slot] = √Σ.
//   3. `adam_step`: g' = g · min(1, clip / (norm + 1e-6)) (torch's clip_grad_norm_), then
//      m = β1 m + (1 − β1) g', v = β2 v + (1 − β2) g'², p −= lr · (m / bc1) / (√(v / bc2) + eps),
//      and g = 0 for the next accumulation. A non-finite norm skips the update (the gradient
//      is still cleared) so one bad batch cannot poison the parameters.

const WG: u32 = 256u;

struct Norm {
    n: u32,
    off_g: u32,
    part_off: u32,
    slot: u32,
    groups: u32,
}

var<workgroup> red: array<f32, 256>;

@group(0) @binding(0) var<uniform> pn: Norm;
@group(0) @binding(1) var<storage, read> ng: array<f32>;
@group(0) @binding(2) var<storage, read_write> partials: array<f32>;

@compute @workgroup_size(256)
fn sumsq_partial(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) li: vec3<u32>) {
    var s = 0.0;
    for (var i = wg.x * WG + li.x; i < pn.n; i = i + pn.groups * WG) {
        let g = ng[pn.off_g + i];
        s = s + g * g;
    }
    red[li.x] = s;
    workgroupBarrier();
    for (var w = WG / 2u; w > 0u; w = w / 2u) {
        if (li.x < w) { red[li.x] = red[li.x] + red[li.x + w]; }
        workgroupBarrier();
    }
    if (li.x == 0u) { partials[pn.part_off + wg.x] = red[0]; }
}

// Here n = number of partials of the group, part_off their start.
@group(0) @binding(0) var<uniform> pf: Norm;
@group(0) @binding(1) var<storage, read> fparts: array<f32>;
@group(0) @binding(2) var<storage, read_write> norms: array<f32>;

@compute @workgroup_size(256)
fn sumsq_final(@builtin(local_invocation_id) li: vec3<u32>) {
    var s = 0.0;
    for (var i = li.x; i < pf.n; i = i + WG) { s = s + fparts[pf.part_off + i]; }
    red[li.x] = s;
    workgroupBarrier();
    for (var w = WG / 2u; w > 0u; w = w / 2u) {
        if (li.x < w) { red[li.x] = red[li.x] + red[li.x + w]; }
        workgroupBarrier();
    }
    if (li.x == 0u) { norms[pf.slot] = sqrt(red[0]); }
}

struct Step {
    n: u32,
    slot: u32,
    lr: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    bc1: f32,
    bc2: f32,
    clip: f32,
}

@group(0) @binding(0) var<uniform> ps: Step;
@group(0) @binding(1) var<storage, read_write> param: array<f32>;
@group(0) @binding(2) var<storage, read_write> grad: array<f32>;
@group(0) @binding(3) var<storage, read_write> m1: array<f32>;
@group(0) @binding(4) var<storage, read_write> m2: array<f32>;
@group(0) @binding(5) var<storage, read> gnorm: array<f32>;

@compute @workgroup_size(256)
fn adam_step(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if (i >= ps.n) { return; }
    let norm = gnorm[ps.slot];
    let g0 = grad[i];
    grad[i] = 0.0;
    // NaN fails every comparison: the update runs only for a finite norm.
    if (!(norm <= 3.0e38)) { return; }
    var scale = 1.0;
    if (ps.clip > 0.0) { scale = min(1.0, ps.clip / (norm + 1e-6)); }
    let g = g0 * scale;
    let m = ps.beta1 * m1[i] + (1.0 - ps.beta1) * g;
    let v = ps.beta2 * m2[i] + (1.0 - ps.beta2) * g * g;
    m1[i] = m;
    m2[i] = v;
    param[i] = param[i] - ps.lr * (m / ps.bc1) / (sqrt(v / ps.bc2) + ps.eps);
}

// The slow critic's update: dst ← dst + rate·(src − dst) over one chunk of two groups with
// the same layout (spec §7.3: v_slow ← 0.98 v_slow + 0.02 v).
struct Ema {
    n: u32,
    rate: f32,
}

@group(0) @binding(0) var<uniform> pe: Ema;
@group(0) @binding(1) var<storage, read> ema_src: array<f32>;
@group(0) @binding(2) var<storage, read_write> ema_dst: array<f32>;

@compute @workgroup_size(256)
fn ema_update(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 256u;
    if (i >= pe.n) { return; }
    ema_dst[i] = ema_dst[i] + pe.rate * (ema_src[i] - ema_dst[i]);
}
