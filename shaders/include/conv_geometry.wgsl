// A convolution's geometry as override constants (engine/ops/conv2d.rs `Geom`), shared by
// `conv_implicit` (matmul_shuffle.wgsl) and `conv_pack` (matmul_pack.wgsl): the image is a
// big grid (frames, HB, WB, GC) in NHWC; its patch matrix has a row per small-grid position
// (HS × WS per frame) and a column per window entry (KS × KS × GC), the window at stride
// STRIDE from (−PAD_H, −PAD_W). TRANS: the patch matrix transposed (a weight gradient's A).
override HB: u32 = 1u;
override WB: u32 = 1u;
override GC: u32 = 1u;
override HS: u32 = 1u;
override WS: u32 = 1u;
override KS: u32 = 1u;
override STRIDE: u32 = 1u;
override PAD_H: u32 = 0u;
override PAD_W: u32 = 0u;
override TRANS: bool = false;
