"""Plain values the client returns, read from the protobuf messages: states and actions as numpy
arrays, everything else as frozen dataclasses."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Optional, Sequence

import grpc
import numpy as np
import numpy.typing as npt

from ._proto import annotation_pb2 as pb
from .errors import Internal

#: Discrete actions: int64 indices, shape ``(n,)``. Continuous actions: float32, shape ``(n, k)``.
Actions = npt.NDArray[np.generic]
#: States: float32, shape ``(n, d)``.
States = npt.NDArray[np.float32]


@dataclass(frozen=True)
class Space:
    """A space of observations or actions: ``discrete`` (indices ``0..n-1``; as a state, a vector
    of length 1 holding the index) or ``box`` (float32 vectors between ``low`` and ``high``,
    infinite where unbounded). Make one with :meth:`discrete` or :meth:`box`, which check it."""

    kind: Literal["discrete", "box"]
    #: Number of values of a discrete space (``None`` for a box).
    n: Optional[int] = None
    low: Optional[npt.NDArray[np.float32]] = field(default=None, compare=False)
    high: Optional[npt.NDArray[np.float32]] = field(default=None, compare=False)

    @property
    def dim(self) -> int:
        """Length of a state vector of this space (1 for a discrete space)."""
        return 1 if self.kind == "discrete" or self.low is None else len(self.low)

    @staticmethod
    def discrete(n: int) -> "Space":
        """``Discrete(n)``: the indices ``0..n-1`` (``n`` at least 1)."""
        if isinstance(n, bool) or int(n) != n or n < 1:
            raise ValueError(f"a discrete space needs n >= 1, not {n!r}")
        return Space("discrete", n=int(n))

    @staticmethod
    def box(low: npt.ArrayLike, high: npt.ArrayLike) -> "Space":
        """A box of float32 vectors, ``low <= x <= high`` elementwise; ``-inf``/``inf`` leave a
        dimension unbounded. ``low`` and ``high`` are 1-D, of the same length (at least 1)."""
        lo = np.array(low, dtype=np.float32).reshape(-1) if np.ndim(low) <= 1 else None
        hi = np.array(high, dtype=np.float32).reshape(-1) if np.ndim(high) <= 1 else None
        if lo is None or hi is None or lo.shape != hi.shape or lo.size == 0:
            raise ValueError(
                f"a box needs 1-D low and high of one length, not shapes {np.shape(low)} and {np.shape(high)}"
            )
        if np.isnan(lo).any() or np.isnan(hi).any() or (lo > hi).any():
            raise ValueError(f"a box needs low <= high everywhere, not {lo.tolist()} and {hi.tolist()}")
        return Space("box", low=lo, high=hi)

    @staticmethod
    def from_pb(m: pb.Space) -> "Space":
        if m.WhichOneof("kind") == "discrete":
            return Space("discrete", n=m.discrete.n)
        return Space(
            "box",
            low=np.array(m.box.low, dtype=np.float32),
            high=np.array(m.box.high, dtype=np.float32),
        )

    def to_pb(self) -> pb.Space:
        """The space as the protocol's message (infinite bounds stay infinite)."""
        if self.kind == "discrete":
            if self.n is None:
                raise ValueError("a discrete space without n")
            return pb.Space(discrete=pb.DiscreteSpace(n=self.n))
        if self.low is None or self.high is None:
            raise ValueError("a box space without bounds")
        return pb.Space(box=pb.BoxSpace(low=self.low.tolist(), high=self.high.tolist()))


@dataclass(frozen=True)
class Prices:
    """Integer credits per annotated state."""

    offline: int
    interactive: int

    @staticmethod
    def from_pb(m: pb.Prices) -> "Prices":
        return Prices(offline=m.offline, interactive=m.interactive)


@dataclass(frozen=True)
class Expert:
    """One expert policy of the catalogue."""

    name: str
    environment: str
    description: str
    observation_space: Space
    action_space: Space
    default_prices: Prices
    #: Mean return over 20 seeded episodes in the server's environment, when known.
    reference_return: Optional[float]

    @staticmethod
    def from_pb(m: pb.ExpertInfo) -> "Expert":
        return Expert(
            name=m.name,
            environment=m.environment,
            description=m.description,
            observation_space=Space.from_pb(m.observation_space),
            action_space=Space.from_pb(m.action_space),
            default_prices=Prices.from_pb(m.default_prices),
            reference_return=m.reference_return if m.HasField("reference_return") else None,
        )


@dataclass(frozen=True)
class Environment:
    """One environment the server rolls experts out in."""

    name: str
    description: str
    observation_space: Space
    action_space: Space
    #: Time limit of an episode.
    horizon: int

    @staticmethod
    def from_pb(m: pb.EnvironmentInfo) -> "Environment":
        return Environment(
            name=m.name,
            description=m.description,
            observation_space=Space.from_pb(m.observation_space),
            action_space=Space.from_pb(m.action_space),
            horizon=m.horizon,
        )


@dataclass(frozen=True)
class Catalog:
    """What the server offers."""

    experts: tuple[Expert, ...]
    environments: tuple[Environment, ...]

    def expert(self, name: str) -> Expert:
        """The expert called ``name`` (``KeyError`` if there is none)."""
        for e in self.experts:
            if e.name == name:
                return e
        raise KeyError(name)

    @staticmethod
    def from_pb(m: pb.Catalog) -> "Catalog":
        return Catalog(
            experts=tuple(Expert.from_pb(e) for e in m.experts),
            environments=tuple(Environment.from_pb(e) for e in m.environments),
        )


@dataclass(frozen=True)
class Usage:
    """Spending of a run or an account, computed by the server from its ledger."""

    budget: int
    spent: int
    remaining: int
    offline_count: int
    interactive_count: int
    offline_cost: int
    interactive_cost: int

    @staticmethod
    def from_pb(m: pb.Usage) -> "Usage":
        return Usage(
            budget=m.budget,
            spent=m.spent,
            remaining=m.remaining,
            offline_count=m.offline_count,
            interactive_count=m.interactive_count,
            offline_cost=m.offline_cost,
            interactive_cost=m.interactive_cost,
        )


@dataclass(frozen=True)
class RunInfo:
    """A run as the server last reported it."""

    run_id: str
    account_id: str
    expert: str
    environment: str
    #: Fixed when the run was opened.
    prices: Prices
    budget_cap: Optional[int]
    closed: bool
    label: str
    #: Unix milliseconds.
    created_at_ms: int
    usage: Usage

    @staticmethod
    def from_pb(m: pb.Run) -> "RunInfo":
        return RunInfo(
            run_id=m.run_id,
            account_id=m.account_id,
            expert=m.expert,
            environment=m.environment,
            prices=Prices.from_pb(m.prices),
            budget_cap=m.budget_cap if m.HasField("budget_cap") else None,
            closed=m.closed,
            label=m.label,
            created_at_ms=m.created_at_ms,
            usage=Usage.from_pb(m.usage),
        )


@dataclass(frozen=True)
class Labels:
    """The answer to one :meth:`stagger_client.Run.annotate` request."""

    #: The expert's actions, one per state, in order (see :data:`Actions`).
    actions: Actions = field(compare=False)
    #: Credits charged for the request (also reported on a replay, where nothing new was charged).
    charged: int
    #: True when the server replayed an earlier request with the same key.
    replayed: bool
    idempotency_key: str


@dataclass(frozen=True)
class Trajectory:
    """One expert demonstration episode (in ``one_state_per_episode`` mode: its one sampled step;
    in ``subsampled`` mode: its every ``every``-th step)."""

    episode: int
    env_seed: int
    #: Step index of each delivered step, shape ``(T,)``.
    t: npt.NDArray[np.int64] = field(compare=False)
    #: The states, float32, shape ``(T, d)``.
    states: States = field(compare=False)
    #: The expert's action on each state (see :data:`Actions`).
    actions: Actions = field(compare=False)
    rewards: npt.NDArray[np.float64] = field(compare=False)
    terminated: npt.NDArray[np.bool_] = field(compare=False)
    truncated: npt.NDArray[np.bool_] = field(compare=False)
    #: Undiscounted return and length of the whole episode.
    episode_return: float
    episode_length: int
    #: Credits charged for this trajectory's delivered states.
    charged: int
    replayed: bool

    @staticmethod
    def from_pb(m: pb.Trajectory) -> "Trajectory":
        steps = m.steps
        return Trajectory(
            episode=m.episode,
            env_seed=m.env_seed,
            t=np.fromiter((s.t for s in steps), dtype=np.int64, count=len(steps)),
            states=states_from_pb([s.state for s in steps]),
            actions=actions_from_pb([s.action for s in steps]),
            rewards=np.fromiter((s.reward for s in steps), dtype=np.float64, count=len(steps)),
            terminated=np.fromiter((s.terminated for s in steps), dtype=np.bool_, count=len(steps)),
            truncated=np.fromiter((s.truncated for s in steps), dtype=np.bool_, count=len(steps)),
            episode_return=m.episode_return,
            episode_length=m.episode_length,
            charged=m.charged,
            replayed=m.replayed,
        )


@dataclass(frozen=True)
class Demonstration:
    """The answer to one :meth:`stagger_client.Run.demonstrate` request."""

    trajectories: tuple[Trajectory, ...]
    idempotency_key: str

    @property
    def charged(self) -> int:
        """Credits charged for the whole request."""
        return sum(t.charged for t in self.trajectories)

    @property
    def replayed(self) -> bool:
        """True when the server replayed an earlier request with the same key."""
        return any(t.replayed for t in self.trajectories)

    def states(self) -> States:
        """Every delivered state, episodes one after another, shape ``(N, d)``."""
        return np.concatenate([t.states for t in self.trajectories]) if self.trajectories else np.empty((0, 0), np.float32)

    def actions(self) -> Actions:
        """The expert's action on each of :meth:`states`."""
        if not self.trajectories:
            return np.empty((0,), np.int64)
        return np.concatenate([t.actions for t in self.trajectories])


def states_to_pb(states: npt.ArrayLike) -> list[pb.State]:
    """States as messages: a 2-D array-like of shape ``(n, d)``, or one state of shape ``(d,)``."""
    a = np.asarray(states, dtype=np.float32)
    if a.ndim == 1:
        a = a[np.newaxis, :]
    if a.ndim != 2:
        raise ValueError(f"states must be one state (d,) or a batch (n, d), not shape {a.shape}")
    return [pb.State(values=row.tolist()) for row in a]


def states_from_pb(states: Sequence[pb.State]) -> States:
    if not states:
        return np.empty((0, 0), dtype=np.float32)
    return np.array([list(s.values) for s in states], dtype=np.float32)


def actions_from_pb(actions: Sequence[pb.Action]) -> Actions:
    """Actions as one array: int64 ``(n,)`` when discrete, float32 ``(n, k)`` when continuous."""
    if not actions:
        return np.empty((0,), dtype=np.int64)
    kinds = {a.WhichOneof("kind") for a in actions}
    if kinds == {"discrete"}:
        return np.fromiter((a.discrete for a in actions), dtype=np.int64, count=len(actions))
    if kinds == {"continuous"}:
        return np.array([list(a.continuous.values) for a in actions], dtype=np.float32)
    raise Internal(grpc.StatusCode.INTERNAL, f"the server answered actions of kinds {sorted(map(str, kinds))}")
