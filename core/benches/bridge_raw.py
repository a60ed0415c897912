"""The raw Python loop the bridge bench compares against: the same environment class the bridge's
worker makes, stepped in-process with the same actions (zeros, reset on episode end), no protocol.
Usage: python bridge_raw.py WORKER_PY KIND ID STEPS; prints the seconds the steps took."""

import sys
import time

import numpy as np

worker_py, kind, env_id, steps = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
source = open(worker_py).read().replace("\nmain()\n", "\n")
ns = {"__name__": "bridge_worker"}
exec(compile(source, worker_py, "exec"), ns)
env = ns["Bullet"](env_id, {}) if kind == "bullet" else ns["Gym"](env_id, {})
_, action_space = env.spaces()
discrete = hasattr(action_space, "n")
action = 0 if discrete else np.zeros(action_space.shape, dtype=np.float32)
env.reset(0)
start = time.perf_counter()
episode = 0
for _ in range(steps):
    _, _, terminated, truncated = env.step(action)
    if terminated or truncated:
        episode += 1
        env.reset(episode)
print(time.perf_counter() - start)
