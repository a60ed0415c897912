"""Environment worker of the stagger environment bridge.

The Rust side (core/src/bridge) starts this script as `python -c <this source>` and speaks a small
binary protocol with it over the process's stdin and stdout. Nothing else may write to the protocol
stream, so the script first moves file descriptor 1 aside and points the C-level stdout (which
pybullet prints to) at stderr.

Frames, both ways: a little-endian u32 length, then that many bytes.
Requests start with one opcode byte:
  b"M" + UTF-8 JSON {"kind": "bullet" | "gym", "id": str, "kwargs": {...}}  make the environment
  b"R" + u64 seed                                                          reset
  b"S" + i64 action (discrete) | f32 * n (box)                              step
  b"Q"                                                                     quit
Replies start with a status byte: 0 then the payload, or 1 then a UTF-8 error message.
  make:  UTF-8 JSON {"observation_space": ..., "action_space": ..., "max_episode_steps": int | null}
  reset: f32 * n observation
  step:  f64 reward, u8 terminated, u8 truncated, f32 * n observation

PyBullet's locomotion classes (`pybullet_envs.gym_locomotion_envs`) are written for the pre-0.26
`gym` API and `pybullet_envs/__init__.py` fails to import with today's gym, so a minimal `gym` module
is installed in `sys.modules` before they are imported: `gym.Env`, `gym.spaces` (gymnasium's) and
`gym.utils.seeding.np_random` returning a `numpy.random.RandomState`, which is what those classes
were written against. A Bullet episode with seed s is `env.seed(s); env.reset()`, as the experts
were verified.
"""

import json
import os
import struct
import sys
import threading
import time
import types


# How long a worker waits for the next request by polling before it sleeps.
SPIN_SECONDS = 100e-6


def _protocol_streams():
    out_fd = os.dup(1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return os.fdopen(0, "rb", buffering=0), os.fdopen(out_fd, "wb", buffering=0)


def _watch_parent():
    # Exit when the process that started us is gone, even in the middle of a step.
    parent = os.getppid()

    def watch():
        while True:
            time.sleep(0.5)
            if os.getppid() != parent:
                os._exit(3)

    threading.Thread(target=watch, daemon=True).start()


def _install_gym_shim():
    import numpy as np
    import gymnasium

    gym = types.ModuleType("gym")
    gym.__version__ = "0.21.0"
    gym.Env = gymnasium.Env
    gym.spaces = gymnasium.spaces
    utils = types.ModuleType("gym.utils")
    seeding = types.ModuleType("gym.utils.seeding")

    def np_random(seed=None):
        if seed is None:
            seed = int.from_bytes(os.urandom(4), "little")
        seed = int(seed) & 0xFFFFFFFF
        return np.random.RandomState(seed), seed

    seeding.np_random = np_random
    utils.seeding = seeding
    gym.utils = utils
    envs = types.ModuleType("gym.envs")
    registration = types.ModuleType("gym.envs.registration")
    registration.registry = types.SimpleNamespace(env_specs={})
    registration.register = lambda *a, **k: None
    registration.make = lambda *a, **k: None
    registration.spec = lambda *a, **k: None
    envs.registration = registration
    gym.envs = envs
    for name, module in [
        ("gym", gym),
        ("gym.spaces", gymnasium.spaces),
        ("gym.utils", utils),
        ("gym.utils.seeding", seeding),
        ("gym.envs", envs),
        ("gym.envs.registration", registration),
    ]:
        sys.modules[name] = module


def _space(space):
    import gymnasium
    import numpy as np

    if isinstance(space, gymnasium.spaces.Discrete):
        if int(space.start) != 0:
            raise ValueError(f"discrete space starting at {space.start} is not supported")
        return {"discrete": int(space.n)}
    if isinstance(space, gymnasium.spaces.Box):
        if len(space.shape) != 1:
            raise ValueError(f"box space of shape {space.shape} is not supported (flat only)")
        # JSON has no infinities: an unbounded side is null.
        low = [float(x) if np.isfinite(x) else None for x in np.asarray(space.low, np.float64)]
        high = [float(x) if np.isfinite(x) else None for x in np.asarray(space.high, np.float64)]
        return {"box": {"low": low, "high": high}}
    raise ValueError(f"space {space!r} is not supported (Discrete or flat Box only)")


class Bullet:
    """A pybullet_envs locomotion environment with the old seed-then-reset API."""

    def __init__(self, name, kwargs):
        _install_gym_shim()
        from pybullet_envs import gym_locomotion_envs

        cls = getattr(gym_locomotion_envs, name, None)
        if cls is None or not name.endswith("BulletEnv"):
            raise ValueError(f"pybullet_envs.gym_locomotion_envs has no environment {name!r}")
        self.env = cls(**kwargs)
        # The first episode of a new environment differs from every later one (its first reward:
        # the starting potential comes from before the robot was loaded). One throw-away reset
        # makes every episode the bridge serves a later one, so an episode depends on its seed
        # only, not on whether its process is new.
        self.env.seed(0)
        self.env.reset()

    max_episode_steps = None

    def spaces(self):
        return self.env.observation_space, self.env.action_space

    def reset(self, seed):
        self.env.seed(seed)
        return self.env.reset()

    def step(self, action):
        obs, reward, done, _info = self.env.step(action)
        return obs, reward, bool(done), False


class Gym:
    """A Gymnasium environment, as `gymnasium.make(id, **kwargs)` without its time limit."""

    def __init__(self, name, kwargs):
        import gymnasium

        # The Rust side applies the time limit (and counts truncation) itself.
        made = gymnasium.make(name, **kwargs)
        self.max_episode_steps = made.spec.max_episode_steps if made.spec else None
        self.env = made.unwrapped

    def spaces(self):
        return self.env.observation_space, self.env.action_space

    def reset(self, seed):
        obs, _info = self.env.reset(seed=seed)
        return obs

    def step(self, action):
        obs, reward, terminated, truncated, _info = self.env.step(action)
        return obs, reward, bool(terminated), bool(truncated)


def main():
    rd, wr = _protocol_streams()
    _watch_parent()
    import numpy as np

    fd = rd.fileno()
    os.set_blocking(fd, False)
    import select

    def read_exact(n):
        # The next request usually follows within microseconds (the caller only computes an
        # action), so spin for a moment before sleeping in select: waking a sleeping process costs
        # more than the spin on a virtual machine.
        chunks = []
        while n:
            spin_until = time.perf_counter() + SPIN_SECONDS
            while True:
                try:
                    chunk = os.read(fd, n)
                    break
                except BlockingIOError:
                    if time.perf_counter() > spin_until:
                        select.select([fd], [], [])
            if not chunk:
                sys.exit(0)
            chunks.append(chunk)
            n -= len(chunk)
        return b"".join(chunks)

    def send(status, *parts):
        # One write per reply: the frame header, then the payload's parts.
        length = 1 + sum(len(p) for p in parts)
        wr.write(b"".join((struct.pack("<IB", length, status), *parts)))

    env = None
    discrete = False
    while True:
        (length,) = struct.unpack("<I", read_exact(4))
        if length == 0:
            send(1, b"empty request")
            continue
        frame = read_exact(length)
        op, body = frame[:1], frame[1:]
        try:
            if op == b"M":
                spec = json.loads(body.decode("utf-8"))
                kind, name, kwargs = spec["kind"], spec["id"], spec.get("kwargs") or {}
                if kind == "bullet":
                    env = Bullet(name, kwargs)
                elif kind == "gym":
                    env = Gym(name, kwargs)
                else:
                    raise ValueError(f"unknown environment kind {kind!r}")
                obs_space, act_space = env.spaces()
                o, a = _space(obs_space), _space(act_space)
                discrete = "discrete" in a
                reply = {"observation_space": o, "action_space": a}
                reply["max_episode_steps"] = env.max_episode_steps
                send(0, json.dumps(reply).encode())
            elif op == b"R":
                (seed,) = struct.unpack("<Q", body)
                obs = env.reset(seed)
                send(0, np.asarray(obs, dtype="<f4").reshape(-1).tobytes())
            elif op == b"S":
                if discrete:
                    (action,) = struct.unpack("<q", body)
                else:
                    action = np.frombuffer(body, dtype="<f4").copy()
                obs, reward, terminated, truncated = env.step(action)
                head = struct.pack("<dBB", float(reward), terminated, truncated)
                send(0, head, np.asarray(obs, dtype="<f4").tobytes())
            elif op == b"Q":
                send(0)
                return
            else:
                send(1, f"unknown request {op!r}".encode())
        except Exception as e:  # the Rust side turns this into a clear error
            if env is None and op != b"M":
                msg = "no environment: the first request must make one"
            else:
                msg = f"{type(e).__name__}: {e}"
            send(1, msg.encode("utf-8", "replace"))


main()
