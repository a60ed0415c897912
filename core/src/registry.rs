//! The built-in catalogue: environments and experts by name, as the server and the learner use them.
//!
//! The trained expert files are embedded in the library (`include_bytes!`), so binaries work from any
//! directory; [`MlpExpert::from_path`] loads other files.
//!
//! Environments are native ports ([`ENVIRONMENTS`]), the papers' PyBullet tasks and Box2D's lunar
//! landers through the environment bridge ([`BRIDGED_ENVIRONMENTS`], each with the wrappers its expert
//! was trained with), or any Gymnasium id through the bridge as `gym:<id>` (optionally followed by
//! `gymnasium.make` keyword arguments as a JSON object: `gym:LunarLander-v3{"continuous": true}`).

use std::sync::{Arc, OnceLock};

use crate::bridge::{BridgeKind, BridgeSpec, BridgedEnv};
use crate::env::{Env, EnvFault};
use crate::envs::{
    Acrobot, CartPole, EnvError, HybridToy, HybridToyConfig, MountainCarContinuous, Pendulum, Xor,
    XorConfig, XorExpert, XorFeedback, XorFeedbackExpert, acrobot, cartpole,
    mountain_car_continuous, pendulum,
};
use crate::expert::Expert;
use crate::sb2::{MlpExpert, Sb2Error};
use crate::space::Space;
use crate::time_feature::TimeFeature;
use crate::time_limit::TimeLimit;

/// A built-in environment.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvEntry {
    /// Registry name.
    pub name: String,
    /// One-line description.
    pub description: String,
    /// Episode length limit `H` of the time-limit wrapper.
    pub horizon: usize,
    /// Observation space.
    pub observation_space: Space,
    /// Action space.
    pub action_space: Space,
}

/// A built-in expert.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpertEntry {
    /// Registry name.
    pub name: &'static str,
    /// The built-in environment it acts in, if there is one (otherwise it labels submitted states only).
    pub environment: Option<&'static str>,
    /// What it is and how well it does.
    pub description: String,
    /// Space of the states it labels.
    pub observation_space: Space,
    /// Space of its actions.
    pub action_space: Space,
    /// Its verified deterministic mean return (seeds 0..19 of the Gymnasium or PyBullet original, as
    /// `core/experts/README.md` reports), for the trained experts.
    pub verified_return: Option<f64>,
}

/// Why a registry lookup failed.
#[derive(Debug, thiserror::Error)]
pub enum RegistryError {
    /// No environment has this name.
    #[error("unknown environment `{name}`; known environments: {}", known.join(", "))]
    UnknownEnvironment {
        /// The name asked for.
        name: String,
        /// The valid names.
        known: Vec<String>,
    },
    /// No expert has this name.
    #[error("unknown expert `{name}`; known experts: {}", known.join(", "))]
    UnknownExpert {
        /// The name asked for.
        name: String,
        /// The valid names.
        known: Vec<String>,
    },
    /// An expert file failed to load.
    #[error("cannot load expert `{name}`: {source}")]
    Load {
        /// The expert's name (or path).
        name: String,
        /// The loader's error.
        source: Sb2Error,
    },
    /// A custom configuration is invalid.
    #[error(transparent)]
    Config(#[from] EnvError),
    /// A bridged environment could not be started.
    #[error(transparent)]
    Bridge(#[from] EnvFault),
    /// A `gym:` name is malformed, or a bridged environment does not fit its wrappers.
    #[error("{0}")]
    BadName(String),
}

/// Names of the built-in environments, in catalogue order.
pub const ENVIRONMENTS: [&str; 7] = [
    "xor",
    "xor-feedback",
    "hybrid-toy",
    "cartpole",
    "acrobot",
    "mountain-car-continuous",
    "pendulum",
];

/// An environment of the Python ecosystem with a built-in name, run through the bridge.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BridgedTask {
    /// Registry name (the matching expert has the same name).
    pub name: &'static str,
    /// One-line description.
    pub description: &'static str,
    /// Bullet class or Gymnasium id.
    pub kind: BridgeKind,
    /// The class name or id.
    pub id: &'static str,
    /// Keyword arguments, as JSON.
    pub kwargs: &'static str,
    /// Time limit.
    pub horizon: usize,
    /// Whether the observation gets the `1 - t/horizon` feature (the expert was trained with it).
    pub time_feature: bool,
}

/// The bridged environments with built-in names: the papers' four PyBullet tasks (pybullet 3.2.7's
/// `pybullet_envs.gym_locomotion_envs`, 1000 steps, as their experts were verified) and the two lunar
/// landers of Gymnasium's Box2D family.
pub const BRIDGED_ENVIRONMENTS: [BridgedTask; 6] = [
    BridgedTask {
        name: "hopper-bullet",
        description: "PyBullet HopperBulletEnv-v0: a one-legged robot hops forward (15 observations, 3 torques)",
        kind: BridgeKind::Bullet,
        id: "HopperBulletEnv",
        kwargs: "{}",
        horizon: 1000,
        time_feature: false,
    },
    BridgedTask {
        name: "half-cheetah-bullet",
        description: "PyBullet HalfCheetahBulletEnv-v0: a planar cheetah runs (26 observations + time feature, 6 torques)",
        kind: BridgeKind::Bullet,
        id: "HalfCheetahBulletEnv",
        kwargs: "{}",
        horizon: 1000,
        time_feature: true,
    },
    BridgedTask {
        name: "walker2d-bullet",
        description: "PyBullet Walker2DBulletEnv-v0: a planar biped walks (22 observations + time feature, 6 torques)",
        kind: BridgeKind::Bullet,
        id: "Walker2DBulletEnv",
        kwargs: "{}",
        horizon: 1000,
        time_feature: true,
    },
    BridgedTask {
        name: "ant-bullet",
        description: "PyBullet AntBulletEnv-v0: a four-legged ant walks (28 observations + time feature, 8 torques)",
        kind: BridgeKind::Bullet,
        id: "AntBulletEnv",
        kwargs: "{}",
        horizon: 1000,
        time_feature: true,
    },
    BridgedTask {
        name: "lunar-lander",
        description: "Gymnasium LunarLander-v3 (Box2D): land between the flags with four discrete engines",
        kind: BridgeKind::Gym,
        id: "LunarLander-v3",
        kwargs: "{}",
        horizon: 1000,
        time_feature: false,
    },
    BridgedTask {
        name: "lunar-lander-continuous",
        description: "Gymnasium LunarLander-v3 continuous (Box2D): land between the flags with two throttles",
        kind: BridgeKind::Gym,
        id: "LunarLander-v3",
        kwargs: r#"{"continuous": true}"#,
        horizon: 1000,
        time_feature: false,
    },
];

impl BridgedTask {
    /// The bridge spec of the task.
    pub fn spec(&self) -> BridgeSpec {
        BridgeSpec {
            name: self.name.to_owned(),
            kind: self.kind,
            id: self.id.to_owned(),
            kwargs: serde_json::from_str(self.kwargs).expect("built-in kwargs are JSON"),
            python_path: Vec::new(),
        }
    }
}

/// The bridged task with a built-in name.
pub fn bridged_task(name: &str) -> Option<&'static BridgedTask> {
    BRIDGED_ENVIRONMENTS.iter().find(|t| t.name == name)
}

/// True when `name` runs through the environment bridge (a worker process per instance).
pub fn is_bridged(name: &str) -> bool {
    bridged_task(name).is_some() || name.starts_with("gym:")
}

/// A trained expert shipped with the library.
struct EmbeddedMlp {
    name: &'static str,
    environment: Option<&'static str>,
    /// Key in the experts README and manifest.
    key: &'static str,
    bytes: &'static [u8],
    verified: &'static str,
    verified_mean: f64,
}

macro_rules! expert_file {
    ($path:literal) => {
        include_bytes!(concat!(env!("CARGO_MANIFEST_DIR"), "/experts/", $path))
    };
}

const EMBEDDED: [EmbeddedMlp; 10] = [
    EmbeddedMlp {
        name: "cartpole",
        environment: Some("cartpole"),
        key: "CartPole-v1 (ppo2)",
        bytes: expert_file!("CartPole-v1.safetensors"),
        verified: "500.00 ± 0.00",
        verified_mean: 500.00,
    },
    EmbeddedMlp {
        name: "acrobot",
        environment: Some("acrobot"),
        key: "Acrobot-v1 (ppo2)",
        bytes: expert_file!("Acrobot-v1.safetensors"),
        verified: "-80.85 ± 13.71",
        verified_mean: -80.85,
    },
    EmbeddedMlp {
        name: "mountain-car-continuous",
        environment: Some("mountain-car-continuous"),
        key: "MountainCarContinuous-v0 (ppo2)",
        bytes: expert_file!("MountainCarContinuous-v0.safetensors"),
        verified: "92.39 ± 1.35",
        verified_mean: 92.39,
    },
    EmbeddedMlp {
        name: "pendulum",
        environment: Some("pendulum"),
        key: "Pendulum-v0 (ppo2, evaluated on Pendulum-v1)",
        bytes: expert_file!("Pendulum-v0.safetensors"),
        verified: "-151.58 ± 102.80",
        verified_mean: -151.58,
    },
    EmbeddedMlp {
        name: "lunar-lander",
        environment: Some("lunar-lander"),
        key: "LunarLander-v2 (trpo, alt/trpo)",
        bytes: expert_file!("alt/trpo/LunarLander-v2.safetensors"),
        verified: "149.44 ± 95.27 on LunarLander-v3",
        verified_mean: 149.44,
    },
    EmbeddedMlp {
        name: "lunar-lander-continuous",
        environment: Some("lunar-lander-continuous"),
        key: "LunarLanderContinuous-v2 (ppo2)",
        bytes: expert_file!("LunarLanderContinuous-v2.safetensors"),
        verified: "250.22 ± 28.40 on LunarLander-v3 continuous",
        verified_mean: 250.22,
    },
    EmbeddedMlp {
        name: "hopper-bullet",
        environment: Some("hopper-bullet"),
        key: "HopperBulletEnv-v0 (ppo2)",
        bytes: expert_file!("HopperBulletEnv-v0.safetensors"),
        verified: "2510.94 ± 68.21 on pybullet 3.2.7",
        verified_mean: 2510.94,
    },
    EmbeddedMlp {
        name: "half-cheetah-bullet",
        environment: Some("half-cheetah-bullet"),
        key: "HalfCheetahBulletEnv-v0 (ppo2, time feature)",
        bytes: expert_file!("HalfCheetahBulletEnv-v0.safetensors"),
        verified: "2923.58 ± 307.25 on pybullet 3.2.7",
        verified_mean: 2923.58,
    },
    EmbeddedMlp {
        name: "walker2d-bullet",
        environment: Some("walker2d-bullet"),
        key: "Walker2DBulletEnv-v0 (ppo2, time feature)",
        bytes: expert_file!("Walker2DBulletEnv-v0.safetensors"),
        verified: "2267.70 ± 21.43 on pybullet 3.2.7",
        verified_mean: 2267.70,
    },
    EmbeddedMlp {
        name: "ant-bullet",
        environment: Some("ant-bullet"),
        key: "AntBulletEnv-v0 (trpo, time feature)",
        bytes: expert_file!("AntBulletEnv-v0.safetensors"),
        verified: "3067.09 ± 45.93 on pybullet 3.2.7",
        verified_mean: 3067.09,
    },
];

/// Names of the built-in experts, in catalogue order.
pub fn expert_names() -> Vec<&'static str> {
    let mut names: Vec<&'static str> = EMBEDDED.iter().map(|e| e.name).collect();
    names.insert(0, "hybrid-toy");
    names.insert(0, "xor-feedback");
    names.insert(0, "xor");
    names
}

fn unknown_env(name: &str) -> RegistryError {
    let mut known: Vec<String> = ENVIRONMENTS.iter().map(|s| s.to_string()).collect();
    known.extend(BRIDGED_ENVIRONMENTS.iter().map(|t| t.name.to_string()));
    known.push("hybrid-toy:<key=value,...>".into());
    known.push("gym:<Gymnasium id>".into());
    RegistryError::UnknownEnvironment {
        name: name.to_string(),
        known,
    }
}

fn unknown_expert(name: &str) -> RegistryError {
    RegistryError::UnknownExpert {
        name: name.to_string(),
        known: expert_names().iter().map(|s| s.to_string()).collect(),
    }
}

/// The embedded MLP experts, parsed once.
fn loaded() -> &'static [Result<Arc<MlpExpert>, String>] {
    static LOADED: OnceLock<Vec<Result<Arc<MlpExpert>, String>>> = OnceLock::new();
    LOADED.get_or_init(|| {
        EMBEDDED
            .iter()
            .map(|e| {
                MlpExpert::from_bytes(e.bytes)
                    .map(Arc::new)
                    .map_err(|err| err.to_string())
            })
            .collect()
    })
}

/// CartPole-v1 with its 500-step limit.
pub fn cartpole() -> TimeLimit<CartPole> {
    TimeLimit::new(CartPole::new(), cartpole::MAX_EPISODE_STEPS)
}

/// Acrobot-v1 with its 500-step limit.
pub fn acrobot() -> TimeLimit<Acrobot> {
    TimeLimit::new(Acrobot::new(), acrobot::MAX_EPISODE_STEPS)
}

/// MountainCarContinuous-v0 with its 999-step limit.
pub fn mountain_car_continuous() -> TimeLimit<MountainCarContinuous> {
    TimeLimit::new(
        MountainCarContinuous::new(),
        mountain_car_continuous::MAX_EPISODE_STEPS,
    )
}

/// Pendulum-v1 with its 200-step limit.
pub fn pendulum() -> TimeLimit<Pendulum> {
    TimeLimit::new(Pendulum::new(), pendulum::MAX_EPISODE_STEPS)
}

/// The XOR environment with a custom configuration, limited to its horizon.
pub fn xor(config: &XorConfig) -> Result<TimeLimit<Xor>, RegistryError> {
    config.validate()?;
    Ok(TimeLimit::new(Xor::new(), config.horizon))
}

/// The hybrid toy MDP with a custom configuration, limited to its horizon; its expert is
/// `env.inner().expert()`.
pub fn hybrid_toy(config: &HybridToyConfig) -> Result<TimeLimit<HybridToy>, RegistryError> {
    Ok(TimeLimit::new(
        HybridToy::new(config.clone())?,
        config.horizon,
    ))
}

/// The built-in environments (default configurations).
pub fn environments() -> Vec<EnvEntry> {
    let descriptions = [
        "XOR buttons (seed 003, Example 1): press XOR(picture, previous button); reward 1 when right",
        "XOR buttons with feedback: the learner also sees which button was right last step; the expert recovers",
        "hybrid toy MDP of the Stagger paper: |E|=200, |E'|=1000, |A|=100, gamma=8/H; reward 1 per step in E",
        "Gymnasium CartPole-v1: balance a pole on a cart; reward 1 per step",
        "Gymnasium Acrobot-v1: swing a two-link pendulum above the bar; reward -1 per step",
        "Gymnasium MountainCarContinuous-v0: drive up the hill; +100 at the goal, -0.1 a^2 per step",
        "Gymnasium Pendulum-v1: swing up and hold a pendulum; reward -(angle^2 + 0.1 w^2 + 0.001 u^2)",
    ];
    ENVIRONMENTS
        .iter()
        .zip(descriptions)
        .map(|(&name, description)| {
            let env = make_env(name).expect("every catalogue name builds");
            EnvEntry {
                name: name.to_owned(),
                description: description.to_owned(),
                horizon: horizon(name).expect("every catalogue name has a horizon"),
                observation_space: env.observation_space().clone(),
                action_space: env.action_space().clone(),
            }
        })
        .collect()
}

/// The bridged environments with built-in names, listed without starting them: their spaces are
/// those of the expert of the same name, which was trained on exactly these observations (the
/// bridge's tests check that the started environments agree).
pub fn bridged_environments() -> Vec<EnvEntry> {
    BRIDGED_ENVIRONMENTS
        .iter()
        .filter_map(|t| {
            let expert = mlp_expert(t.name).ok()?;
            Some(EnvEntry {
                name: t.name.to_owned(),
                description: t.description.to_owned(),
                horizon: t.horizon,
                observation_space: expert.observation_space().clone(),
                action_space: expert.action_space().clone(),
            })
        })
        .collect()
}

/// The entry of any environment name: a native one, a bridged one with a built-in name, or a
/// `gym:` id (which is started once to read its spaces and time limit).
pub fn env_entry(name: &str) -> Result<EnvEntry, RegistryError> {
    if let Some(e) = environments().into_iter().find(|e| e.name == name) {
        return Ok(e);
    }
    if let Some(e) = bridged_environments().into_iter().find(|e| e.name == name) {
        return Ok(e);
    }
    if name.starts_with(TOY_PREFIX) {
        let c = toy_config(name)?;
        return Ok(EnvEntry {
            name: name.to_owned(),
            description: format!(
                "hybrid toy MDP with |E|={}, |E'|={}, |A|={}, H={}, gamma={}, expert_seed={}",
                c.num_good, c.num_recovery, c.num_actions, c.horizon, c.gamma, c.expert_seed
            ),
            horizon: c.horizon,
            observation_space: Space::Discrete { n: c.num_states() },
            action_space: Space::Discrete { n: c.num_actions },
        });
    }
    if let Some(id) = name.strip_prefix("gym:") {
        let (env, horizon) = make_bridged_gym(name)?;
        return Ok(EnvEntry {
            name: name.to_owned(),
            description: format!("Gymnasium {id} through the environment bridge"),
            horizon,
            observation_space: env.observation_space().clone(),
            action_space: env.action_space().clone(),
        });
    }
    Err(unknown_env(name))
}

fn make_bridged_gym(name: &str) -> Result<(Box<dyn Env>, usize), RegistryError> {
    let spec = BridgeSpec::parse_gym(name)
        .expect("a gym: name")
        .map_err(RegistryError::BadName)?;
    let env = BridgedEnv::new(&spec)?;
    let horizon = env.max_episode_steps().ok_or_else(|| {
        RegistryError::BadName(format!(
            "`{name}` has no registered time limit; give one as gym:<id>{{\"max_episode_steps\": N}}"
        ))
    })?;
    Ok((Box::new(TimeLimit::new(env, horizon)), horizon))
}

fn make_bridged_task(task: &BridgedTask) -> Result<Box<dyn Env>, RegistryError> {
    let env = BridgedEnv::new(&task.spec())?;
    Ok(if task.time_feature {
        let env = TimeFeature::new(env, task.horizon).map_err(RegistryError::BadName)?;
        Box::new(TimeLimit::new(env, task.horizon))
    } else {
        Box::new(TimeLimit::new(env, task.horizon))
    })
}

/// The prefix of a hybrid toy MDP of other sizes: `hybrid-toy:good=50,recovery=250,actions=20,
/// horizon=50` (keys `good`, `recovery`, `actions`, `horizon`, `gamma`, `expert_seed`, each
/// optional; the others keep the paper's values, and `gamma` defaults to `8 / horizon`). Its expert
/// has the same name.
pub const TOY_PREFIX: &str = "hybrid-toy:";

/// The configuration a `hybrid-toy:...` name gives (see [`TOY_PREFIX`]), validated.
pub fn toy_config(name: &str) -> Result<HybridToyConfig, RegistryError> {
    let params = name.strip_prefix(TOY_PREFIX).ok_or_else(|| {
        RegistryError::BadName(format!("`{name}` does not start with {TOY_PREFIX}"))
    })?;
    let bad = |m: String| RegistryError::BadName(format!("`{name}`: {m}"));
    let mut c = HybridToyConfig::default();
    let mut gamma = None;
    for pair in params.split(',').filter(|p| !p.is_empty()) {
        let (key, value) = pair
            .split_once('=')
            .ok_or_else(|| bad(format!("`{pair}` is not key=value")))?;
        let int = || {
            value
                .parse::<usize>()
                .map_err(|_| bad(format!("{key} must be a whole number, got `{value}`")))
        };
        match key {
            "good" => c.num_good = int()?,
            "recovery" => c.num_recovery = int()?,
            "actions" => c.num_actions = int()?,
            "horizon" => c.horizon = int()?,
            "expert_seed" => c.expert_seed = int()? as u64,
            "gamma" => {
                gamma = Some(
                    value
                        .parse::<f64>()
                        .map_err(|_| bad(format!("gamma must be a number, got `{value}`")))?,
                )
            }
            _ => {
                return Err(bad(format!(
                    "unknown key `{key}`; keys: good, recovery, actions, horizon, gamma, expert_seed"
                )));
            }
        }
    }
    c.gamma = gamma.unwrap_or(8.0 / c.horizon.max(1) as f64);
    c.validate()?;
    Ok(c)
}

/// The time limit of a built-in environment.
pub fn horizon(name: &str) -> Result<usize, RegistryError> {
    Ok(match name {
        "xor" | "xor-feedback" => XorConfig::default().horizon,
        "hybrid-toy" => HybridToyConfig::default().horizon,
        _ if name.starts_with(TOY_PREFIX) => toy_config(name)?.horizon,
        "cartpole" => cartpole::MAX_EPISODE_STEPS,
        "acrobot" => acrobot::MAX_EPISODE_STEPS,
        "mountain-car-continuous" => mountain_car_continuous::MAX_EPISODE_STEPS,
        "pendulum" => pendulum::MAX_EPISODE_STEPS,
        _ => match bridged_task(name) {
            Some(t) => t.horizon,
            None => return Err(unknown_env(name)),
        },
    })
}

/// A fresh built-in environment by name, already wrapped in its time limit.
pub fn make_env(name: &str) -> Result<Box<dyn Env>, RegistryError> {
    Ok(match name {
        "xor" => Box::new(xor(&XorConfig::default())?),
        "xor-feedback" => Box::new(TimeLimit::new(
            XorFeedback::new(),
            XorConfig::default().horizon,
        )),
        "hybrid-toy" => Box::new(hybrid_toy(&HybridToyConfig::default())?),
        _ if name.starts_with(TOY_PREFIX) => Box::new(hybrid_toy(&toy_config(name)?)?),
        "cartpole" => Box::new(cartpole()),
        "acrobot" => Box::new(acrobot()),
        "mountain-car-continuous" => Box::new(mountain_car_continuous()),
        "pendulum" => Box::new(pendulum()),
        _ if name.starts_with("gym:") => make_bridged_gym(name)?.0,
        _ => match bridged_task(name) {
            Some(t) => make_bridged_task(t)?,
            None => return Err(unknown_env(name)),
        },
    })
}

/// The built-in experts.
pub fn experts() -> Vec<ExpertEntry> {
    let mut out = Vec::new();
    let x = XorExpert::new();
    out.push(ExpertEntry {
        name: "xor",
        environment: Some("xor"),
        description: "XOR buttons expert: presses XOR(picture, previous button), never wrong"
            .into(),
        observation_space: x.observation_space().clone(),
        action_space: x.action_space().clone(),
        verified_return: None,
    });
    let xf = XorFeedbackExpert::new();
    out.push(ExpertEntry {
        name: "xor-feedback",
        environment: Some("xor-feedback"),
        description: "XOR buttons with feedback expert: presses the correct button, recovering after a mistake"
            .into(),
        observation_space: xf.observation_space().clone(),
        action_space: xf.action_space().clone(),
        verified_return: None,
    });
    let toy = HybridToyConfig::default();
    out.push(ExpertEntry {
        name: "hybrid-toy",
        environment: Some("hybrid-toy"),
        description: format!(
            "hybrid toy MDP expert: one random action per state (expert_seed {}), return about 92",
            toy.expert_seed
        ),
        observation_space: Space::Discrete {
            n: toy.num_states(),
        },
        action_space: Space::Discrete { n: toy.num_actions },
        verified_return: None,
    });
    for (spec, expert) in EMBEDDED.iter().zip(loaded()) {
        if let Ok(e) = expert {
            out.push(ExpertEntry {
                name: spec.name,
                environment: spec.environment,
                description: format!(
                    "rl-baselines-zoo actor {}, MLP {}-{}-{}, verified deterministic return {}",
                    spec.key,
                    e.obs_dim(),
                    e.metadata().get("hidden_sizes").map_or("?".into(), |h| h
                        .trim_matches(['[', ']'])
                        .replace(", ", "-")),
                    e.act_dim(),
                    spec.verified
                ),
                observation_space: e.observation_space().clone(),
                action_space: e.action_space().clone(),
                verified_return: Some(spec.verified_mean),
            });
        }
    }
    out
}

/// A trained built-in expert as its concrete type (for batch labelling through [`MlpExpert`]'s API).
pub fn mlp_expert(name: &str) -> Result<Arc<MlpExpert>, RegistryError> {
    let i = EMBEDDED
        .iter()
        .position(|e| e.name == name)
        .ok_or_else(|| unknown_expert(name))?;
    match &loaded()[i] {
        Ok(e) => Ok(e.clone()),
        // Re-parse to return the typed error (only reachable with a corrupted build).
        Err(_) => Err(RegistryError::Load {
            name: name.to_string(),
            source: MlpExpert::from_bytes(EMBEDDED[i].bytes)
                .err()
                .unwrap_or(Sb2Error::MissingMetadata("format")),
        }),
    }
}

/// The bytes of an embedded expert file, by expert name.
pub fn expert_file(name: &str) -> Option<&'static [u8]> {
    EMBEDDED.iter().find(|e| e.name == name).map(|e| e.bytes)
}

/// A built-in expert by name.
pub fn make_expert(name: &str) -> Result<Arc<dyn Expert>, RegistryError> {
    match name {
        "xor" => Ok(Arc::new(XorExpert::new())),
        "xor-feedback" => Ok(Arc::new(XorFeedbackExpert::new())),
        "hybrid-toy" => Ok(Arc::new(
            HybridToy::new(HybridToyConfig::default())?.expert(),
        )),
        _ if name.starts_with(TOY_PREFIX) => {
            Ok(Arc::new(HybridToy::new(toy_config(name)?)?.expert()))
        }
        _ => Ok(mlp_expert(name)?),
    }
}

/// An MLP expert loaded from an `sb2-mlp-actor/v1` file on disk.
pub fn load_expert(path: impl AsRef<std::path::Path>) -> Result<Arc<dyn Expert>, RegistryError> {
    let path = path.as_ref();
    MlpExpert::from_path(path)
        .map(|e| Arc::new(e) as Arc<dyn Expert>)
        .map_err(|source| RegistryError::Load {
            name: path.display().to_string(),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toy_names_carry_their_sizes_and_wrong_ones_are_refused() {
        let name = "hybrid-toy:good=20,recovery=50,actions=5,horizon=40";
        let c = toy_config(name).unwrap();
        assert_eq!(
            (c.num_good, c.num_recovery, c.num_actions, c.horizon),
            (20, 50, 5, 40)
        );
        assert!((c.gamma - 0.2).abs() < 1e-12);
        let entry = env_entry(name).unwrap();
        assert_eq!(entry.observation_space, Space::Discrete { n: 72 });
        assert_eq!(entry.horizon, 40);
        let env = make_env(name).unwrap();
        assert_eq!(env.action_space(), &Space::Discrete { n: 5 });
        let expert = make_expert(name).unwrap();
        assert_eq!(expert.observation_space(), &Space::Discrete { n: 72 });
        // The paper's sizes when nothing is given.
        assert_eq!(
            toy_config("hybrid-toy:").unwrap(),
            HybridToyConfig::default()
        );
        for (bad, says) in [
            ("hybrid-toy:good=x", "whole number"),
            ("hybrid-toy:size=3", "unknown key"),
            ("hybrid-toy:actions=1", "num_actions"),
            ("hybrid-toy:good", "key=value"),
        ] {
            let e = make_env(bad).err().expect(bad).to_string();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn unknown_names_list_the_valid_ones() {
        let err = make_env("cart-pole")
            .err()
            .expect("unknown name")
            .to_string();
        for name in ENVIRONMENTS {
            assert!(err.contains(name), "{err}");
        }
        let err = make_expert("nope").err().expect("unknown name").to_string();
        for name in expert_names() {
            assert!(err.contains(name), "{err}");
        }
    }
}
