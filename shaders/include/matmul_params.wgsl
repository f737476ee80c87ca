// The uniform block of every matmul kernel (`Strided` in engine/ops/matmul.rs):
// C[b][i][j] = Σ_k A[off_a + b·a_sb + i·a_sm + k·a_sk] · B[off_b + b·b_sb + k·b_sk + j·b_sn].
// The fields after b_sn are read by `matmul_shuffle.wgsl` only.
struct Mm {
    m: u32,
    n: u32,
    k: u32,
    batch: u32,
    off_a: u32,
    off_b: u32,
    off_c: u32,
    a_sb: u32,
    a_sm: u32,
    a_sk: u32,
    b_sb: u32,
    b_sk: u32,
    b_sn: u32,
    // element offset of the bias (BIAS)
    off_bias: u32,
    // The batch index z splits into (z / nb1, z % nb1) with strides (·_sb, ·_sb1), and C is
    // written at C[z0·c_sb0 + z1·c_sb1 + row·c_sm + col]: per-head products read and
    // write (B, T, H·D) in place (`multi_head_attention`). Plain products: nb1 = 1,
    // c_sb0 = M·N, c_sm = N.
    nb1: u32,
    a_sb1: u32,
    b_sb1: u32,
    c_sb0: u32,
    c_sb1: u32,
    c_sm: u32,
    // The bias of batch element z at off_bias + (z / nb1)·bias_sb (0: one bias for all).
    bias_sb: u32,
}
