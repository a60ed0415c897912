"""Python client of the stagger annotation server.

The server sells expert labels: each state of an offline demonstration and each state a learner
asks about is charged against the account's budget, durably, before the labels leave. This package
wraps its gRPC API (``annotation.v1``) for numpy users::

    import numpy as np
    import stagger_client

    with stagger_client.connect("http://127.0.0.1:50051", api_key="stg_...") as client:
        with client.open_run("cartpole", label="my experiment") as run:
            demo = run.demonstrate(episodes=2, seed=0)        # offline price per delivered state
            labels = run.annotate(np.zeros((3, 4)))           # interactive price per state
            print(labels.actions, labels.charged, run.usage().spent)

Failures raise :class:`StaggerError` subclasses carrying the gRPC status code (``.code``) and the
server's error category (``.category``), e.g. :class:`BudgetExhausted` for RESOURCE_EXHAUSTED.
Transient failures are retried with the same idempotency key, so a charge is never paid twice.
The generated protobuf modules are ``stagger_client.annotation_pb2`` and
``stagger_client.annotation_pb2_grpc`` (``AnnotationStub``, ``AdminStub``), and for the expert
worker protocol ``stagger_client.expert_pb2`` and ``stagger_client.expert_pb2_grpc``
(``ExpertWorkerStub``, ``ExpertWorkerServicer``).

The other side of the server is here too: :mod:`stagger_client.worker` serves any Python policy as
an expert worker the server sells labels of (``serve(act, observation_space, action_space)``, or
``python -m stagger_client.worker --expert FILE``), and :mod:`stagger_client.sb2` runs the
repository's trained experts in numpy as the server does.
"""

from ._proto import annotation_pb2, annotation_pb2_grpc, expert_pb2, expert_pb2_grpc
from .client import NO_RETRIES, Client, RetryPolicy, Run, connect
from .errors import (
    BudgetExhausted,
    DeadlineExceeded,
    FailedPrecondition,
    IdempotencyMismatch,
    InFlight,
    Internal,
    InvalidArgument,
    NotFound,
    PermissionDenied,
    RateLimited,
    RunClosed,
    StaggerError,
    Unauthenticated,
    Unavailable,
)
from .models import (
    Catalog,
    Demonstration,
    Environment,
    Expert,
    Labels,
    Prices,
    RunInfo,
    Space,
    Trajectory,
    Usage,
)

__version__ = "0.1.0"

__all__ = [
    "NO_RETRIES",
    "BudgetExhausted",
    "Catalog",
    "Client",
    "DeadlineExceeded",
    "Demonstration",
    "Environment",
    "Expert",
    "FailedPrecondition",
    "IdempotencyMismatch",
    "InFlight",
    "Internal",
    "InvalidArgument",
    "Labels",
    "NotFound",
    "PermissionDenied",
    "Prices",
    "RateLimited",
    "RetryPolicy",
    "Run",
    "RunClosed",
    "RunInfo",
    "Space",
    "StaggerError",
    "Trajectory",
    "Unauthenticated",
    "Unavailable",
    "Usage",
    "annotation_pb2",
    "annotation_pb2_grpc",
    "connect",
    "expert_pb2",
    "expert_pb2_grpc",
]
