// Up to 6 tensors in one dispatch: their concatenation along one axis (`concat_forward`),
// its backward, the split of the joined gradient (`concat_backward`), and their sum into
// ranges of one buffer (`accumulate_parts`: parameters' gradients into their group's flat
// gradient buffer); and up to 3 slices written into 3 tensors (`write_parts`: an imagined
// step's keys, values and flag into the ring cache).
//
// Why: through the strided copy or `accumulate` each part is a dispatch of its own, and on
// lavapipe a dependent dispatch costs 25-45 µs before it does any work; the agent update
// stacks H + 1 imagined states, reports a dozen scalars and adds 126 parameter gradients
// this way (issue 43).
//
// Each part is viewed as rows of `w_i` contiguous elements (the axis and every dimension
// after it), the dimensions before the axis as `outer` rows shared by all parts; the joined
// tensor's rows are `width = Σ w_i` wide. One dispatch covers a group of up to 6 parts, the
// columns `col0..col0 + gw` of every joined row (gw: the group's Σ w_i), part i's from
// `col0 + start_i`; more parts take more dispatches. Six parts and the joined tensor are 7
// storage bindings, the engine's baseline.

struct Concat {
    // Elements this dispatch covers (outer · gw).
    n: u32,
    width: u32,
    gw: u32,
    col0: u32,
    parts: u32,
    // The joined tensor's offset in its buffer (elements).
    off_joined: u32,
    // concat_backward: bit i set when part i wants its gradient written.
    mask: u32,
    // Per part: first column within the group, row width, offset in its buffer (elements).
    start: array<vec4<u32>, 2>,
    w: array<vec4<u32>, 2>,
    off: array<vec4<u32>, 2>,
    // accumulate_parts: where each part is added in the destination buffer (elements);
    // write_parts: where each part's first row goes in its destination.
    dst: array<vec4<u32>, 2>,
    // write_parts: each destination's row stride (elements).
    dst_row: array<vec4<u32>, 2>,
}

const MAX_PARTS: u32 = 6u;

fn at(a: array<vec4<u32>, 2>, i: u32) -> u32 {
    return a[i / 4u][i % 4u];
}

// The part that holds column c: the last whose first column is at or before c (an empty part
// shares its start with the next, which therefore wins).
fn part_of(c: u32, starts: array<vec4<u32>, 2>, parts: u32) -> u32 {
    var part = 0u;
    for (var j = 1u; j < MAX_PARTS; j = j + 1u) {
        if (j < parts && c >= at(starts, j)) {
            part = j;
        }
    }
    return part;
}

fn lin(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}

@group(0) @binding(0) var<uniform> p: Concat;
@group(0) @binding(1) var<storage, read> s0: array<f32>;
@group(0) @binding(2) var<storage, read> s1: array<f32>;
@group(0) @binding(3) var<storage, read> s2: array<f32>;
@group(0) @binding(4) var<storage, read> s3: array<f32>;
@group(0) @binding(5) var<storage, read> s4: array<f32>;
@group(0) @binding(6) var<storage, read> s5: array<f32>;
@group(0) @binding(7) var<storage, read_write> joined: array<f32>;

// Element i of part `part`'s buffer (bindings cannot be indexed).
fn part_value(part: u32, i: u32) -> f32 {
    switch part {
        case 0u: { return s0[i]; }
        case 1u: { return s1[i]; }
        case 2u: { return s2[i]; }
        case 3u: { return s3[i]; }
        case 4u: { return s4[i]; }
        default: { return s5[i]; }
    }
}

@compute @workgroup_size(256)
fn concat_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    // Past the end: element n − 1 again (the same value), as strided_copy.
    let e = min(lin(gid, nwg), p.n - 1u);
    let row = e / p.gw;
    let c = e - row * p.gw;
    let part = part_of(c, p.start, p.parts);
    let i = at(p.off, part) + row * at(p.w, part) + (c - at(p.start, part));
    joined[p.off_joined + row * p.width + p.col0 + c] = part_value(part, i);
}

// dst[dst_i + j] += part_i[off_i + j] for j < w_i, the parts one after another in the index
// space (start_i = Σ_{k<i} w_k). The destination ranges are disjoint (the host groups the
// parts so), so no two invocations touch one element.
@compute @workgroup_size(256)
fn accumulate_parts(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = lin(gid, nwg);
    // In place: past the end returns (a second read-modify-write would add twice).
    if (e >= p.n) { return; }
    let part = part_of(e, p.start, p.parts);
    let j = e - at(p.start, part);
    let d = at(p.dst, part) + j;
    joined[d] = joined[d] + part_value(part, at(p.off, part) + j);
}

@group(0) @binding(0) var<uniform> pb: Concat;
@group(0) @binding(1) var<storage, read> g: array<f32>;
@group(0) @binding(2) var<storage, read_write> d0: array<f32>;
@group(0) @binding(3) var<storage, read_write> d1: array<f32>;
@group(0) @binding(4) var<storage, read_write> d2: array<f32>;
@group(0) @binding(5) var<storage, read_write> d3: array<f32>;
@group(0) @binding(6) var<storage, read_write> d4: array<f32>;
@group(0) @binding(7) var<storage, read_write> d5: array<f32>;

@compute @workgroup_size(256)
fn concat_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = lin(gid, nwg);
    if (e >= pb.n) { return; }
    let row = e / pb.gw;
    let c = e - row * pb.gw;
    let part = part_of(c, pb.start, pb.parts);
    // A part no gradient is wanted for has no buffer of its own (its binding repeats another).
    if ((pb.mask & (1u << part)) == 0u) { return; }
    let i = at(pb.off, part) + row * at(pb.w, part) + (c - at(pb.start, part));
    let v = g[pb.off_joined + row * pb.width + pb.col0 + c];
    switch part {
        case 0u: { d0[i] = v; }
        case 1u: { d1[i] = v; }
        case 2u: { d2[i] = v; }
        case 3u: { d3[i] = v; }
        case 4u: { d4[i] = v; }
        default: { d5[i] = v; }
    }
}

@group(0) @binding(0) var<uniform> pw: Concat;
@group(0) @binding(1) var<storage, read> w0: array<f32>;
@group(0) @binding(2) var<storage, read> w1: array<f32>;
@group(0) @binding(3) var<storage, read> w2: array<f32>;
@group(0) @binding(4) var<storage, read_write> t0: array<f32>;
@group(0) @binding(5) var<storage, read_write> t1: array<f32>;
@group(0) @binding(6) var<storage, read_write> t2: array<f32>;

// Part i, rows of w_i contiguous elements from off_i, overwrites the rows of destination i
// from dst_i, dst_row_i apart: element j of the part (row j / w_i, column j mod w_i). The
// parts one after another in the index space (start_i = Σ_{k<i} outer_k·w_k).
@compute @workgroup_size(256)
fn write_parts(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = lin(gid, nwg);
    if (e >= pw.n) { return; }
    let part = part_of(e, pw.start, pw.parts);
    let j = e - at(pw.start, part);
    let w = at(pw.w, part);
    let row = j / w;
    let d = at(pw.dst, part) + row * at(pw.dst_row, part) + (j - row * w);
    let i = at(pw.off, part) + j;
    switch part {
        case 0u: { t0[d] = w0[i]; }
        case 1u: { t1[d] = w1[i]; }
        default: { t2[d] = w2[i]; }
    }
}
