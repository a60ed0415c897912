//! The environment bridge: environments of the Python ecosystem (PyBullet's locomotion tasks, any
//! Gymnasium environment) behind core's [`Env`] trait, so that the algorithms, the learner's run loop
//! and the server's demonstrations use them unchanged.
//!
//! Each bridged environment is a worker process (`python -c` on the embedded `worker.py`) holding one
//! environment, spoken to over its stdin and stdout with a small binary protocol ([`protocol`]). A
//! process per environment, rather than an interpreter embedded in this process, because Python steps
//! one environment at a time per interpreter (the GIL): separate processes are what lets several
//! environments step in parallel on several cores, and a crashed or hung environment is then a process
//! to kill, not a corrupted server. The protocol costs a pipe round trip per step, measured in
//! `BENCHMARKS.md` against the raw Python loop.
//!
//! - [`BridgeSpec`]: what to run (`bullet` class or `gym` id, keyword arguments).
//! - [`python`]: which interpreter (`STAGGER_PYTHON`, else the project's `.venv`), and the clear
//!   error that says how to make one.
//! - [`BridgedEnv`]: the [`Env`]; every reply is checked (lengths, finite values) and has a deadline
//!   (`STAGGER_BRIDGE_TIMEOUT_MS`, default 10 s per step, 60 s to start).
//! - Idle workers are kept in a process-wide pool per spec, so a new environment (a demonstration, an
//!   evaluation thread) reuses a started process instead of paying the interpreter's start-up.

pub mod protocol;
mod worker;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};
use std::time::Duration;

use crate::env::{Env, EnvFault, FaultKind, Step};
use crate::space::{Action, Space};
use worker::Worker;

/// What a bridged environment runs.
#[derive(Debug, Clone, PartialEq)]
pub struct BridgeSpec {
    /// Name used in errors and in the catalogue.
    pub name: String,
    /// `bullet` (a class of `pybullet_envs.gym_locomotion_envs`) or `gym` (a Gymnasium id).
    pub kind: BridgeKind,
    /// The class name or Gymnasium id.
    pub id: String,
    /// Keyword arguments for the constructor or `gymnasium.make`.
    pub kwargs: serde_json::Value,
    /// Folders put first on the worker's `PYTHONPATH` (modules of one's own environments, imported
    /// by ids such as `my_module:MyEnv-v0`); the worker otherwise inherits this process's variables.
    pub python_path: Vec<PathBuf>,
}

/// The two families of bridged environments.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BridgeKind {
    /// `pybullet_envs.gym_locomotion_envs.<id>`, old gym API: `seed(s)` then `reset()`.
    Bullet,
    /// `gymnasium.make(<id>, **kwargs)` without its wrappers: `reset(seed=s)`.
    Gym,
}

impl BridgeKind {
    fn as_str(self) -> &'static str {
        match self {
            BridgeKind::Bullet => "bullet",
            BridgeKind::Gym => "gym",
        }
    }
}

impl BridgeSpec {
    /// `gym:<id>` or `gym:<id>{json kwargs}` as a spec; `None` for a name without the `gym:` prefix.
    pub fn parse_gym(name: &str) -> Option<Result<Self, String>> {
        let rest = name.strip_prefix("gym:")?;
        let (id, kwargs) = match rest.find('{') {
            Some(i) => (&rest[..i], &rest[i..]),
            None => (rest, "{}"),
        };
        if id.is_empty() || id.chars().any(|c| c.is_whitespace()) {
            return Some(Err(format!("`{name}`: expected gym:<Gymnasium id>")));
        }
        Some(match serde_json::from_str::<serde_json::Value>(kwargs) {
            Ok(v) if v.is_object() => Ok(Self {
                name: name.to_owned(),
                kind: BridgeKind::Gym,
                id: id.to_owned(),
                kwargs: v,
                python_path: Vec::new(),
            }),
            _ => Err(format!(
                "`{name}`: the keyword arguments after the id must be a JSON object"
            )),
        })
    }
}

/// The variable that names the Python interpreter of the bridge.
pub const PYTHON_VAR: &str = "STAGGER_PYTHON";
/// The variable that sets the reply deadline of a reset or a step, in milliseconds.
pub const TIMEOUT_VAR: &str = "STAGGER_BRIDGE_TIMEOUT_MS";
/// What to run to make the bridge's Python environment.
pub const SETUP_HINT: &str = "run scripts/python-env from the repository (it makes .venv with the pinned \
     pybullet, gymnasium and numpy), or set STAGGER_PYTHON to a Python that has them";

/// The interpreter of the bridge: `$STAGGER_PYTHON`, else the repository's `.venv/bin/python` (as
/// built; a binary moved elsewhere needs the variable). The error says what to run.
pub fn python() -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os(PYTHON_VAR) {
        let p = PathBuf::from(p);
        return if p.exists() {
            Ok(p)
        } else {
            Err(format!(
                "{PYTHON_VAR}={} does not exist; {SETUP_HINT}",
                p.display()
            ))
        };
    }
    let venv = default_venv_python();
    if venv.exists() {
        Ok(venv)
    } else {
        Err(format!(
            "no Python environment for the environment bridge at {}; {SETUP_HINT}",
            venv.display()
        ))
    }
}

/// `<repository>/.venv/bin/python`, from where this crate was built.
pub fn default_venv_python() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap_or(Path::new("."))
        .join(".venv/bin/python")
}

fn timeout_from_env(default: Duration) -> Duration {
    std::env::var(TIMEOUT_VAR)
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
        .filter(|&ms| ms > 0)
        .map_or(default, Duration::from_millis)
}

/// Deadline of a reset or step reply.
fn step_timeout() -> Duration {
    timeout_from_env(Duration::from_secs(10))
}

/// Deadline of the make reply (importing pybullet and loading a robot take about half a second).
fn start_timeout() -> Duration {
    step_timeout().max(Duration::from_secs(60))
}

/// How a worker is started and waited for; the defaults come from the environment variables.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct BridgeOptions {
    /// The interpreter (default: [`python`]).
    pub python: Option<PathBuf>,
    /// Deadline of a reset or step reply (default: `STAGGER_BRIDGE_TIMEOUT_MS`, else 10 s).
    pub step_timeout: Option<Duration>,
}

/// An environment in a worker process.
pub struct BridgedEnv {
    spec: BridgeSpec,
    worker: Option<Worker>,
    step_timeout: Duration,
    observation_space: Space,
    action_space: Space,
    max_episode_steps: Option<usize>,
}

impl std::fmt::Debug for BridgedEnv {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BridgedEnv")
            .field("spec", &self.spec)
            .finish_non_exhaustive()
    }
}

impl BridgedEnv {
    /// An environment for `spec`: an idle worker of the pool, or a new process.
    pub fn new(spec: &BridgeSpec) -> Result<Self, EnvFault> {
        Self::with_options(spec, &BridgeOptions::default())
    }

    /// [`BridgedEnv::new`] with an interpreter or deadline of one's own (a given interpreter always
    /// starts a new process).
    pub fn with_options(spec: &BridgeSpec, options: &BridgeOptions) -> Result<Self, EnvFault> {
        let step_timeout = options.step_timeout.unwrap_or_else(step_timeout);
        if options.python.is_none()
            && let Some(env) = pool_take(spec, step_timeout)
        {
            return Ok(env);
        }
        let python = match &options.python {
            Some(p) => p.clone(),
            None => python().map_err(|m| EnvFault::new(&spec.name, FaultKind::Unavailable, m))?,
        };
        let mut worker = Worker::spawn(&spec.name, &python, &spec.python_path)?;
        let reply = worker
            .call(
                &protocol::make_request(spec.kind.as_str(), &spec.id, &spec.kwargs),
                start_timeout(),
            )
            .map_err(|mut f| {
                // A refused make is the environment being unavailable, not a failed step.
                if f.kind == FaultKind::Failed {
                    f.kind = FaultKind::Unavailable;
                }
                f
            })?;
        let (observation_space, action_space, max_episode_steps) =
            protocol::parse_spaces(&reply)
                .map_err(|m| EnvFault::new(&spec.name, FaultKind::Malformed, m))?;
        Ok(Self {
            spec: spec.clone(),
            worker: Some(worker),
            step_timeout,
            observation_space,
            action_space,
            max_episode_steps,
        })
    }

    /// The time limit Gymnasium registers for the environment, if any.
    pub fn max_episode_steps(&self) -> Option<usize> {
        self.max_episode_steps
    }

    /// The spec it runs.
    pub fn spec(&self) -> &BridgeSpec {
        &self.spec
    }

    /// Process id of its worker (for tests that kill it).
    pub fn worker_pid(&self) -> Option<u32> {
        self.worker.as_ref().map(|w| w.pid())
    }

    fn worker(&mut self) -> &mut Worker {
        self.worker
            .as_mut()
            .expect("a bridged environment has its worker until dropped")
    }

    /// The trait's callers check actions already; a bridged environment checks again because a bad
    /// action would otherwise surface as an exception in another process.
    fn check_action(&self, action: &Action) -> Result<(), EnvFault> {
        self.action_space.check_action(action).map_err(|e| {
            EnvFault::new(
                &self.spec.name,
                FaultKind::Failed,
                format!("action {action:?} does not fit its action space: {e}"),
            )
        })
    }

    fn obs_dim(&self) -> usize {
        self.observation_space.dim()
    }
}

impl Env for BridgedEnv {
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvFault> {
        let dim = self.obs_dim();
        let timeout = self.step_timeout;
        let worker = self.worker();
        let reply = worker.call(&protocol::reset_request(seed), timeout)?;
        protocol::parse_obs(&reply, dim).map_err(|m| worker.fail(FaultKind::Malformed, m))
    }
    fn step(&mut self, action: &Action) -> Result<Step, EnvFault> {
        self.check_action(action)?;
        let dim = self.obs_dim();
        let timeout = self.step_timeout;
        let worker = self.worker();
        let reply = worker.call(&protocol::step_request(action), timeout)?;
        let (reward, terminated, truncated, obs) =
            protocol::parse_step(&reply, dim).map_err(|m| worker.fail(FaultKind::Malformed, m))?;
        Ok(Step {
            obs,
            reward,
            terminated,
            truncated,
        })
    }
}

impl Drop for BridgedEnv {
    fn drop(&mut self) {
        if let Some(worker) = self.worker.take()
            && worker.broken().is_none()
        {
            pool_put(
                &self.spec,
                Idle {
                    worker,
                    observation_space: self.observation_space.clone(),
                    action_space: self.action_space.clone(),
                    max_episode_steps: self.max_episode_steps,
                },
            );
        }
    }
}

/// An idle worker with what its make reply said.
struct Idle {
    worker: Worker,
    observation_space: Space,
    action_space: Space,
    max_episode_steps: Option<usize>,
}

/// Idle workers kept per spec: enough for every core to step one environment of each kind.
fn pool_capacity() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get())
}

fn pool() -> &'static Mutex<HashMap<String, Vec<Idle>>> {
    static POOL: OnceLock<Mutex<HashMap<String, Vec<Idle>>>> = OnceLock::new();
    POOL.get_or_init(Default::default)
}

fn pool_key(spec: &BridgeSpec) -> String {
    format!(
        "{}:{}:{}:{:?}",
        spec.kind.as_str(),
        spec.id,
        spec.kwargs,
        spec.python_path
    )
}

fn pool_take(spec: &BridgeSpec, step_timeout: Duration) -> Option<BridgedEnv> {
    let mut pool = pool().lock().unwrap_or_else(|e| e.into_inner());
    let idle = pool.get_mut(&pool_key(spec))?.pop()?;
    Some(BridgedEnv {
        spec: spec.clone(),
        worker: Some(idle.worker),
        step_timeout,
        observation_space: idle.observation_space,
        action_space: idle.action_space,
        max_episode_steps: idle.max_episode_steps,
    })
}

fn pool_put(spec: &BridgeSpec, idle: Idle) {
    let mut pool = pool().lock().unwrap_or_else(|e| e.into_inner());
    let list = pool.entry(pool_key(spec)).or_default();
    if list.len() < pool_capacity() {
        list.push(idle);
    }
}
