//! The CPU reference: every GPU op's forward and backward written again as plain loops in
//! f64, clear over fast. It shares no indexing code with the kernels; tests compare the two
//! and check these backwards against finite differences.
// Plain index loops are the point of a reference implementation.
#![allow(clippy::needless_range_loop)]

pub mod ops;

pub use ops::*;

/// A row-major f64 array with a shape.
#[derive(Debug, Clone, PartialEq)]
pub struct CpuTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

impl CpuTensor {
    pub fn new(shape: &[usize], data: Vec<f64>) -> CpuTensor {
        assert_eq!(
            shape.iter().product::<usize>(),
            data.len(),
            "CpuTensor::new: shape {shape:?} and {} values",
            data.len()
        );
        CpuTensor {
            shape: shape.to_vec(),
            data,
        }
    }
    pub fn from_f32(shape: &[usize], data: &[f32]) -> CpuTensor {
        CpuTensor::new(shape, data.iter().map(|&x| x as f64).collect())
    }
    pub fn zeros(shape: &[usize]) -> CpuTensor {
        CpuTensor::new(shape, vec![0.0; shape.iter().product()])
    }
    pub fn numel(&self) -> usize {
        self.data.len()
    }
    pub fn to_f32(&self) -> Vec<f32> {
        self.data.iter().map(|&x| x as f32).collect()
    }
}

/// Multi-index of linear index `i` in `shape`.
pub fn unravel(mut i: usize, shape: &[usize]) -> Vec<usize> {
    let mut idx = vec![0; shape.len()];
    for d in (0..shape.len()).rev() {
        idx[d] = i % shape[d];
        i /= shape[d];
    }
    idx
}

/// Linear index of multi-index `idx` in `shape`.
pub fn ravel(idx: &[usize], shape: &[usize]) -> usize {
    let mut i = 0;
    for d in 0..shape.len() {
        i = i * shape[d] + idx[d];
    }
    i
}

/// Linear index in `shape` of output multi-index `out_idx`, under NumPy broadcasting
/// (dimensions aligned on the right, size-1 dimensions repeat).
pub fn broadcast_index(out_idx: &[usize], shape: &[usize]) -> usize {
    let lead = out_idx.len() - shape.len();
    let idx: Vec<usize> = (0..shape.len())
        .map(|d| if shape[d] == 1 { 0 } else { out_idx[d + lead] })
        .collect();
    ravel(&idx, shape)
}

pub fn broadcast_shape(a: &[usize], b: &[usize]) -> Vec<usize> {
    let r = a.len().max(b.len());
    (0..r)
        .map(|i| {
            let da = if i + a.len() >= r {
                a[i + a.len() - r]
            } else {
                1
            };
            let db = if i + b.len() >= r {
                b[i + b.len() - r]
            } else {
                1
            };
            assert!(
                da == db || da == 1 || db == 1,
                "shapes {a:?} {b:?} do not broadcast"
            );
            da.max(db)
        })
        .collect()
}
