"""Where a PyBullet locomotion step's time goes, in the raw in-process Python loop (issue 28, item 1).

What it measures, per environment (HopperBulletEnv, AntBulletEnv by default) and per action source:
the same environment class the bridge's worker makes (`Bullet` from core/src/bridge/worker.py, loaded
as core/benches/bridge_raw.py loads it), stepped in this process with a reset at each episode end
(termination, or the registry's 1000-step time limit, which the Rust side applies to bridged runs).
Action sources: `zero` (what `cargo bench --bench bridge` steps), `random` (uniform in [-1, 1],
seeded) and `expert` (the embedded expert of core/experts/, computed in numpy as
core/benches/inference_numpy.py does, with the 1 - t/1000 time feature for Ant as the registry
applies it; the expert's own time is not counted, only the environment's calls are timed).

Three passes per measurement, each over STEPS steps:
  plain         env.step and env.reset timed with time.perf_counter, and the bullet client's
                stepSimulation (Bullet's own physics, 4 substeps per env step) timed inside them: one
                wrapper call per step, so the total and the physics share come from the same seconds;
  instrumented  every pybullet call made through the bullet client timed by name (a wrapper on
                `BulletClient.__getattr__`), steps and resets apart, plus apply_action and calc_state;
                the wrapper's own cost per call is measured on a cheap call and taken out. Its split
                of the non-physics time (other pybullet calls against Python) is applied to the plain
                pass's non-physics time;
  cProfile      the same loop under cProfile with the same wrapper (cProfile does not see the C calls
                functools.partial makes, so they are the wrapper's own time), its own time (tottime)
                outside the pybullet calls grouped by kind: pybullet_envs' Python, numpy, the bullet
                client's per-call attribute lookup (`BulletClient.__getattr__`, inspect,
                functools.partial), other builtins. cProfile slows Python code more than C, so only
                its proportions are used, scaled to the plain pass's Python figure. The policy's own
                calls are profiled alone and subtracted.
Then the worker's own per-step (de)serialization in Python (the action's np.frombuffer, the reply's
struct.pack and tobytes, the frame join), timed on a real observation: the part of the bridge's
cost that is Python code rather than the pipe and the process wake-up.
The bridge's whole cost per step (bridged minus raw, side by side) is `cargo bench -p stagger-core
--bench bridge`; this script does not start a worker.

Run: .venv/bin/python core/benches/step_profile.py [--steps N] [--envs Hopper,Ant] [--actions
zero,expert] [--repeat R] (defaults 5000 steps, both envs, zero and expert, 2 repeats, run
alternately). Prints, per measurement, one block: steps/s of the plain pass, then microseconds per
step and share of the step (step + amortised reset) for physics, the other pybullet calls, Python +
numpy and the reset; the instrumented pass's own figures (calls and time per pybullet function); the
cProfile split of the Python part. At the end the worker's serialization cost per step, and one JSON
line per measurement (the raw figures, for tables). The shares are stable to about 1 point between
runs; the absolute figures move with the machine's load.
"""

import argparse
import cProfile
import json
import os
import pstats
import struct
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import numpy as np  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
CORE = os.path.dirname(HERE)
WORKER = os.path.join(CORE, "src", "bridge", "worker.py")
HORIZON = 1000
# Environment, expert file, whether the expert's observation gets the time feature (core/src/registry.rs).
ENVS = {
    "Hopper": ("HopperBulletEnv", "HopperBulletEnv-v0.safetensors", False),
    "Ant": ("AntBulletEnv", "AntBulletEnv-v0.safetensors", True),
    "HalfCheetah": ("HalfCheetahBulletEnv", "HalfCheetahBulletEnv-v0.safetensors", True),
    "Walker2D": ("Walker2DBulletEnv", "Walker2DBulletEnv-v0.safetensors", True),
}


def worker_namespace():
    source = open(WORKER).read().replace("\nmain()\n", "\n")
    ns = {"__name__": "bridge_worker"}
    exec(compile(source, WORKER, "exec"), ns)
    return ns


def load_expert(path):
    raw = open(path, "rb").read()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8 : 8 + n])
    meta = header.pop("__metadata__", {})
    data = raw[8 + n :]
    t = {}
    for name, spec in header.items():
        a, b = spec["data_offsets"]
        t[name] = np.frombuffer(data[a:b], dtype=np.float32).reshape(spec["shape"]).copy()
    layers = [
        (np.ascontiguousarray(t[f"layers.{i}.weight"].T), t[f"layers.{i}.bias"])
        for i in range(int(meta["num_layers"]))
    ]
    norm = None
    if meta.get("obs_norm") == "true":
        eps = np.float32(float(meta.get("obs_norm_epsilon", "1e-8")))
        std = np.sqrt(t["obs_norm.var"] + eps).astype(np.float32)
        norm = (t["obs_norm.mean"], std, np.float32(float(meta.get("clip_obs", "10"))))

    def act(x):
        x = np.asarray(x, dtype=np.float32)
        if norm is not None:
            mean, std, clip = norm
            x = np.clip((x - mean) / std, -clip, clip)
        for w, b in layers[:-1]:
            x = np.tanh(x @ w + b)
        w, b = layers[-1]
        return np.clip(x @ w + b, -1.0, 1.0).astype(np.float32)

    return act


class Timer:
    """Accumulates perf_counter time of a wrapped callable."""

    def __init__(self, fn):
        self.fn, self.total, self.calls = fn, 0.0, 0

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.total += time.perf_counter() - t0
            self.calls += 1


def run(env, policy, steps, seed0, phase=None):
    """Steps `steps` times with resets; returns (step seconds, reset seconds, resets, episodes' steps)."""
    obs = env.reset(seed0)
    t_in_ep, episode = 0, 0
    step_s = reset_s = 0.0
    resets = 0
    perf = time.perf_counter
    for _ in range(steps):
        action = policy(obs, t_in_ep)
        t0 = perf()
        obs, _, terminated, _ = env.step(action)
        step_s += perf() - t0
        t_in_ep += 1
        if terminated or t_in_ep >= HORIZON:
            episode += 1
            if phase is not None:
                phase[0] = "reset"
            t0 = perf()
            obs = env.reset(seed0 + episode)
            reset_s += perf() - t0
            if phase is not None:
                phase[0] = "step"
            resets += 1
            t_in_ep = 0
    return step_s, reset_s, resets


def make_policy(kind, env, expert_path, time_feature, seed):
    dim = env.env.action_space.shape[0]
    if kind == "zero":
        zero = np.zeros(dim, dtype=np.float32)
        return lambda obs, t: zero
    if kind == "random":
        rng = np.random.default_rng(seed)
        return lambda obs, t: rng.uniform(-1.0, 1.0, dim).astype(np.float32)
    act = load_expert(expert_path)
    if time_feature:
        return lambda obs, t: act(np.append(obs, np.float32(max(0.0, 1.0 - t / HORIZON))))
    return lambda obs, t: act(obs)


def category(key):
    filename, _, name = key
    if name == "call" and filename.endswith("step_profile.py"):
        return "pybullet C calls (the timing wrapper's own time)"
    if filename.endswith("bullet_client.py") or filename.endswith("inspect.py") or "functools" in name:
        return "bullet client lookup (__getattr__, inspect, partial)"
    if "numpy" in filename or "numpy" in name or "ufunc" in name or "ndarray" in name:
        return "numpy"
    if "pybullet_envs" in filename:
        return "pybullet_envs Python"
    if filename == WORKER or "bridge_worker" in filename:
        return "worker Bullet wrapper"
    if filename.endswith("step_profile.py"):
        return "this script's loop"
    return "other builtins"


def measure(short, actions, steps, seed, ns, rep):
    env_id, expert_file, tf = ENVS[short]
    env = ns["Bullet"](env_id, {})
    policy = make_policy(actions, env, os.path.join(CORE, "experts", expert_file), tf, seed)
    run(env, policy, 300, seed + 99_000)  # warm-up
    # Plain pass: only stepSimulation timed (one wrapper call per step), so that the physics share
    # and the total come from the same seconds.
    client = env.env._p
    physics = Timer(client.stepSimulation)
    client.stepSimulation = physics
    step_s, reset_s, resets = run(env, policy, steps, seed)
    del client.stepSimulation
    plain = {"steps_per_s": steps / (step_s + reset_s), "step_us": 1e6 * step_s / steps,
             "reset_us_per_step": 1e6 * reset_s / steps, "resets": resets,
             "physics_us": 1e6 * physics.total / steps}
    # Instrumented pass: every pybullet call made through the bullet client (stepSimulation and the
    # rest) timed by name, during steps and during resets apart, plus apply_action and calc_state.
    from pybullet_utils import bullet_client

    inner = env.env
    robot = inner.robot
    orig_getattr = bullet_client.BulletClient.__getattr__
    c_time, c_calls, phase = {}, {}, ["step"]
    perf = time.perf_counter

    def timed_getattr(self, name):
        attr = orig_getattr(self, name)
        if not callable(attr):
            return attr

        def call(*a, **k):
            t0 = perf()
            try:
                return attr(*a, **k)
            finally:
                key = (phase[0], name)
                c_time[key] = c_time.get(key, 0.0) + perf() - t0
                c_calls[key] = c_calls.get(key, 0) + 1

        return call

    timers = {"apply_action": Timer(robot.apply_action), "calc_state": Timer(robot.calc_state)}
    robot.apply_action = timers["apply_action"]
    robot.calc_state = timers["calc_state"]
    bullet_client.BulletClient.__getattr__ = timed_getattr
    try:
        step_s, reset_s, _ = run(env, policy, steps, seed, phase=phase)
        inst = {k: 1e6 * t.total / steps for k, t in timers.items()}
        inst["step"] = 1e6 * step_s / steps
        inst["reset"] = 1e6 * reset_s / steps
        inst["physics"] = 1e6 * c_time.get(("step", "stepSimulation"), 0.0) / steps
        inst["physics_in_reset"] = 1e6 * c_time.get(("reset", "stepSimulation"), 0.0) / steps
        inst["other_c"] = 1e6 * sum(v for (ph, n), v in c_time.items() if ph == "step" and n != "stepSimulation") / steps
        inst["reset_c"] = 1e6 * sum(v for (ph, n), v in c_time.items() if ph == "reset") / steps
        inst["c_calls_per_step"] = {n: c / steps for (ph, n), c in sorted(c_calls.items()) if ph == "step"}
        inst["c_us_per_step"] = {n: 1e6 * v / steps for (ph, n), v in sorted(c_time.items(), key=lambda kv: -kv[1]) if ph == "step"}
        # The wrapper's own cost per call, from a cheap pybullet call timed with and without it.
        n_calls = sum(c for (ph, n), c in c_calls.items() if ph == "step")
        t0 = perf()
        for _ in range(20_000):
            client.getNumBodies()
        wrapped = perf() - t0
        bullet_client.BulletClient.__getattr__ = orig_getattr
        t0 = perf()
        for _ in range(20_000):
            client.getNumBodies()
        bare = perf() - t0
        bullet_client.BulletClient.__getattr__ = timed_getattr
        inst["wrapper_us_per_call"] = 1e6 * (wrapped - bare) / 20_000
        inst["wrapper_us"] = inst["wrapper_us_per_call"] * n_calls / steps
        inst["python"] = inst["step"] - inst["physics"] - inst["other_c"] - inst["wrapper_us"]
        # The cProfile pass runs with the same wrapper, so that the pybullet C calls (which cProfile
        # does not see when functools.partial makes them) are the wrapper's own time.
        prof = cProfile.Profile()
        prof.enable()
        run(env, policy, steps, seed)
        prof.disable()
    finally:
        bullet_client.BulletClient.__getattr__ = orig_getattr
        del robot.apply_action, robot.calc_state
    st = pstats.Stats(prof)
    # Only the environment's time: drop the policy's own calls by profiling env.step/reset subtrees.
    split = {}
    for key, (cc, nc, tt, ct, callers) in st.stats.items():
        split[category(key)] = split.get(category(key), 0.0) + tt
    # The policy's own calls (numpy for the expert and random actions) are outside env.step: profile
    # the policy alone and subtract them.
    pol = cProfile.Profile()
    obs = env.reset(seed)
    pol.enable()
    for t in range(steps):
        policy(obs, t % HORIZON)
    pol.disable()
    pst = pstats.Stats(pol)
    for key, (cc, nc, tt, ct, callers) in pst.stats.items():
        c = category(key)
        split[c] = split.get(c, 0.0) - tt
    split.pop("this script's loop", None)
    prof_total = sum(v for v in split.values())
    env.env.close()
    return {"env": env_id, "actions": actions, "rep": rep, "steps": steps, "plain": plain,
            "instrumented": inst,
            "cprofile_us_per_step": {k: 1e6 * v / steps for k, v in sorted(split.items(), key=lambda kv: -kv[1])},
            "cprofile_total_us_per_step": 1e6 * prof_total / steps}


def serialization_us(ns, env_id, n=100_000):
    """The worker's per-step Python (de)serialization, as main() does it, on a real observation."""
    env = ns["Bullet"](env_id, {})
    dim = env.env.action_space.shape[0]
    obs, _, _, _ = env.step(np.zeros(dim, dtype=np.float32))
    body = np.zeros(dim, dtype="<f4").tobytes()
    length_bytes = struct.pack("<I", 1 + len(body))
    frame = b"S" + body
    env.env.close()
    t0 = time.perf_counter()
    for _ in range(n):
        (length,) = struct.unpack("<I", length_bytes)
        op, b = frame[:1], frame[1:]
        action = np.frombuffer(b, dtype="<f4").copy()
        head = struct.pack("<dBB", float(1.5), False, False)
        parts = (head, np.asarray(obs, dtype="<f4").tobytes())
        out = b"".join((struct.pack("<IB", 1 + sum(len(p) for p in parts), 0), *parts))
    return 1e6 * (time.perf_counter() - t0) / n


def report(m):
    p, i = m["plain"], m["instrumented"]
    print(f"\n{m['env']}, {m['actions']} actions, run {m['rep']}: {m['steps']} steps, "
          f"{p['resets']} resets; plain {p['steps_per_s']:.0f} steps/s "
          f"({p['step_us']:.1f} us step + {p['reset_us_per_step']:.1f} us reset, per step)")
    # Shares of the plain pass's time (step + amortised reset). Physics is timed in that pass; the
    # rest of its step is split between the other pybullet calls and Python in the proportion the
    # instrumented pass measured (its wrappers' own cost taken out).
    total = p["step_us"] + p["reset_us_per_step"]
    rest = p["step_us"] - p["physics_us"]
    frac_c = i["other_c"] / (i["other_c"] + i["python"])
    other_c, python = rest * frac_c, rest * (1 - frac_c)
    rows = [("physics (stepSimulation)", p["physics_us"]),
            ("other pybullet calls", other_c),
            ("Python + numpy", python),
            ("reset, amortised", p["reset_us_per_step"])]
    for k, v in rows:
        print(f"  {k:<26} {v:8.1f} us  {100 * v / total:5.1f} %")
    print(f"  {'total':<26} {total:8.1f} us")
    print(f"  instrumented pass: step {i['step']:.1f} us = physics {i['physics']:.1f} + other pybullet "
          f"calls {i['other_c']:.1f} + Python {i['python']:.1f} + wrappers {i['wrapper_us']:.1f} "
          f"({i['wrapper_us_per_call']:.2f} us per call); apply_action {i['apply_action']:.1f}, "
          f"calc_state {i['calc_state']:.1f} inclusive")
    calls = ", ".join(f"{n} {c:.0f}" for n, c in i["c_calls_per_step"].items())
    top = ", ".join(f"{n} {v:.1f}" for n, v in list(i["c_us_per_step"].items())[:6])
    print(f"  pybullet calls per step: {calls}")
    print(f"  pybullet call time per step, us: {top}")
    cp = m["cprofile_us_per_step"]
    c_key = "pybullet C calls (the timing wrapper's own time)"
    py_total = sum(v for k, v in cp.items() if k != c_key)
    print(f"  cProfile, own time outside the pybullet calls ({py_total:.0f} us per step under the "
          f"profiler), split and scaled to the {python:.0f} us above:")
    for k, v in cp.items():
        if k != c_key:
            print(f"    {k:<54} {v * python / py_total:7.1f} us  {100 * v / py_total:5.1f} %")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--envs", default="Hopper,Ant")
    ap.add_argument("--actions", default="zero,expert")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    ns = worker_namespace()
    results = []
    for rep in range(1, args.repeat + 1):
        for short in args.envs.split(","):
            for actions in args.actions.split(","):
                m = measure(short, actions, args.steps, args.seed, ns, rep)
                report(m)
                results.append(m)
                sys.stdout.flush()
    print()
    for short in args.envs.split(","):
        for rep in range(args.repeat):
            print(f"worker (de)serialization per step, {ENVS[short][0]}: "
                  f"{serialization_us(ns, ENVS[short][0]):.2f} us")
    for m in results:
        print(json.dumps(m))


main()
