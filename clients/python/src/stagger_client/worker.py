"""An expert worker: any Python policy served over the expert worker protocol (``expert.v1``), so
that an annotation server can sell its labels.

The server is configured with the worker's address (``[[expert]] kind = "worker"``). It reads the
worker's spaces once with ``Describe`` and then sends each batch of states its learners pay for as
one ``Act`` call. The server does all the metering (prices, budgets, the ledger, idempotency); a
worker only answers, and must answer deterministically: the same state, the same action (a replay
of a charged request returns the stored labels without asking again).

    import numpy as np
    from stagger_client import Space
    from stagger_client.worker import serve

    def act(states: np.ndarray) -> np.ndarray:           # float32 (batch, 4) -> int (batch,)
        return (states[:, 2] > 0).astype(np.int64)

    with serve(act, Space.box([-np.inf] * 4, [np.inf] * 4), Space.discrete(2)) as worker:
        print(worker.address)                           # 127.0.0.1:PORT
        worker.wait()

The callable gets the states as one float32 array of shape ``(batch, obs_dim)`` (a discrete
observation space has ``obs_dim`` 1, holding the index) and returns one action per state: integers
of shape ``(batch,)`` for a discrete action space, numbers of shape ``(batch, dim)`` for a box. An
answer that does not fit (an exception, the wrong number of actions, the wrong kind, an action
outside the space) is refused with gRPC INTERNAL and a message saying what was wrong, so a faulty
policy never labels a state; the server checks the answers as well and charges nothing then.

As a command, it serves one of the repository's trained experts (``core/experts/*.safetensors``,
see :mod:`stagger_client.sb2`)::

    python -m stagger_client.worker --expert core/experts/CartPole-v1.safetensors [--host H] [--port P]

prints ``listening on HOST:PORT`` once it serves, and runs until SIGTERM or SIGINT (exit status 0).
"""

from __future__ import annotations

import argparse
import itertools
import logging
import signal
import sys
import threading
from concurrent import futures
from types import FrameType, TracebackType
from typing import Callable, Optional, Sequence

import grpc
import numpy as np
import numpy.typing as npt

from ._proto import annotation_pb2 as pb
from ._proto import expert_pb2
from ._proto import expert_pb2_grpc
from .models import Space
from .sb2 import Sb2Error, Sb2Expert

log = logging.getLogger("stagger_client.worker")

#: What a worker serves: float32 states of shape ``(batch, obs_dim)`` to one action per state.
Policy = Callable[[npt.NDArray[np.float32]], npt.ArrayLike]

#: Largest message a worker accepts or sends, as the client (a large batch is one message).
MAX_MESSAGE_BYTES = 256 << 20


class Worker:
    """A running worker's gRPC server. Use it as a context manager (it stops on exit), or call
    :meth:`stop`.

    Attributes:
        port: the port it listens on (the one the system chose when asked for port 0).
        address: ``host:port`` to configure the annotation server with.
    """

    def __init__(self, server: grpc.Server, host: str, port: int) -> None:
        self._server = server
        self.port = port
        self.address = f"{host}:{port}"

    def stop(self, grace: Optional[float] = None) -> None:
        """Stops serving: calls in progress get ``grace`` seconds to finish (``None``: none), new
        ones are refused. Returns once the server has stopped."""
        self._server.stop(grace).wait()

    def wait(self, timeout: Optional[float] = None) -> bool:
        """Blocks until the worker is stopped (by :meth:`stop` from another thread) or ``timeout``
        seconds have passed; True when it has stopped."""
        return not self._server.wait_for_termination(timeout)

    def __enter__(self) -> "Worker":
        return self

    def __exit__(
        self,
        exc_type: Optional[type[BaseException]],
        exc: Optional[BaseException],
        tb: Optional[TracebackType],
    ) -> None:
        self.stop(grace=1.0)

    def __repr__(self) -> str:
        return f"Worker({self.address!r})"


def start(
    servicer: expert_pb2_grpc.ExpertWorkerServicer,
    address: str = "127.0.0.1:0",
    *,
    max_workers: int = 4,
) -> Worker:
    """Serves any ``ExpertWorkerServicer`` (for workers that build the protocol's messages
    themselves) on ``address`` (``host:port``, port 0 for any free one) in plain text, with
    ``max_workers`` threads (so that many calls at once)."""
    host, sep, port_text = address.rpartition(":")
    if not sep or not host or not port_text.isdigit():
        raise ValueError(f"address must be host:port, not {address!r}")
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix="expert-worker"),
        options=[
            ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
            ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
            # A port already in use is an error, not shared with the process that has it.
            ("grpc.so_reuseport", 0),
        ],
    )
    expert_pb2_grpc.add_ExpertWorkerServicer_to_server(servicer, server)
    try:
        port = server.add_insecure_port(address)
    except RuntimeError as e:  # grpcio raises when it cannot bind
        raise OSError(f"cannot listen on {address}: {e}") from None
    if port == 0:
        raise OSError(f"cannot listen on {address}")
    server.start()
    return Worker(server, host, port)


def serve(
    act: Policy,
    observation_space: Space,
    action_space: Space,
    *,
    address: str = "127.0.0.1:0",
    description: str = "",
    max_workers: int = 4,
) -> Worker:
    """Serves the policy ``act`` as an expert worker on ``address`` and returns at once.

    ``observation_space`` and ``action_space`` are what ``Describe`` answers (the server checks
    them against its configuration): :meth:`Space.box` or :meth:`Space.discrete`.
    ``description`` is the one line the server's catalogue shows. ``act`` is called from up to
    ``max_workers`` threads at once; pass ``max_workers=1`` for a policy that is not thread-safe.
    """
    return start(
        PolicyServicer(act, observation_space, action_space, description),
        address,
        max_workers=max_workers,
    )


def _checked_space(space: Space, what: str) -> Space:
    """The space rebuilt through its constructors, which refuse a malformed one."""
    if not isinstance(space, Space):
        raise TypeError(f"the {what} space must be a stagger_client.Space, not {type(space).__name__}")
    if space.kind == "discrete":
        return Space.discrete(space.n if space.n is not None else 0)
    if space.low is None or space.high is None:
        raise ValueError(f"the {what} space is a box without bounds")
    return Space.box(space.low, space.high)


def space_name(space: Space) -> str:
    """``Discrete(n)`` or ``Box(dim)``, for messages."""
    return f"Discrete({space.n})" if space.kind == "discrete" else f"Box({space.dim})"


class Refused(Exception):
    """An answer of the policy that does not fit its action space; the message says why."""


def actions_to_pb(actions: npt.ArrayLike, space: Space, batch: int) -> list[pb.Action]:
    """One action message per state from the policy's answer to ``batch`` states, checked against
    ``space`` (:class:`Refused` when it does not fit)."""
    try:
        a = np.asarray(actions)
    except (ValueError, TypeError) as e:
        raise Refused(f"the expert's answer is not an array of actions ({e})") from None
    count = "a single value" if a.ndim == 0 else f"{a.shape[0]} actions"
    if a.ndim == 0 or a.shape[0] != batch:
        raise Refused(f"the expert returned {count} for {batch} states")
    want = (batch,) if space.kind == "discrete" else (batch, space.dim)
    if a.shape != want:
        raise Refused(
            f"the expert's actions have shape {a.shape}; {batch} states of {space_name(space)} need shape {want}"
        )
    if space.kind == "discrete":
        if a.dtype.kind not in "iu":
            raise Refused(f"the expert returned {a.dtype} actions for {space_name(space)}: they must be integers")
        assert space.n is not None
        outside = np.flatnonzero((a < 0) | (a >= space.n))
        if outside.size:
            i = int(outside[0])
            raise Refused(f"action {a[i]} of state {i} is outside {space_name(space)}")
        return [pb.Action(discrete=int(v)) for v in a.tolist()]
    if a.dtype.kind not in "fiu":
        raise Refused(f"the expert returned {a.dtype} actions for {space_name(space)}: they must be numbers")
    with np.errstate(over="ignore", invalid="ignore"):
        values = a.astype(np.float32)
    assert space.low is not None and space.high is not None
    bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
    if bad.size:
        i = int(bad[0])
        raise Refused(f"action {values[i].tolist()} of state {i} is not finite")
    outside = np.flatnonzero(((values < space.low) | (values > space.high)).any(axis=1))
    if outside.size:
        i = int(outside[0])
        raise Refused(
            f"action {values[i].tolist()} of state {i} is outside the action space's bounds "
            f"{space.low.tolist()}..{space.high.tolist()}"
        )
    return [pb.Action(continuous=pb.ContinuousAction(values=row)) for row in values.tolist()]


class PolicyServicer(expert_pb2_grpc.ExpertWorkerServicer):
    """The ``ExpertWorker`` service for one policy callable (see :func:`serve`)."""

    def __init__(self, act: Policy, observation_space: Space, action_space: Space, description: str = "") -> None:
        if not callable(act):
            raise TypeError(f"act must be callable, not {type(act).__name__}")
        self._act = act
        self.observation_space = _checked_space(observation_space, "observation")
        self.action_space = _checked_space(action_space, "action")
        self.description = description
        self._describe = expert_pb2.DescribeResponse(
            observation_space=self.observation_space.to_pb(),
            action_space=self.action_space.to_pb(),
            description=description,
        )

    def Describe(self, request: expert_pb2.DescribeRequest, context: grpc.ServicerContext) -> expert_pb2.DescribeResponse:
        return self._describe

    def Act(self, request: expert_pb2.ActRequest, context: grpc.ServicerContext) -> expert_pb2.ActResponse:
        batch, dim = len(request.states), self.observation_space.dim
        if batch == 0:
            return expert_pb2.ActResponse()
        for i, s in enumerate(request.states):
            if len(s.values) != dim:
                context.abort(
                    grpc.StatusCode.INVALID_ARGUMENT,
                    f"state {i} has {len(s.values)} values; {space_name(self.observation_space)} states have {dim}",
                )
        states = np.fromiter(
            itertools.chain.from_iterable(s.values for s in request.states), dtype=np.float32, count=batch * dim
        ).reshape(batch, dim)
        try:
            answer = self._act(states)
        except Exception as e:
            log.exception("the expert failed on a batch of %d states", batch)
            context.abort(
                grpc.StatusCode.INTERNAL,
                f"the expert failed on a batch of {batch} states: {type(e).__name__}: {e}",
            )
        try:
            actions = actions_to_pb(answer, self.action_space, batch)
        except Refused as e:
            log.error("refused the expert's answer: %s", e)
            context.abort(grpc.StatusCode.INTERNAL, str(e))
        return expert_pb2.ActResponse(actions=actions)


# --- The command ---------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m stagger_client.worker",
        description=(
            "Serve one of the repository's trained experts (an sb2-mlp-actor/v1 safetensors file, "
            "core/experts/*.safetensors) as an expert worker (gRPC service expert.v1.ExpertWorker, "
            "plain text), computed in numpy as the annotation server's built-in expert computes it. "
            "Prints 'listening on HOST:PORT' on stdout once it serves, then runs until SIGTERM or "
            "SIGINT, which stop it with exit status 0."
        ),
    )
    p.add_argument("--expert", required=True, metavar="PATH", help="the expert file (.safetensors)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default: %(default)s)")
    p.add_argument(
        "--port", type=int, default=0, help="port to listen on; 0 picks a free one (default: %(default)s)"
    )
    p.add_argument(
        "--description", default=None, help="the line Describe answers (default: one made from the file's metadata)"
    )
    return p


def run_until_signalled(worker: Worker, grace: float = 1.0) -> int:
    """Prints the worker's ``listening on HOST:PORT`` line, then blocks until SIGTERM or SIGINT
    and stops it; returns the exit status, 0. Call it from the main thread."""
    stop = threading.Event()

    def on_signal(signum: int, frame: Optional[FrameType]) -> None:
        stop.set()

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, on_signal)
    print(f"listening on {worker.address}", flush=True)
    # The handlers run in this thread between bytecodes: a bounded wait returns to the
    # interpreter at least every half second, so a signal is acted on even if it arrived while
    # the thread was blocked where it could not run the handler.
    while not stop.wait(0.5):
        pass
    worker.stop(grace)
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """The command line (see the module's documentation)."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="worker: %(message)s", stream=sys.stderr)
    try:
        expert = Sb2Expert.load(args.expert)
    except (OSError, Sb2Error) as e:
        print(f"worker: cannot load {args.expert}: {e}", file=sys.stderr)
        return 2
    host = f"[{args.host}]" if ":" in args.host and not args.host.startswith("[") else args.host
    try:
        worker = serve(
            expert.act,
            expert.observation_space,
            expert.action_space,
            address=f"{host}:{args.port}",
            description=args.description if args.description is not None else expert.description,
        )
    except (OSError, ValueError) as e:
        print(f"worker: {e}", file=sys.stderr)
        return 1
    log.info("serving %s: %s", args.expert, expert.description)
    return run_until_signalled(worker)


if __name__ == "__main__":
    sys.exit(main())
