// Shared by the broadcasting kernels (elementwise.wgsl, strided_copy.wgsl), which declare
// `override RANK: u32`: the rank after the host merged contiguous dimensions, a constant so
// the index loop unrolls.
//
// On lavapipe the index split is the op's main cost, so each kernel splits its index once
// for all its operands (`bidx3`: up to three stride sets), the outermost dimension needs no
// division, and the lists travel as vec4 values: an array argument is copied into
// per-invocation memory and indexed there, several times slower than the op itself.

// Offsets of output element i in three operands with strides (a0, a1), (b0, b1), (c0, c1)
// (0 on broadcast dimensions) over the shape (h0, h1). Written out per dimension with
// constant components: a loop with a computed component index did not unroll and cost
// twice as much.
fn bidx3(
    i: u32,
    h0: vec4<u32>,
    h1: vec4<u32>,
    a0: vec4<u32>,
    a1: vec4<u32>,
    b0: vec4<u32>,
    b1: vec4<u32>,
    c0: vec4<u32>,
    c1: vec4<u32>,
) -> vec3<u32> {
    var rem = i;
    var off = vec3<u32>(0u);
    if (RANK > 7u) {
        let q = rem / h1.w;
        off = off + (rem - q * h1.w) * vec3<u32>(a1.w, b1.w, c1.w);
        rem = q;
    }
    if (RANK > 6u) {
        let q = rem / h1.z;
        off = off + (rem - q * h1.z) * vec3<u32>(a1.z, b1.z, c1.z);
        rem = q;
    }
    if (RANK > 5u) {
        let q = rem / h1.y;
        off = off + (rem - q * h1.y) * vec3<u32>(a1.y, b1.y, c1.y);
        rem = q;
    }
    if (RANK > 4u) {
        let q = rem / h1.x;
        off = off + (rem - q * h1.x) * vec3<u32>(a1.x, b1.x, c1.x);
        rem = q;
    }
    if (RANK > 3u) {
        let q = rem / h0.w;
        off = off + (rem - q * h0.w) * vec3<u32>(a0.w, b0.w, c0.w);
        rem = q;
    }
    if (RANK > 2u) {
        let q = rem / h0.z;
        off = off + (rem - q * h0.z) * vec3<u32>(a0.z, b0.z, c0.z);
        rem = q;
    }
    if (RANK > 1u) {
        let q = rem / h0.y;
        off = off + (rem - q * h0.y) * vec3<u32>(a0.y, b0.y, c0.y);
        rem = q;
    }
    // The outermost index is below its size: no division.
    return off + rem * vec3<u32>(a0.x, b0.x, c0.x);
}
