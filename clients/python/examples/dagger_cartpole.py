"""DAgger on Gymnasium's CartPole-v1 with the server's cartpole expert: roll the learner's policy
out, buy the expert's actions on the states it visited, refit on everything bought so far.

    STAGGER_API_KEY=stg_... python clients/python/examples/dagger_cartpole.py --iterations 10
"""

import argparse
import os

import gymnasium as gym
import numpy as np

import stagger_client

p = argparse.ArgumentParser(description="DAgger on CartPole-v1 against a stagger server")
p.add_argument("--url", default=os.environ.get("STAGGER_URL", "http://127.0.0.1:50051"))
p.add_argument("--iterations", type=int, default=10)
p.add_argument("--steps", type=int, default=200, help="states visited (and bought) per iteration")
args = p.parse_args()

env = gym.make("CartPole-v1")
w = np.zeros(5)  # a linear policy: push right when [state, 1] . w > 0 (first: always left)
X, y = np.empty((0, 4), np.float32), np.empty(0, np.int64)
with stagger_client.connect(args.url, os.environ["STAGGER_API_KEY"]) as client:
    with client.open_run("cartpole", label="dagger example") as run:
        for i in range(args.iterations):
            obs, _ = env.reset(seed=i)
            visited: list[np.ndarray] = []
            ret, done = 0.0, False
            while not done and len(visited) < args.steps:
                visited.append(obs)
                obs, reward, terminated, truncated, _ = env.step(int(np.append(obs, 1.0) @ w > 0))
                ret, done = ret + float(reward), terminated or truncated
            labels = run.annotate(np.array(visited))  # the expert's action on each visited state
            X, y = np.vstack([X, visited]), np.concatenate([y, labels.actions])
            features = np.hstack([X, np.ones((len(X), 1))])
            w = np.linalg.lstsq(features, 2.0 * y - 1.0, rcond=None)[0]  # least squares on +-1
            print(f"iteration {i}: return {ret:.0f}, {len(X)} states bought, spent {run.usage().spent}")
