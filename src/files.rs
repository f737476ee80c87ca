//! Files written whole or not at all.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// A temporary name beside `path` that no other writer uses: the process id alone is not
/// enough, since test threads (and the trainer's threads) share it and would rename each
/// other's file away.
pub(crate) fn temporary_beside(path: &Path) -> PathBuf {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    let name = path
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.{}.{n}.tmp", std::process::id()))
}

/// Writes `bytes` to `path` atomically: a unique temporary file beside it, flushed to the disk,
/// then renamed into place, so a reader sees the old contents or the new, never a part. The
/// temporary file is removed when any step fails.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = temporary_beside(path);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Whether an I/O error is the file system being full (ENOSPC) or over a quota (EDQUOT).
pub fn is_no_space(e: &std::io::Error) -> bool {
    e.kind() == std::io::ErrorKind::StorageFull
        || e.kind() == std::io::ErrorKind::QuotaExceeded
        || matches!(e.raw_os_error(), Some(28 | 122))
}

/// Bytes free to an unprivileged writer on the file system holding `path` (statvfs); `None`
/// where it cannot be read.
#[cfg(unix)]
pub fn free_space(path: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(path.as_os_str().as_bytes()).ok()?;
    // SAFETY: a zeroed statvfs is a valid out-parameter; `c` is a NUL-terminated path.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    (r == 0).then(|| st.f_bavail as u64 * st.f_frsize as u64)
}

#[cfg(not(unix))]
pub fn free_space(_: &Path) -> Option<u64> {
    None
}

/// The free space on `path`'s file system, for messages ("unknown" where it cannot be read).
pub fn free_text(path: &Path) -> String {
    free_space(path).map_or_else(|| "an unknown amount".into(), crate::error::human_bytes)
}

/// Reserves disk blocks for bytes [offset, offset + len) of `file`, so that writing them
/// later (through a memory map, where a full disk is SIGBUS, not an error) cannot fail for
/// space. Linux: posix_fallocate; elsewhere nothing is reserved.
#[cfg(target_os = "linux")]
pub fn reserve(file: &std::fs::File, offset: u64, len: u64) -> std::io::Result<()> {
    use std::os::unix::io::AsRawFd;
    if len == 0 {
        return Ok(());
    }
    // SAFETY: a valid open descriptor; posix_fallocate returns an errno, not -1.
    let r = unsafe {
        libc::posix_fallocate(file.as_raw_fd(), offset as libc::off_t, len as libc::off_t)
    };
    match r {
        0 => Ok(()),
        e => Err(std::io::Error::from_raw_os_error(e)),
    }
}

#[cfg(not(target_os = "linux"))]
pub fn reserve(_: &std::fs::File, _: u64, _: u64) -> std::io::Result<()> {
    Ok(())
}

/// The error for a run's write that failed: which file, what it needed and what is free.
pub fn write_error(what: &str, path: &Path, needed: u64, e: &std::io::Error) -> crate::Error {
    crate::Error::Disk(write_failure(what, path, needed, e))
}

/// `write_error`'s message, for callers that add to it.
pub fn write_failure(what: &str, path: &Path, needed: u64, e: &std::io::Error) -> String {
    let dir = path.parent().unwrap_or(path);
    let space = if is_no_space(e) {
        format!(
            " — the disk is full: it needs {}, the file system has {} free",
            crate::error::human_bytes(needed),
            free_text(dir)
        )
    } else {
        String::new()
    };
    format!("{what} {}: {e}{space}", path.display())
}

/// An exclusive lock on a run directory (`run.lock`, holding the holder's pid on its first
/// line and the Unix time it took the lock on its second): an OS file lock, so the kernel
/// releases it when the process ends, however it ends — a SIGKILLed trainer leaves no stale
/// lock. Held as long as this value lives.
#[derive(Debug)]
pub struct DirLock {
    _file: std::fs::File,
}

/// The lock file of a run directory.
pub fn lock_path(dir: &Path) -> PathBuf {
    dir.join("run.lock")
}

/// `95` → `1 min 35 s`: how long ago, for people.
fn ago(secs: u64) -> String {
    match secs {
        0..60 => format!("{secs} s"),
        60..3600 => format!("{} min {} s", secs / 60, secs % 60),
        _ => format!("{} h {} min", secs / 3600, secs % 3600 / 60),
    }
}

fn unix_now() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// The refusal for a run directory another process holds, from its lock file's text.
fn in_use(dir: &Path, path: &Path, held: &str) -> crate::Error {
    let mut lines = held.lines().map(str::trim);
    let pid = lines.next().unwrap_or("").to_string();
    let since = lines
        .next()
        .and_then(|t| t.parse::<u64>().ok())
        .map(|t| format!("started {} ago; ", ago(unix_now().saturating_sub(t))))
        .unwrap_or_default();
    let (who, stop) = if pid.is_empty() {
        ("another process".to_string(), "stop it first".to_string())
    } else {
        (
            format!("process {pid}"),
            format!("stop it first (`kill {pid}` checkpoints and exits)"),
        )
    };
    crate::Error::InUse(format!(
        "{} is in use: {who} is training it ({since}it holds {}). A second trainer would \
         overwrite its checkpoints: {stop}, or train into another --run-dir. eval, dream, \
         plot and play can read the run meanwhile",
        dir.display(),
        path.display()
    ))
}

/// Takes `dir`'s lock, or says who holds it (`Error::InUse`).
pub fn lock_dir(dir: &Path) -> crate::Result<DirLock> {
    use std::io::{Read, Seek};
    let path = lock_path(dir);
    let err = |e: std::io::Error| write_error("cannot take the run's lock", &path, 64, &e);
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(err)?;
    match f.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let mut held = String::new();
            let _ = f.read_to_string(&mut held);
            return Err(in_use(dir, &path, &held));
        }
        Err(std::fs::TryLockError::Error(e)) => return Err(err(e)),
    }
    f.set_len(0).map_err(err)?;
    f.rewind().map_err(err)?;
    write!(f, "{}\n{}\n", std::process::id(), unix_now()).map_err(err)?;
    f.flush().map_err(err)?;
    Ok(DirLock { _file: f })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writers_in_many_threads_never_collide() {
        let dir = std::env::temp_dir().join(format!("emerald-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("shared.txt");
        let threads: Vec<_> = (0..8)
            .map(|i| {
                let path = path.clone();
                std::thread::spawn(move || {
                    for _ in 0..50 {
                        write_atomic(&path, format!("writer {i}").as_bytes()).unwrap();
                    }
                })
            })
            .collect();
        for t in threads {
            t.join().unwrap();
        }
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("writer "), "{text}");
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(left.len(), 1, "no temporary file is left behind");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_lock_written_by_an_older_binary_or_half_written_is_still_read() {
        let (d, p) = (Path::new("runs/x"), Path::new("runs/x/run.lock"));
        let e = in_use(d, p, "192").to_string();
        assert!(
            e.starts_with(
                "runs/x is in use: process 192 is training it (it holds runs/x/run.lock)"
            ),
            "{e}"
        );
        let e = in_use(d, p, "").to_string();
        assert!(e.contains("another process is training it"), "{e}");
        assert!(!e.contains("kill"), "{e}");
        let t = unix_now() - 3 * 3600 - 125;
        let e = in_use(d, p, &format!("192\n{t}\n")).to_string();
        assert!(e.contains("(started 3 h 2 min ago; it holds"), "{e}");
        assert_eq!(ago(59), "59 s");
        assert_eq!(ago(95), "1 min 35 s");
    }

    #[test]
    fn a_directory_lock_is_exclusive_names_its_holder_and_ends_with_its_value() {
        let dir = std::env::temp_dir().join(format!("emerald-files-lock-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let held = lock_dir(&dir).expect("first lock");
        let e = lock_dir(&dir).expect_err("a second lock is refused");
        assert!(matches!(e, crate::Error::InUse(_)), "{e:?}");
        let e = e.to_string();
        let want = format!(
            "{} is in use: process {} is training it (started ",
            dir.display(),
            std::process::id()
        );
        assert!(e.starts_with(&want), "{e}");
        assert!(e.contains("another --run-dir"), "{e}");
        assert!(!e.contains("  "), "one space between words: {e}");
        drop(held);
        let _again = lock_dir(&dir).expect("free once dropped");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn free_space_reads_the_file_system_and_full_disks_are_recognised() {
        assert!(free_space(&std::env::temp_dir()).is_some_and(|b| b > 0));
        let full = std::io::Error::from_raw_os_error(28);
        assert!(is_no_space(&full));
        assert!(!is_no_space(&std::io::Error::from_raw_os_error(2)));
        let msg = write_error("writing", Path::new("/tmp/x"), 2048, &full).to_string();
        assert!(
            msg.contains("needs 2.0 KiB") && msg.contains("free"),
            "{msg}"
        );
    }

    #[test]
    fn a_failed_write_leaves_nothing_behind() {
        let dir = std::env::temp_dir().join(format!("emerald-files-fail-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // Renaming a file onto a non-empty directory fails after the temporary file is written.
        let target = dir.join("occupied");
        std::fs::create_dir_all(target.join("inside")).unwrap();
        assert!(write_atomic(&target, b"x").is_err());
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(left.len(), 1, "only the directory remains");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
