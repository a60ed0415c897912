"""A CartPole-shaped expert worker whose answers are faulty on purpose, for the tests that check
the annotation server refuses them (and charges nothing).

    python clients/python/tests/bad_worker.py --fault KIND [--port 0] [--host 127.0.0.1]
        [--delay-ms 5000] [--observation-bounds unbounded|cartpole]

prints ``listening on HOST:PORT`` on stdout once it serves, then runs until SIGTERM or SIGINT
(exit status 0). Its spaces are a box of 4 observations (unbounded, or with
``--observation-bounds cartpole`` the bounds of the CartPole environment and expert, +-f32::MAX
on the two velocities) and ``Discrete(2)`` actions. KIND is one of:

- ``slow``: sleeps ``--delay-ms`` milliseconds, then answers correctly, action 0 for every state;
- ``wrong-count``: one action too few (one action for an empty batch);
- ``wrong-kind``: a continuous action ``[0.0]`` per state, for the discrete action space;
- ``out-of-range``: the discrete action 7 for every state, outside ``Discrete(2)``;
- ``raise``: the policy raises, which the worker answers with INTERNAL;
- ``wrong-space``: Describe says the observations have 5 dimensions (Act answers action 0).

``slow`` and ``raise`` are policies served by :func:`stagger_client.worker.serve`, as a real
worker's would be; the other faults are below what ``serve`` lets through (it refuses such answers
itself), so they are made by a servicer that writes the messages directly.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time
from typing import Optional, Sequence

import grpc
import numpy as np
import numpy.typing as npt

from stagger_client import Space
from stagger_client import annotation_pb2 as pb
from stagger_client import expert_pb2, expert_pb2_grpc
from stagger_client.worker import Worker, run_until_signalled, serve, start

FAULTS = ("slow", "wrong-count", "wrong-kind", "out-of-range", "raise", "wrong-space")
CARTPOLE = pathlib.Path(__file__).resolve().parents[3] / "core/experts/CartPole-v1.safetensors"
ACTIONS = Space.discrete(2)


def observation_space(bounds: str, dim: int = 4) -> Space:
    if bounds == "cartpole":
        from stagger_client.sb2 import Sb2Expert

        space = Sb2Expert.load(CARTPOLE).observation_space
        assert space.low is not None and space.high is not None
        if dim == space.dim:
            return space
        # One more dimension, unbounded, for the wrong-space fault.
        return Space.box(np.append(space.low, -np.inf), np.append(space.high, np.inf))
    return Space.box([-np.inf] * dim, [np.inf] * dim)


class FaultyServicer(expert_pb2_grpc.ExpertWorkerServicer):
    """Answers every Act with the fault's wrong actions."""

    def __init__(self, fault: str, observations: Space) -> None:
        self.fault = fault
        self.describe = expert_pb2.DescribeResponse(
            observation_space=observations.to_pb(),
            action_space=ACTIONS.to_pb(),
            description=f"a faulty CartPole-shaped test worker ({fault})",
        )

    def Describe(self, request: expert_pb2.DescribeRequest, context: grpc.ServicerContext) -> expert_pb2.DescribeResponse:
        return self.describe

    def Act(self, request: expert_pb2.ActRequest, context: grpc.ServicerContext) -> expert_pb2.ActResponse:
        n = len(request.states)
        if self.fault == "wrong-count":
            actions = [pb.Action(discrete=0)] * (n - 1 if n > 0 else 1)
        elif self.fault == "wrong-kind":
            actions = [pb.Action(continuous=pb.ContinuousAction(values=[0.0]))] * n
        elif self.fault == "out-of-range":
            actions = [pb.Action(discrete=7)] * n
        else:
            actions = [pb.Action(discrete=0)] * n
        return expert_pb2.ActResponse(actions=actions)


def worker_for(fault: str, address: str, delay_ms: int = 5000, bounds: str = "unbounded") -> Worker:
    """Starts the faulty worker of ``fault`` on ``address``."""
    description = f"a faulty CartPole-shaped test worker ({fault})"
    if fault == "slow":

        def slow(states: npt.NDArray[np.float32]) -> npt.NDArray[np.int64]:
            time.sleep(delay_ms / 1000)
            return np.zeros(len(states), dtype=np.int64)

        return serve(slow, observation_space(bounds), ACTIONS, address=address, description=description)
    if fault == "raise":

        def broken(states: npt.NDArray[np.float32]) -> npt.NDArray[np.int64]:
            raise RuntimeError(f"this test expert fails on purpose ({len(states)} states)")

        return serve(broken, observation_space(bounds), ACTIONS, address=address, description=description)
    dim = 5 if fault == "wrong-space" else 4
    return start(FaultyServicer(fault, observation_space(bounds, dim)), address)


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--fault", required=True, choices=FAULTS, help="what is wrong with its answers")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: %(default)s)")
    p.add_argument("--port", type=int, default=0, help="port to listen on; 0 picks a free one (default: 0)")
    p.add_argument("--delay-ms", type=int, default=5000, help="the slow fault's delay (default: %(default)s)")
    p.add_argument(
        "--observation-bounds",
        choices=("unbounded", "cartpole"),
        default="unbounded",
        help="bounds of the observation box Describe answers (default: %(default)s)",
    )
    args = p.parse_args(argv)
    worker = worker_for(args.fault, f"{args.host}:{args.port}", args.delay_ms, args.observation_bounds)
    return run_until_signalled(worker)


if __name__ == "__main__":
    sys.exit(main())
