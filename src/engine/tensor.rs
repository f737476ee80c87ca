//! `Tensor`: a shape over a contiguous run of f32 in a pooled GPU buffer.
//!
//! Tensors are immutable values (ops make new ones) except for the few in-place updates the
//! engine itself does: gradient accumulation and optimizer steps. Several tensors may view
//! one buffer at different offsets (reshape, parameters packed into a group's flat buffer).
//! Index tensors (embedding ids, actions, argmax results) are f32 holding exact integers;
//! f32 represents every integer below 2^24 exactly, which covers every index this model uses.

use super::gpu::Gpu;
use super::pool::GpuBuffer;
use crate::error::{Error, Result};
use std::cell::RefCell;
use std::fmt;
use std::rc::Rc;

pub(crate) struct TensorInner {
    pub(crate) id: u64,
    pub(crate) gpu: Gpu,
    pub(crate) buf: Rc<GpuBuffer>,
    /// In f32 elements.
    pub(crate) offset: usize,
    pub(crate) shape: Vec<usize>,
    pub(crate) requires_grad: bool,
    /// True for parameters: gradients stop here and accumulate into `grad`.
    pub(crate) is_leaf: bool,
    pub(crate) grad: RefCell<Option<Tensor>>,
    pub(crate) name: Rc<str>,
}

#[derive(Clone)]
pub struct Tensor(pub(crate) Rc<TensorInner>);

impl fmt::Debug for Tensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Tensor({} {:?}", self.0.name, self.0.shape)?;
        if self.0.requires_grad {
            write!(f, ", grad")?;
        }
        write!(f, ")")
    }
}

pub(crate) fn numel(shape: &[usize]) -> usize {
    shape.iter().product()
}

impl Gpu {
    pub(crate) fn wrap(
        &self,
        name: &str,
        buf: Rc<GpuBuffer>,
        offset: usize,
        shape: Vec<usize>,
        requires_grad: bool,
    ) -> Tensor {
        Tensor(Rc::new(TensorInner {
            id: self.fresh_id(),
            gpu: self.clone(),
            buf,
            offset,
            shape,
            requires_grad,
            is_leaf: false,
            grad: RefCell::new(None),
            name: name.into(),
        }))
    }

    /// A fresh (uninitialised) tensor from the pool: the output of an op.
    pub(crate) fn empty(&self, name: &str, shape: &[usize], requires_grad: bool) -> Result<Tensor> {
        let buf = self.alloc(name, numel(shape), false)?;
        Ok(self.wrap(name, Rc::new(buf), 0, shape.to_vec(), requires_grad))
    }

    /// Uploads `data` (row-major, `shape`) as a constant tensor.
    pub fn upload(&self, name: &str, shape: &[usize], data: &[f32]) -> Result<Tensor> {
        if numel(shape) != data.len() {
            return Err(Error::Shape(format!(
                "upload of `{name}`: shape {shape:?} holds {} values but {} were given",
                numel(shape),
                data.len()
            )));
        }
        let buf = self.alloc(name, data.len(), true)?;
        self.write(&buf, 0, data);
        Ok(self.wrap(name, Rc::new(buf), 0, shape.to_vec(), false))
    }

    /// A parameter: a leaf whose gradient `backward` accumulates into [`Tensor::grad`].
    pub fn param(&self, name: &str, shape: &[usize], data: &[f32]) -> Result<Tensor> {
        let t = self.upload(name, shape, data)?;
        Ok(t.into_leaf())
    }

    pub fn full(&self, shape: &[usize], value: f32) -> Result<Tensor> {
        let t = self.empty("full", shape, false)?;
        super::ops::fill_into(&t, value)?;
        Ok(t)
    }

    pub fn zeros(&self, shape: &[usize]) -> Result<Tensor> {
        self.full(shape, 0.0)
    }
}

impl Tensor {
    pub fn shape(&self) -> &[usize] {
        &self.0.shape
    }
    pub fn rank(&self) -> usize {
        self.0.shape.len()
    }
    pub fn numel(&self) -> usize {
        numel(&self.0.shape)
    }
    pub fn name(&self) -> &str {
        &self.0.name
    }
    pub fn id(&self) -> u64 {
        self.0.id
    }
    pub fn gpu(&self) -> &Gpu {
        &self.0.gpu
    }
    pub fn requires_grad(&self) -> bool {
        self.0.requires_grad
    }
    pub(crate) fn buf(&self) -> &GpuBuffer {
        &self.0.buf
    }
    pub(crate) fn off(&self) -> usize {
        self.0.offset
    }
    pub(crate) fn same_buffer(&self, other: &Tensor) -> bool {
        Rc::ptr_eq(&self.0.buf, &other.0.buf)
    }

    /// Reads the values back (a sync point: everything recorded so far is submitted).
    pub fn to_vec(&self) -> Result<Vec<f32>> {
        self.0.gpu.read(&self.0.buf, self.0.offset, self.numel())
    }

    /// Replaces this tensor's values in place (checkpoint loading). Everything recorded
    /// before is submitted first, so the write lands after it.
    pub fn overwrite(&self, data: &[f32]) -> Result<()> {
        if data.len() != self.numel() {
            return Err(Error::Shape(format!(
                "overwrite of `{}` {:?}: {} values given",
                self.name(),
                self.shape(),
                data.len()
            )));
        }
        self.0.gpu.sync()?;
        self.0
            .gpu
            .write(&self.0.buf, self.0.offset as u64 * 4, data);
        Ok(())
    }

    /// The single value of a one-element tensor.
    pub fn item(&self) -> Result<f32> {
        if self.numel() != 1 {
            return Err(Error::Shape(format!(
                "item() of `{}` with shape {:?}: needs exactly one element",
                self.name(),
                self.shape()
            )));
        }
        Ok(self.to_vec()?[0])
    }

    /// Same values, cut off from the tape (stop-gradient).
    pub fn detach(&self) -> Tensor {
        self.0.gpu.wrap(
            &self.0.name,
            self.0.buf.clone(),
            self.0.offset,
            self.0.shape.clone(),
            false,
        )
    }

    /// This tensor's values as a new parameter leaf (shares the buffer).
    pub fn into_leaf(self) -> Tensor {
        let i = &self.0;
        Tensor(Rc::new(TensorInner {
            id: i.gpu.fresh_id(),
            gpu: i.gpu.clone(),
            buf: i.buf.clone(),
            offset: i.offset,
            shape: i.shape.clone(),
            requires_grad: true,
            is_leaf: true,
            grad: RefCell::new(None),
            name: i.name.clone(),
        }))
    }

    /// The accumulated gradient of a parameter, if any backward reached it.
    pub fn grad(&self) -> Option<Tensor> {
        self.0.grad.borrow().clone()
    }

    pub(crate) fn set_grad(&self, g: Option<Tensor>) {
        *self.0.grad.borrow_mut() = g;
    }

    pub(crate) fn is_leaf(&self) -> bool {
        self.0.is_leaf
    }

    /// A view of `numel` elements starting `offset` elements into this tensor (no copy).
    pub(crate) fn view(&self, name: &str, offset: usize, shape: &[usize]) -> Tensor {
        debug_assert!(offset + numel(shape) <= self.numel());
        self.0.gpu.wrap(
            name,
            self.0.buf.clone(),
            self.0.offset + offset,
            shape.to_vec(),
            false,
        )
    }
}
