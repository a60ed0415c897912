"""Gymnasium environments that fail on purpose, for the environment bridge's fault tests.

Each behaves for two steps, then misbehaves in its own way on the third: hangs, kills its process,
returns a NaN or a short observation, or raises. `gymnasium.make("stagger_fault_envs:<id>")`
imports this module, which registers them.
"""

import os
import sys
import time

import gymnasium
import numpy as np


class Faulty(gymnasium.Env):
    def __init__(self, fault):
        self.fault = fault
        self.observation_space = gymnasium.spaces.Box(-10.0, 10.0, shape=(4,), dtype=np.float32)
        self.action_space = gymnasium.spaces.Discrete(2)
        self.t = 0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.uniform(-0.05, 0.05, size=4).astype(np.float32), {}

    def step(self, action):
        self.t += 1
        obs = np.full(4, 0.01 * self.t, dtype=np.float32)
        if self.t >= 3:
            if self.fault == "hang":
                time.sleep(3600)
            elif self.fault == "die":
                print("stagger_fault_envs: dying on purpose", file=sys.stderr, flush=True)
                os._exit(7)
            elif self.fault == "nan":
                obs[1] = np.nan
            elif self.fault == "short":
                obs = obs[:3]
            elif self.fault == "raise":
                raise RuntimeError("refusing step 3 on purpose")
        return obs, 1.0, False, False, {}


for name in ["hang", "die", "nan", "short", "raise"]:
    gymnasium.register(
        id=f"Fault{name.capitalize()}-v0",
        entry_point=Faulty,
        kwargs={"fault": name},
        max_episode_steps=50,
    )
