//! GPU buffers pooled by size class, so that a steady-state step creates no new buffers.
//!
//! Size classes are quarter octaves (256 B, 320 B, 384 B, 448 B, 512 B, 640 B, …): at most 25 %
//! waste. A buffer returns to its class's free list when the last tensor viewing it drops.
//! Each buffer remembers the last recording epoch (submit) that bound it: `queue.write_buffer`
//! runs before every command of the next submit, so an upload may only take a buffer that no
//! still-unsubmitted command touches.

use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::rc::Rc;

pub(crate) const STORAGE_USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    // `matmul_packed` reads its operand tiles through uniform bindings of pooled buffers.
    .union(wgpu::BufferUsages::UNIFORM)
    .union(wgpu::BufferUsages::COPY_SRC)
    .union(wgpu::BufferUsages::COPY_DST);

/// Counters for tests and diagnostics.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PoolStats {
    /// Storage buffers ever created.
    pub created: u64,
    /// Readback staging buffers ever created.
    pub staging_created: u64,
    /// Bytes in buffers currently held by tensors.
    pub live_bytes: u64,
    /// Bytes in all pooled buffers, free or live.
    pub total_bytes: u64,
    /// Buffers in the free lists.
    pub free_buffers: u64,
    /// The most bytes held by tensors at once so far.
    pub peak_live_bytes: u64,
}

#[derive(Default)]
pub(crate) struct PoolState {
    free: HashMap<u64, Vec<(wgpu::Buffer, u64)>>,
    staging: HashMap<u64, Vec<wgpu::Buffer>>,
    pub(crate) stats: PoolStats,
}

/// One pooled storage buffer; dropping it hands the raw buffer back to the pool.
pub(crate) struct GpuBuffer {
    raw: Option<wgpu::Buffer>,
    pub(crate) class: u64,
    /// Last epoch in which a recorded command bound this buffer (or an upload wrote it).
    pub(crate) last_use: Cell<u64>,
    pool: Rc<RefCell<PoolState>>,
}

impl GpuBuffer {
    pub(crate) fn raw(&self) -> &wgpu::Buffer {
        // Only `Drop` takes the buffer out.
        self.raw.as_ref().expect("buffer present until drop")
    }
}

impl Drop for GpuBuffer {
    fn drop(&mut self) {
        if let Some(raw) = self.raw.take() {
            let mut p = self.pool.borrow_mut();
            p.stats.live_bytes -= self.class;
            p.stats.free_buffers += 1;
            p.free
                .entry(self.class)
                .or_default()
                .push((raw, self.last_use.get()));
        }
    }
}

/// The size class holding `bytes`, never above `cap` unless `bytes` itself is.
pub(crate) fn size_class(bytes: u64, cap: u64) -> u64 {
    let b = bytes.max(4);
    let class = if b <= 256 {
        256
    } else {
        let e = 63 - b.leading_zeros() as u64;
        let step = (1u64 << e) / 4;
        b.div_ceil(step) * step
    };
    if class > cap {
        b.div_ceil(4) * 4
    } else {
        class
    }
}

pub(crate) struct Pool {
    pub(crate) state: Rc<RefCell<PoolState>>,
}

impl Pool {
    pub(crate) fn new() -> Pool {
        Pool {
            state: Rc::new(RefCell::new(PoolState::default())),
        }
    }

    /// A buffer of at least `bytes`. With `for_upload`, only buffers unused since before `epoch`.
    pub(crate) fn take(
        &self,
        device: &wgpu::Device,
        bytes: u64,
        cap: u64,
        epoch: u64,
        for_upload: bool,
    ) -> GpuBuffer {
        let class = size_class(bytes, cap);
        let mut st = self.state.borrow_mut();
        let reused = st.free.get_mut(&class).and_then(|list| {
            let pos = if for_upload {
                list.iter().rposition(|(_, last)| *last < epoch)
            } else if list.is_empty() {
                None
            } else {
                Some(list.len() - 1)
            };
            pos.map(|i| list.swap_remove(i))
        });
        let (raw, last) = match reused {
            Some(b) => {
                st.stats.free_buffers -= 1;
                b
            }
            None => {
                st.stats.created += 1;
                st.stats.total_bytes += class;
                let raw = device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("pooled"),
                    size: class,
                    usage: STORAGE_USAGE,
                    mapped_at_creation: false,
                });
                (raw, 0)
            }
        };
        st.stats.live_bytes += class;
        st.stats.peak_live_bytes = st.stats.peak_live_bytes.max(st.stats.live_bytes);
        GpuBuffer {
            raw: Some(raw),
            class,
            last_use: Cell::new(last),
            pool: self.state.clone(),
        }
    }

    /// A MAP_READ staging buffer of at least `bytes`; give it back with `put_staging`.
    pub(crate) fn take_staging(&self, device: &wgpu::Device, bytes: u64) -> (wgpu::Buffer, u64) {
        let class = size_class(bytes, u64::MAX);
        let mut st = self.state.borrow_mut();
        if let Some(b) = st.staging.get_mut(&class).and_then(|l| l.pop()) {
            return (b, class);
        }
        st.stats.staging_created += 1;
        let b = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback staging"),
            size: class,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        (b, class)
    }

    pub(crate) fn put_staging(&self, b: wgpu::Buffer, class: u64) {
        self.state
            .borrow_mut()
            .staging
            .entry(class)
            .or_default()
            .push(b);
    }

    pub(crate) fn stats(&self) -> PoolStats {
        self.state.borrow().stats
    }

    /// Frees every buffer in the free lists (memory back to the driver).
    pub(crate) fn trim(&self) {
        let mut st = self.state.borrow_mut();
        let freed: u64 = st.free.iter().map(|(c, l)| c * l.len() as u64).sum();
        st.stats.total_bytes -= freed;
        st.stats.free_buffers = 0;
        st.free.clear();
        st.staging.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::size_class;

    #[test]
    fn size_classes_are_quarter_octaves_and_respect_the_cap() {
        assert_eq!(size_class(1, u64::MAX), 256);
        assert_eq!(size_class(256, u64::MAX), 256);
        assert_eq!(size_class(257, u64::MAX), 320);
        assert_eq!(size_class(512, u64::MAX), 512);
        assert_eq!(size_class(513, u64::MAX), 640);
        assert_eq!(size_class(1000, u64::MAX), 1024);
        // Over the cap the exact size (rounded to 4 bytes) is used instead.
        assert_eq!(size_class(1001, 1000), 1004);
        for b in [5u64, 300, 4097, 1 << 20, (1 << 20) + 3] {
            let c = size_class(b, u64::MAX);
            assert!(c >= b && c as f64 <= b as f64 * 1.25 + 256.0, "{b} -> {c}");
        }
    }
}
