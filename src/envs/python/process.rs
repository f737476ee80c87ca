//! One worker process: spawned with piped stdin/stdout/stderr; a reader thread turns its
//! stdout into frames (so a reply can be awaited with a timeout: a hung worker is detected,
//! not waited on forever), another keeps the last few KiB of its stderr for error messages.

use super::protocol::{self, MAX_BODY};
use std::collections::VecDeque;
use std::io::{Read, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Bytes of stderr kept for messages.
const STDERR_TAIL: usize = 4096;

/// How to start a worker.
#[derive(Debug, Clone)]
pub struct WorkerCommand {
    pub program: PathBuf,
    pub args: Vec<String>,
    /// A short name for messages (`crafter-py seed 3`).
    pub label: String,
}

pub(crate) struct Process {
    child: Child,
    stdin: Option<ChildStdin>,
    frames: Receiver<Result<Vec<u8>, String>>,
    stderr: Arc<Mutex<VecDeque<u8>>>,
}

impl Process {
    pub(crate) fn spawn(cmd: &WorkerCommand) -> Result<Process, String> {
        let mut child = Command::new(&cmd.program)
            .args(&cmd.args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| format!("cannot start `{}`: {e}", cmd.program.display()))?;
        let (stdin, stdout, stderr) =
            match (child.stdin.take(), child.stdout.take(), child.stderr.take()) {
                (Some(i), Some(o), Some(e)) => (i, o, e),
                _ => {
                    let _ = child.kill();
                    return Err("the worker's pipes could not be opened".into());
                }
            };
        let (tx, frames) = channel();
        std::thread::Builder::new()
            .name("env-worker-stdout".into())
            .spawn(move || {
                let mut out = std::io::BufReader::with_capacity(1 << 16, stdout);
                loop {
                    let mut head = [0u8; 4];
                    if out.read_exact(&mut head).is_err() {
                        let _ = tx.send(Err("the worker closed its output (it exited)".into()));
                        return;
                    }
                    let n = u32::from_le_bytes(head) as usize;
                    if n > MAX_BODY {
                        let _ = tx.send(Err(format!(
                            "the worker announced a {n}-byte message (at most {MAX_BODY}); its output is not the protocol (something printed to stdout?)"
                        )));
                        return;
                    }
                    let mut body = vec![0u8; n];
                    if out.read_exact(&mut body).is_err() {
                        let _ = tx.send(Err(format!(
                            "the worker's output ended inside a {n}-byte message"
                        )));
                        return;
                    }
                    if tx.send(Ok(body)).is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| format!("cannot start a reader thread: {e}"))?;
        let tail = Arc::new(Mutex::new(VecDeque::with_capacity(STDERR_TAIL)));
        let t2 = tail.clone();
        std::thread::Builder::new()
            .name("env-worker-stderr".into())
            .spawn(move || {
                let mut err = stderr;
                let mut buf = [0u8; 1024];
                while let Ok(n) = err.read(&mut buf) {
                    if n == 0 {
                        return;
                    }
                    if let Ok(mut q) = t2.lock() {
                        q.extend(&buf[..n]);
                        let over = q.len().saturating_sub(STDERR_TAIL);
                        q.drain(..over);
                    }
                }
            })
            .map_err(|e| format!("cannot start a reader thread: {e}"))?;
        Ok(Process {
            child,
            stdin: Some(stdin),
            frames,
            stderr: tail,
        })
    }

    pub(crate) fn pid(&self) -> u32 {
        self.child.id()
    }

    pub(crate) fn send(&mut self, body: &[u8]) -> Result<(), String> {
        let stdin = self
            .stdin
            .as_mut()
            .ok_or_else(|| "the worker's input is closed".to_string())?;
        stdin
            .write_all(&protocol::frame(body))
            .and_then(|_| stdin.flush())
            .map_err(|e| format!("cannot write to the worker ({e}; it exited?)"))
    }

    pub(crate) fn recv(&mut self, timeout: Duration) -> Result<Vec<u8>, String> {
        match self.frames.recv_timeout(timeout) {
            Ok(r) => r,
            Err(RecvTimeoutError::Timeout) => Err(format!(
                "the worker did not answer within {:.0} s (hung?)",
                timeout.as_secs_f64()
            )),
            Err(RecvTimeoutError::Disconnected) => Err("the worker's output is closed".into()),
        }
    }

    /// The last lines the worker wrote to stderr (waits briefly for a dying worker's last
    /// words to arrive).
    pub(crate) fn stderr_tail(&self) -> String {
        std::thread::sleep(Duration::from_millis(50));
        let q = match self.stderr.lock() {
            Ok(q) => q.iter().copied().collect::<Vec<u8>>(),
            Err(_) => Vec::new(),
        };
        let s = String::from_utf8_lossy(&q).into_owned();
        let s = s.trim_end();
        if s.is_empty() {
            "(nothing)".into()
        } else {
            s.lines()
                .rev()
                .take(15)
                .collect::<Vec<_>>()
                .into_iter()
                .rev()
                .collect::<Vec<_>>()
                .join("\n")
        }
    }

    /// How the process ended, if it has.
    pub(crate) fn exit_status(&mut self) -> Option<String> {
        match self.child.try_wait() {
            Ok(Some(s)) => Some(s.to_string()),
            _ => None,
        }
    }

    pub(crate) fn kill(&mut self) {
        self.stdin = None;
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Asks the worker to exit; kills it if it does not within a second.
    pub(crate) fn close(&mut self) {
        let _ = self.send(&protocol::close_request());
        self.stdin = None;
        for _ in 0..100 {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        self.kill();
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        self.close();
    }
}
