//! The one error type of the crate. Every message names the problem and, where there is one,
//! the fix: these reach users of `emerald-wgpu` directly.

use std::fmt;

#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// No adapter at all, or none matching the user's choice.
    NoAdapter(String),
    /// The adapter refused to create a device.
    Device(String),
    /// Shapes that an op cannot take; the string says which op, which shapes, and why.
    Shape(String),
    /// A tensor larger than one binding or buffer of this adapter allows.
    TooLarge {
        tensor: String,
        bytes: u64,
        limit_name: &'static str,
        limit: u64,
        adapter: String,
    },
    /// A wgpu validation or out-of-memory error, caught at a sync point.
    Gpu(String),
    /// Anything about arguments that is not a shape (an axis out of range, a bad probability, …).
    Invalid(String),
    /// A file of a run could not be written (a full disk, a quota, an I/O error): which
    /// file, what it needed and what is free.
    Disk(String),
    /// Something another process holds (a run directory a trainer has locked): who holds
    /// it and what to do. The binary exits with `IN_USE_EXIT_CODE` for it.
    InUse(String),
    /// A window was asked for where there is no display: what is missing and how to get one.
    NoDisplay(String),
}

/// The exit status for `Error::InUse`: sysexits' EX_TEMPFAIL (a temporary failure: the
/// same command may succeed later), so a script can tell "busy" from "wrong" (1) and from
/// a bad command line (2, clap's).
pub const IN_USE_EXIT_CODE: u8 = 75;

pub type Result<T, E = Error> = std::result::Result<T, E>;

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::NoAdapter(s) => write!(f, "no usable GPU adapter: {s}"),
            Error::Device(s) => write!(f, "could not open the GPU device: {s}"),
            Error::Shape(s) => write!(f, "shape error: {s}"),
            Error::TooLarge {
                tensor,
                bytes,
                limit_name,
                limit,
                adapter,
            } => write!(
                f,
                "tensor `{tensor}` needs {} but `{limit_name}` of adapter `{adapter}` is {}; \
                 use a smaller batch or split the tensor into pieces under the limit",
                human_bytes(*bytes),
                human_bytes(*limit)
            ),
            Error::Gpu(s) => write!(f, "GPU error: {s}"),
            Error::Invalid(s) => write!(f, "invalid argument: {s}"),
            Error::Disk(s) => write!(f, "cannot write the run: {s}"),
            Error::InUse(s) | Error::NoDisplay(s) => write!(f, "{s}"),
        }
    }
}

impl std::error::Error for Error {}

/// `1536` → `1.5 KiB`; exact byte counts are kept in parentheses for large values.
pub fn human_bytes(b: u64) -> String {
    const U: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = b as f64;
    let mut i = 0;
    while v >= 1024.0 && i + 1 < U.len() {
        v /= 1024.0;
        i += 1;
    }
    if i == 0 {
        format!("{b} B")
    } else {
        format!("{v:.1} {} ({b} bytes)", U[i])
    }
}
