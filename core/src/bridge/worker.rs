//! One worker process: a Python interpreter running `worker.py` with one environment, spoken to over
//! its stdin and stdout, with a deadline on every reply.
//!
//! Replies are read in the calling thread with `poll(2)` and a deadline, so that waiting can time out
//! without a reader thread (a thread hand-off per step costs two more context switches: measured in
//! `BENCHMARKS.md`). Whatever goes wrong (the process exits, a reply is late or malformed) kills the process,
//! and every later call returns the same fault. Dropping the worker kills the process too; the script
//! also exits by itself when its parent goes away (its stdin closes, and a watchdog thread notices a
//! new parent process id even in the middle of a step).

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::fd::AsRawFd;
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::protocol::{self, MAX_FRAME};
use crate::env::{EnvFault, FaultKind};

/// The worker script, run with `python -c` so the binaries need no file beside them.
const WORKER_SOURCE: &str = include_str!("worker.py");
/// Lines of the worker's stderr kept for error messages.
const STDERR_LINES: usize = 12;

/// A running worker process.
pub(super) struct Worker {
    name: String,
    child: Child,
    stdin: ChildStdin,
    stdout: ChildStdout,
    stderr: Arc<Mutex<VecDeque<String>>>,
    broken: Option<EnvFault>,
}

impl Worker {
    /// Starts `python` on the worker script.
    pub(super) fn spawn(
        name: &str,
        python: &std::path::Path,
        python_path: &[std::path::PathBuf],
    ) -> Result<Self, EnvFault> {
        let mut command = Command::new(python);
        if !python_path.is_empty() {
            let mut paths = python_path.to_vec();
            if let Some(old) = std::env::var_os("PYTHONPATH") {
                paths.extend(std::env::split_paths(&old));
            }
            let joined = std::env::join_paths(paths)
                .map_err(|e| EnvFault::new(name, FaultKind::Unavailable, e.to_string()))?;
            command.env("PYTHONPATH", joined);
        }
        let mut child = command
            .arg("-c")
            .arg(WORKER_SOURCE)
            .env("PYTHONDONTWRITEBYTECODE", "1")
            .env("PYGAME_HIDE_SUPPORT_PROMPT", "1")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| {
                EnvFault::new(
                    name,
                    FaultKind::Unavailable,
                    format!(
                        "cannot start {}: {e}; {}",
                        python.display(),
                        super::SETUP_HINT
                    ),
                )
            })?;
        let stdin = child.stdin.take().expect("piped stdin");
        let stdout = child.stdout.take().expect("piped stdout");
        let stderr_pipe = child.stderr.take().expect("piped stderr");
        let stderr = Arc::new(Mutex::new(VecDeque::new()));
        let tail = stderr.clone();
        std::thread::Builder::new()
            .name("bridge-stderr".into())
            .spawn(move || {
                for line in BufReader::new(stderr_pipe).lines() {
                    let Ok(line) = line else { break };
                    // pybullet prints its argv on connecting; it says nothing.
                    if line.trim().is_empty() || line.starts_with("argv[0]=") {
                        continue;
                    }
                    let mut t = tail.lock().unwrap_or_else(|e| e.into_inner());
                    if t.len() == STDERR_LINES {
                        t.pop_front();
                    }
                    t.push_back(line);
                }
            })
            .map_err(|e| EnvFault::new(name, FaultKind::Unavailable, e.to_string()))?;
        Ok(Self {
            name: name.to_owned(),
            child,
            stdin,
            stdout,
            stderr,
            broken: None,
        })
    }

    /// The fault that broke this worker, if one did.
    pub(super) fn broken(&self) -> Option<&EnvFault> {
        self.broken.as_ref()
    }

    /// Sends `frame` and waits at most `timeout` for the reply's payload. The worker's own error
    /// message is a `Failed` fault that leaves the worker usable; any other failure breaks it.
    pub(super) fn call(&mut self, frame: &[u8], timeout: Duration) -> Result<Vec<u8>, EnvFault> {
        if let Some(f) = &self.broken {
            return Err(f.clone());
        }
        if let Err(e) = self.stdin.write_all(frame).and_then(|_| self.stdin.flush()) {
            return Err(self.died(format!("cannot write to it: {e}")));
        }
        let reply = match read_frame(&mut self.stdout, Instant::now() + timeout) {
            Ok(reply) => reply,
            Err(e) if e.kind() == std::io::ErrorKind::InvalidData => {
                return Err(self.fail(FaultKind::Malformed, e.to_string()));
            }
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                return Err(self.fail(
                    FaultKind::Timeout,
                    format!(
                        "no reply within {} ms; its process was killed",
                        timeout.as_millis()
                    ),
                ));
            }
            Err(e) => return Err(self.died(format!("its output ended: {e}"))),
        };
        match protocol::split_reply(&reply) {
            Ok(Ok(_)) => {
                let mut reply = reply;
                reply.remove(0);
                Ok(reply)
            }
            Ok(Err(message)) => Err(EnvFault::new(&self.name, FaultKind::Failed, message)),
            Err(e) => Err(self.fail(FaultKind::Malformed, e)),
        }
    }

    /// Breaks the worker with a fault of `kind` (killing its process) and returns the fault.
    pub(super) fn fail(&mut self, kind: FaultKind, message: String) -> EnvFault {
        self.kill();
        let fault = EnvFault::new(&self.name, kind, message);
        self.broken = Some(fault.clone());
        fault
    }

    fn died(&mut self, what: String) -> EnvFault {
        // Give the process a moment to finish writing its traceback and exit.
        let status = (0..20).find_map(|_| match self.child.try_wait() {
            Ok(Some(s)) => Some(s.to_string()),
            Ok(None) => {
                std::thread::sleep(Duration::from_millis(10));
                None
            }
            Err(_) => Some("unknown status".into()),
        });
        std::thread::sleep(Duration::from_millis(20));
        let tail = self.stderr_tail();
        let mut message = format!(
            "its process {} ({what})",
            status.map_or("stopped answering".into(), |s| format!("exited: {s}"))
        );
        if !tail.is_empty() {
            message.push_str("; its last output: ");
            message.push_str(&tail);
        }
        self.fail(FaultKind::Died, message)
    }

    /// The last lines the worker wrote to stderr, joined.
    pub(super) fn stderr_tail(&self) -> String {
        let t = self.stderr.lock().unwrap_or_else(|e| e.into_inner());
        t.iter().cloned().collect::<Vec<_>>().join(" | ")
    }

    /// The worker's process id.
    pub(super) fn pid(&self) -> u32 {
        self.child.id()
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.kill();
    }
}

/// One reply frame, read by `deadline` (`TimedOut` past it, `InvalidData` for a bad length,
/// `UnexpectedEof` when the pipe closes).
fn read_frame(r: &mut ChildStdout, deadline: Instant) -> std::io::Result<Vec<u8>> {
    let mut len = [0u8; 4];
    read_exact_by(r, &mut len, deadline)?;
    let len = u32::from_le_bytes(len) as usize;
    if len == 0 || len > MAX_FRAME {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("reply frame of {len} bytes"),
        ));
    }
    let mut buf = vec![0u8; len];
    read_exact_by(r, &mut buf, deadline)?;
    Ok(buf)
}

fn read_exact_by(r: &mut ChildStdout, buf: &mut [u8], deadline: Instant) -> std::io::Result<()> {
    let mut got = 0;
    while got < buf.len() {
        wait_readable(r, deadline)?;
        match r.read(&mut buf[got..]) {
            Ok(0) => return Err(std::io::ErrorKind::UnexpectedEof.into()),
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

/// Waits until the pipe has bytes (or is closed), or fails with `TimedOut` at `deadline`.
#[allow(unsafe_code)]
fn wait_readable(r: &ChildStdout, deadline: Instant) -> std::io::Result<()> {
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(std::io::ErrorKind::TimedOut.into());
        }
        let mut fd = libc::pollfd {
            fd: r.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ms = left.as_millis().clamp(1, i32::MAX as u128) as libc::c_int;
        // SAFETY: one valid pollfd for a descriptor this process owns, for the duration of the call.
        let n = unsafe { libc::poll(&mut fd, 1, ms) };
        if n > 0 {
            // Readable, or hung up / in error: the read that follows reports which.
            return Ok(());
        }
        if n < 0 {
            let e = std::io::Error::last_os_error();
            if e.kind() != std::io::ErrorKind::Interrupted {
                return Err(e);
            }
        }
    }
}
