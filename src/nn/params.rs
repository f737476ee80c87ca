//! The parameter registry: modules declare their parameters by stable dotted names while they
//! are built; `finish` packs them into one `ParamGroup` (one optimizer), and modules look their
//! tensors up by name at run time.

use super::init::{Init, init_values};
use crate::engine::Gpu;
use crate::engine::optim::{ParamGroup, ParamInit};
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// Declared, not yet allocated, parameters.
pub struct ParamBuilder {
    seed: u64,
    prefix: Vec<String>,
    specs: Vec<(String, Vec<usize>, Init)>,
}

impl ParamBuilder {
    pub fn new(seed: u64) -> ParamBuilder {
        ParamBuilder {
            seed,
            prefix: Vec::new(),
            specs: Vec::new(),
        }
    }

    /// Runs `f` with `name.` prepended to every parameter it declares.
    pub fn scope<R>(&mut self, name: &str, f: impl FnOnce(&mut ParamBuilder) -> R) -> R {
        self.prefix.push(name.to_string());
        let r = f(self);
        self.prefix.pop();
        r
    }

    /// Declares `name` (under the current scope) and returns its full dotted name.
    pub fn declare(&mut self, name: &str, shape: &[usize], init: Init) -> String {
        let mut full = self.prefix.join(".");
        if !full.is_empty() {
            full.push('.');
        }
        full.push_str(name);
        self.specs.push((full.clone(), shape.to_vec(), init));
        full
    }

    /// Number of scalar parameters declared so far.
    pub fn numel(&self) -> usize {
        self.specs
            .iter()
            .map(|(_, s, _)| s.iter().product::<usize>())
            .sum()
    }

    /// (name, element count) of every declared parameter, in declaration order.
    pub fn listing(&self) -> Vec<(String, usize)> {
        self.specs
            .iter()
            .map(|(n, s, _)| (n.clone(), s.iter().product()))
            .collect()
    }

    /// Allocates and initialises every declared parameter in one group.
    pub fn finish(self, gpu: &Gpu, group: &str) -> Result<Params> {
        let mut seen = std::collections::HashSet::new();
        for (n, _, _) in &self.specs {
            if !seen.insert(n.as_str()) {
                return Err(Error::Invalid(format!("parameter `{n}` is declared twice")));
            }
        }
        let inits = self
            .specs
            .iter()
            .map(|(name, shape, init)| ParamInit {
                name,
                shape,
                values: init_values(*init, shape.iter().product(), self.seed, name),
            })
            .collect();
        Ok(Params {
            group: ParamGroup::new(gpu, group, inits)?,
        })
    }
}

/// The allocated parameters of one group.
pub struct Params {
    pub group: ParamGroup,
}

impl Params {
    /// The parameter named `name` (its full dotted name).
    pub fn get(&self, name: &str) -> Result<&Tensor> {
        self.group.param(name).ok_or_else(|| {
            Error::Invalid(format!(
                "no parameter named `{name}` in group `{}`",
                self.group.name()
            ))
        })
    }
}
