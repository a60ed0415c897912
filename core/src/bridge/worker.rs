//! One worker process: a Python interpreter running `worker.py` with one environment, spoken to over
//! its stdin and stdout, with a deadline on every reply.
//!
//! A reader thread moves the reply frames from the pipe to a channel, so that waiting for a reply can
//! time out. Whatever goes wrong (the process exits, a reply is late or malformed) kills the process,
//! and every later call returns the same fault. Dropping the worker kills the process too; the script
//! also exits by itself when its parent goes away (its stdin closes, and a watchdog thread notices a
//! new parent process id even in the middle of a step).

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;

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
    replies: Receiver<std::io::Result<Vec<u8>>>,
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
        let mut stdout = child.stdout.take().expect("piped stdout");
        let stderr_pipe = child.stderr.take().expect("piped stderr");
        let (tx, replies) = channel();
        std::thread::Builder::new()
            .name("bridge-reader".into())
            .spawn(move || {
                loop {
                    let r = read_frame(&mut stdout);
                    let end = r.is_err();
                    if tx.send(r).is_err() || end {
                        break;
                    }
                }
            })
            .map_err(|e| EnvFault::new(name, FaultKind::Unavailable, e.to_string()))?;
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
            replies,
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
        let reply = match self.replies.recv_timeout(timeout) {
            Ok(Ok(reply)) => reply,
            Ok(Err(e)) if e.kind() == std::io::ErrorKind::InvalidData => {
                return Err(self.fail(FaultKind::Malformed, e.to_string()));
            }
            Ok(Err(e)) => return Err(self.died(format!("its output ended: {e}"))),
            Err(RecvTimeoutError::Disconnected) => return Err(self.died("its output ended".into())),
            Err(RecvTimeoutError::Timeout) => {
                return Err(self.fail(
                    FaultKind::Timeout,
                    format!(
                        "no reply within {} ms; its process was killed",
                        timeout.as_millis()
                    ),
                ));
            }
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

fn read_frame(r: &mut impl Read) -> std::io::Result<Vec<u8>> {
    let mut len = [0u8; 4];
    r.read_exact(&mut len)?;
    let len = u32::from_le_bytes(len) as usize;
    if len == 0 || len > MAX_FRAME {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("reply frame of {len} bytes"),
        ));
    }
    let mut buf = vec![0u8; len];
    r.read_exact(&mut buf)?;
    Ok(buf)
}
