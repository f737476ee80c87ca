//! The autodiff tape: a list of (output id, inputs, backward closure), walked in reverse.
//!
//! Nothing is recorded unless a [`Tape`] is open and no [`Gpu::no_grad`] scope is active, so
//! acting and imagination cost no tape memory. `backward` consumes the tape; dropping an
//! unused `Tape` clears it too, so an abandoned graph never holds activations.

use super::gpu::Gpu;
use super::tensor::Tensor;
use crate::error::{Error, Result};
use std::collections::{HashMap, HashSet};

/// Backward of one op: the output's gradient and which inputs need one → one per input.
pub(crate) type BackwardFn = Box<dyn Fn(&Tensor, &[bool]) -> Result<Vec<Option<Tensor>>>>;

pub(crate) struct Node {
    out: u64,
    inputs: Vec<Tensor>,
    backward: BackwardFn,
}

#[derive(Default)]
pub(crate) struct TapeState {
    active: bool,
    no_grad_depth: u32,
    nodes: Vec<Node>,
}

/// An open recording; see the module docs.
pub struct Tape {
    gpu: Gpu,
}

impl Gpu {
    /// Opens the tape. Only one may be open at a time.
    pub fn tape(&self) -> Result<Tape> {
        let mut st = self.0.tape.borrow_mut();
        if st.active {
            return Err(Error::Invalid(
                "a tape is already open on this device; call backward on it or drop it first"
                    .into(),
            ));
        }
        st.active = true;
        st.nodes.clear();
        Ok(Tape { gpu: self.clone() })
    }

    /// Runs `f` with the caller's tape and no-grad scopes set aside, restored after: `f`
    /// may open a tape of its own. The tuner times forward and backward passes this way
    /// when a kernel family is first used inside a caller's open tape.
    pub(crate) fn tape_aside<R>(&self, f: impl FnOnce() -> R) -> R {
        let saved = std::mem::take(&mut *self.0.tape.borrow_mut());
        let r = f();
        *self.0.tape.borrow_mut() = saved;
        r
    }

    /// Runs `f` without recording, even inside an open tape.
    pub fn no_grad<R>(&self, f: impl FnOnce() -> R) -> R {
        self.0.tape.borrow_mut().no_grad_depth += 1;
        let r = f();
        self.0.tape.borrow_mut().no_grad_depth -= 1;
        r
    }

    /// Number of ops recorded on the open tape.
    pub fn tape_len(&self) -> usize {
        self.0.tape.borrow().nodes.len()
    }

    /// Whether an op over `inputs` must be recorded.
    pub(crate) fn wants_grad(&self, inputs: &[&Tensor]) -> bool {
        let st = self.0.tape.borrow();
        st.active && st.no_grad_depth == 0 && inputs.iter().any(|t| t.requires_grad())
    }

    pub(crate) fn record(&self, out: &Tensor, inputs: Vec<Tensor>, backward: BackwardFn) {
        self.0.tape.borrow_mut().nodes.push(Node {
            out: out.id(),
            inputs,
            backward,
        });
    }
}

impl Tape {
    /// d loss / d parameter for every parameter the loss depends on, added into `Tensor::grad`.
    pub fn backward(self, loss: &Tensor) -> Result<()> {
        self.backward_groups(&[(loss, None)])
    }

    /// Several losses, each into its own parameter group only (`None`: every parameter).
    /// One tape serves all: e.g. actor loss into the actor's parameters and critic loss into
    /// the critic's, from one recorded graph.
    pub fn backward_groups(self, losses: &[(&Tensor, Option<&[Tensor]>)]) -> Result<()> {
        let nodes = {
            let mut st = self.gpu.0.tape.borrow_mut();
            st.active = false;
            std::mem::take(&mut st.nodes)
        };
        for (loss, group) in losses {
            let members: Option<HashSet<u64>> = group.map(|g| g.iter().map(|t| t.id()).collect());
            sweep(&self.gpu, &nodes, loss, members.as_ref())?;
        }
        Ok(())
    }
}

impl Drop for Tape {
    fn drop(&mut self) {
        let mut st = self.gpu.0.tape.borrow_mut();
        st.active = false;
        st.nodes.clear();
    }
}

fn sweep(gpu: &Gpu, nodes: &[Node], loss: &Tensor, members: Option<&HashSet<u64>>) -> Result<()> {
    if !loss.requires_grad() {
        return Err(Error::Invalid(format!(
            "backward of `{}`: it does not depend on any parameter recorded on this tape \
             (was it computed before the tape was opened, inside no_grad, or detached?)",
            loss.name()
        )));
    }
    let mut grads: HashMap<u64, Tensor> = HashMap::new();
    grads.insert(loss.id(), gpu.full(loss.shape(), 1.0)?);
    let mut pending = Pending::default();
    for node in nodes.iter().rev() {
        let Some(g) = grads.remove(&node.out) else {
            continue;
        };
        let needs: Vec<bool> = node.inputs.iter().map(|t| t.requires_grad()).collect();
        let gs = (node.backward)(&g, &needs)?;
        for ((inp, gi), need) in node.inputs.iter().zip(gs).zip(needs) {
            let (Some(gi), true) = (gi, need) else {
                continue;
            };
            debug_assert_eq!(gi.shape(), inp.shape(), "gradient shape of {}", inp.name());
            if inp.is_leaf() {
                if members.is_none_or(|m| m.contains(&inp.id())) {
                    accumulate_leaf(inp, gi, &mut pending)?;
                }
            } else if let Some(prev) = grads.remove(&inp.id()) {
                grads.insert(inp.id(), super::ops::add(&prev, &gi)?);
            } else {
                grads.insert(inp.id(), gi);
            }
        }
    }
    pending.flush()
}

fn accumulate_leaf(leaf: &Tensor, g: Tensor, pending: &mut Pending) -> Result<()> {
    match leaf.grad() {
        // In place: a parameter group's gradients live in one flat buffer the optimizer
        // reads; added with others of the sweep, up to six a dispatch (`Pending`).
        Some(acc) if !acc.same_buffer(&g) => pending.push(acc, g),
        Some(acc) => super::ops::accumulate_into(&acc, &g),
        // A copy, never `g` itself: other nodes may hold the same tensor.
        None => {
            leaf.set_grad(Some(super::ops::copy(&g)?));
            Ok(())
        }
    }
}

/// Leaf gradients waiting to be added into their accumulators, all in one buffer over
/// disjoint ranges, at most `CONCAT_PARTS`: one `accumulate_parts` dispatch instead of one
/// `accumulate` each (the world model's backward adds ~100). A gradient that does not fit
/// (another buffer, a range already waiting, a full batch) sends the batch first, so every
/// element receives its additions in the order they were produced: the same sums, bit for
/// bit. Nothing reads an accumulator during the sweep; the sweep's end sends the rest.
#[derive(Default)]
struct Pending {
    pairs: Vec<(Tensor, Tensor)>,
}

impl Pending {
    fn push(&mut self, acc: Tensor, g: Tensor) -> Result<()> {
        let overlaps =
            |a: &Tensor, b: &Tensor| a.off() < b.off() + b.numel() && b.off() < a.off() + a.numel();
        let fits = self.pairs.len() < super::ops::CONCAT_PARTS
            && self
                .pairs
                .iter()
                .all(|(a, _)| a.same_buffer(&acc) && !overlaps(a, &acc));
        if !fits {
            self.flush()?;
        }
        self.pairs.push((acc, g));
        Ok(())
    }

    fn flush(&mut self) -> Result<()> {
        let pairs = std::mem::take(&mut self.pairs);
        let refs: Vec<(&Tensor, &Tensor)> = pairs.iter().map(|(a, g)| (a, g)).collect();
        super::ops::accumulate_parts(&refs)
    }
}
