"""The client: a connection to one annotation server (:class:`Client`) and the runs opened on it
(:class:`Run`)."""

from __future__ import annotations

import logging
import os
import time
import uuid
from dataclasses import dataclass, field
from types import TracebackType
from typing import Callable, Literal, Optional, TypeVar, Union

import grpc
import numpy.typing as npt

from ._proto import annotation_pb2 as pb
from ._proto import annotation_pb2_grpc as pb_grpc
from .errors import StaggerError, from_rpc_error
from .models import (
    Catalog,
    Demonstration,
    Labels,
    RunInfo,
    Trajectory,
    Usage,
    actions_from_pb,
    states_to_pb,
)

log = logging.getLogger("stagger_client")

T = TypeVar("T")

#: Largest message the client sends or accepts (a long demonstration is one large stream).
MAX_MESSAGE_BYTES = 256 << 20

_TRANSIENT = frozenset(
    {
        grpc.StatusCode.UNAVAILABLE,
        grpc.StatusCode.DEADLINE_EXCEEDED,
        grpc.StatusCode.ABORTED,
    }
)


@dataclass(frozen=True)
class RetryPolicy:
    """How the client retries a call that failed transiently.

    A retry resends the very same request, idempotency key included, so a charging request whose
    answer was lost (the server committed the charge, the connection broke before the labels
    arrived) is replayed by the server, not charged again. A rate-limited refusal
    (RESOURCE_EXHAUSTED, category ``rate_limited``) is retried after the wait the server asks for;
    a spent budget is never retried.
    """

    #: Retries after the first attempt.
    max_retries: int = 6
    #: First wait in seconds, doubled after each retry up to ``max_backoff``.
    initial_backoff: float = 0.05
    max_backoff: float = 2.0
    #: Codes retried: UNAVAILABLE (no connection, lost connection, ledger down), DEADLINE_EXCEEDED
    #: and ABORTED (the same key still in flight).
    retry_codes: frozenset[grpc.StatusCode] = field(default=_TRANSIENT)

    def wait(self, error: StaggerError, backoff: float) -> Optional[float]:
        """Seconds to wait before retrying after ``error``, or ``None`` when it is final."""
        if error.code == grpc.StatusCode.RESOURCE_EXHAUSTED:
            if error.category != "rate_limited":
                return None
            asked = (error.retry_after_ms if error.retry_after_ms is not None else 1000) / 1000
            return max(asked, backoff)
        return backoff if error.code in self.retry_codes else None


#: No retries at all.
NO_RETRIES = RetryPolicy(max_retries=0)

_COMPRESSION = {"gzip": grpc.Compression.Gzip, "none": grpc.Compression.NoCompression}


def _target(url: str) -> tuple[str, Optional[bool]]:
    """``host:port`` and whether the scheme asked for TLS (``None``: no scheme given)."""
    for scheme, tls in (("https://", True), ("http://", False)):
        if url.startswith(scheme):
            return url[len(scheme) :].rstrip("/"), tls
    if "://" in url:
        raise ValueError(f"unsupported URL scheme in {url!r}: use http://, https:// or host:port")
    return url, None


class Client:
    """A connection to an annotation server, authenticated with an account's API key.

    Every call sends ``authorization: Bearer <api_key>``; each attempt waits at most ``timeout``
    seconds, and transient failures are retried per ``retry``. Use it as a context manager, or call
    :meth:`close`. See :func:`connect` for the arguments.
    """

    def __init__(
        self,
        url: str,
        api_key: str,
        *,
        tls: Optional[bool] = None,
        ca_cert: Union[str, "os.PathLike[str]", bytes, None] = None,
        server_name: Optional[str] = None,
        compression: Optional[str] = None,
        timeout: float = 60.0,
        retry: RetryPolicy = RetryPolicy(),
        options: tuple[tuple[str, Union[str, int]], ...] = (),
    ) -> None:
        target, scheme_tls = _target(url)
        if tls is None:
            tls = scheme_tls if scheme_tls is not None else ca_cert is not None
        elif scheme_tls is not None and tls != scheme_tls:
            raise ValueError(f"tls={tls} contradicts the URL {url!r}")
        if ca_cert is not None and not tls:
            raise ValueError("ca_cert is given but the connection is plain text (use https://)")
        if compression is not None and compression.lower() not in _COMPRESSION:
            raise ValueError(
                f"compression {compression!r}: the Python gRPC client compresses with 'gzip' only "
                "(the server also speaks zstd, which grpcio does not)"
            )
        if not api_key or any(ord(c) < 0x20 or ord(c) > 0x7E for c in api_key):
            raise ValueError("the API key must be non-empty printable ASCII")
        self.url = url
        self.timeout = timeout
        self.retry = retry
        #: Retries made so far (after transient errors), over all calls of this client.
        self.retries = 0
        self._metadata = (("authorization", f"Bearer {api_key}"),)
        opts: list[tuple[str, Union[str, int]]] = [
            ("grpc.max_send_message_length", MAX_MESSAGE_BYTES),
            ("grpc.max_receive_message_length", MAX_MESSAGE_BYTES),
        ]
        if server_name is not None:
            opts.append(("grpc.ssl_target_name_override", server_name))
        opts.extend(options)
        algo = _COMPRESSION[compression.lower()] if compression is not None else None
        if tls:
            if isinstance(ca_cert, (str, os.PathLike)):
                with open(ca_cert, "rb") as f:
                    roots: Optional[bytes] = f.read()
            else:
                roots = ca_cert
            creds = grpc.ssl_channel_credentials(root_certificates=roots)
            self._channel = grpc.secure_channel(target, creds, options=opts, compression=algo)
        else:
            self._channel = grpc.insecure_channel(target, options=opts, compression=algo)
        self._stub = pb_grpc.AnnotationStub(self._channel)

    # -- plumbing ------------------------------------------------------------------------------

    def _call(self, what: str, attempt: Callable[[float, tuple[tuple[str, str], ...]], T]) -> T:
        """Runs ``attempt(timeout, metadata)`` until it succeeds, fails for good, or the retries
        are used up; raises the :class:`StaggerError` of the last failure."""
        backoff = self.retry.initial_backoff
        retries = 0
        while True:
            try:
                return attempt(self.timeout, self._metadata)
            except grpc.RpcError as e:
                error = from_rpc_error(e)
                wait = self.retry.wait(error, backoff) if retries < self.retry.max_retries else None
                if wait is None:
                    raise error from e
                retries += 1
                self.retries += 1
                log.info("%s: %s; retry %d in %.3f s", what, error, retries, wait)
                time.sleep(wait)
                backoff = min(backoff * 2, self.retry.max_backoff)

    # -- the API -------------------------------------------------------------------------------

    def catalog(self) -> Catalog:
        """The experts and environments the server offers, with spaces and default prices."""
        m = self._call(
            "ListCatalog",
            lambda t, md: self._stub.ListCatalog(pb.ListCatalogRequest(), timeout=t, metadata=md),
        )
        return Catalog.from_pb(m)

    def usage(self) -> Usage:
        """Spending of the whole account."""
        return self._usage("")

    def _usage(self, run_id: str) -> Usage:
        req = pb.GetUsageRequest(run_id=run_id)
        m = self._call("GetUsage", lambda t, md: self._stub.GetUsage(req, timeout=t, metadata=md))
        return Usage.from_pb(m)

    def open_run(
        self,
        expert: str,
        *,
        environment: str = "",
        budget_cap: Optional[int] = None,
        label: str = "",
    ) -> "Run":
        """Opens a run of ``expert`` (in its own environment unless ``environment`` names another);
        the prices are fixed now. ``budget_cap`` caps the run's spending below the account's
        remaining budget.

        OpenRun carries no idempotency key: a retry after a lost answer may leave one more open,
        empty run behind (it costs nothing).
        """
        req = pb.OpenRunRequest(expert=expert, environment=environment, label=label)
        if budget_cap is not None:
            req.budget_cap = budget_cap
        m = self._call("OpenRun", lambda t, md: self._stub.OpenRun(req, timeout=t, metadata=md))
        return Run(self, RunInfo.from_pb(m))

    def run(self, run_id: str) -> "Run":
        """An existing run of the account, e.g. to go on after a restart."""
        return Run(self, self._get_run(run_id))

    def _get_run(self, run_id: str) -> RunInfo:
        req = pb.GetRunRequest(run_id=run_id)
        m = self._call("GetRun", lambda t, md: self._stub.GetRun(req, timeout=t, metadata=md))
        return RunInfo.from_pb(m)

    def close(self) -> None:
        """Closes the connection (runs stay open on the server)."""
        self._channel.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(
        self,
        exc_type: Optional[type[BaseException]],
        exc: Optional[BaseException],
        tb: Optional[TracebackType],
    ) -> None:
        self.close()


def _new_key() -> str:
    return uuid.uuid4().hex


class Run:
    """One open run: demonstrations and annotations charged to it.

    Each charging call takes an ``idempotency_key`` (default: a fresh random one). Calling again
    with the same key and the same payload replays the first answer without charging; with another
    payload it raises :class:`~stagger_client.IdempotencyMismatch`. The client's own retries always
    reuse the key. Use it as a context manager to close the run at the end.
    """

    def __init__(self, client: Client, info: RunInfo) -> None:
        self.client = client
        #: The run as last read from the server (opening, :meth:`refresh`, :meth:`close`).
        self.info = info

    @property
    def run_id(self) -> str:
        return self.info.run_id

    def annotate(self, states: npt.ArrayLike, *, idempotency_key: Optional[str] = None) -> Labels:
        """The expert's actions on ``states``, charged at the run's interactive price each.

        ``states`` is an array-like of shape ``(n, d)`` (or one state of shape ``(d,)``), sent as
        float32. Returns :class:`~stagger_client.Labels`: ``actions`` is int64 of shape ``(n,)``
        for a discrete expert, float32 ``(n, k)`` for a continuous one. A request that would
        overspend raises :class:`~stagger_client.BudgetExhausted` and charges nothing; a state of
        the wrong length, NaN or out of bounds raises :class:`~stagger_client.InvalidArgument`.
        """
        key = idempotency_key or _new_key()
        req = pb.AnnotateRequest(run_id=self.run_id, idempotency_key=key, states=states_to_pb(states))
        stub = self.client._stub
        m = self.client._call("Annotate", lambda t, md: stub.Annotate(req, timeout=t, metadata=md))
        return Labels(
            actions=actions_from_pb(m.actions),
            charged=m.charged,
            replayed=m.replayed,
            idempotency_key=m.idempotency_key or key,
        )

    def demonstrate(
        self,
        episodes: int,
        *,
        seed: int = 0,
        mode: Literal["full", "one_state_per_episode", "subsampled"] = "full",
        every: Optional[int] = None,
        idempotency_key: Optional[str] = None,
    ) -> Demonstration:
        """Offline demonstrations: the server rolls the expert out for ``episodes`` episodes
        (episode ``i`` seeded from ``(seed, i)``) and returns every trajectory, each delivered
        state charged at the run's offline price. In ``one_state_per_episode`` mode each episode
        delivers one uniformly drawn step; in ``subsampled`` mode every ``every``-th step from a
        phase drawn per episode in ``0..every`` (an episode that ends before its phase delivers
        none). The whole request is charged before the first trajectory leaves, or refused whole
        (:class:`~stagger_client.BudgetExhausted`).
        """
        modes = {
            "full": pb.DEMONSTRATION_MODE_FULL,
            "one_state_per_episode": pb.DEMONSTRATION_MODE_ONE_STATE_PER_EPISODE,
            "subsampled": pb.DEMONSTRATION_MODE_SUBSAMPLED,
        }
        if mode not in modes:
            raise ValueError(f"mode must be one of {sorted(modes)}, not {mode!r}")
        if (mode == "subsampled") != (every is not None):
            raise ValueError("`every` is given with mode='subsampled' and only with it")
        if every is not None and (isinstance(every, bool) or not isinstance(every, int) or every < 1):
            raise ValueError(f"every must be an integer of at least 1, not {every!r}")
        key = idempotency_key or _new_key()
        req = pb.DemonstrateRequest(
            run_id=self.run_id,
            idempotency_key=key,
            episodes=episodes,
            seed=seed,
            mode=modes[mode],
            every=every or 0,
        )
        stub = self.client._stub

        def attempt(t: float, md: tuple[tuple[str, str], ...]) -> list[pb.Trajectory]:
            # A stream cut in the middle is retried whole, with the same key: a replay.
            return list(stub.Demonstrate(req, timeout=t, metadata=md))

        trajectories = self.client._call("Demonstrate", attempt)
        return Demonstration(
            trajectories=tuple(Trajectory.from_pb(m) for m in trajectories), idempotency_key=key
        )

    def usage(self) -> Usage:
        """Spending of this run."""
        return self.client._usage(self.run_id)

    def refresh(self) -> RunInfo:
        """Reads the run again (usage included)."""
        self.info = self.client._get_run(self.run_id)
        return self.info

    def close(self) -> RunInfo:
        """Closes the run: later charging requests on it raise :class:`~stagger_client.RunClosed`."""
        req = pb.CloseRunRequest(run_id=self.run_id)
        stub = self.client._stub
        m = self.client._call("CloseRun", lambda t, md: stub.CloseRun(req, timeout=t, metadata=md))
        self.info = RunInfo.from_pb(m)
        return self.info

    def __enter__(self) -> "Run":
        return self

    def __exit__(
        self,
        exc_type: Optional[type[BaseException]],
        exc: Optional[BaseException],
        tb: Optional[TracebackType],
    ) -> None:
        if not self.info.closed:
            self.close()


def connect(
    url: str,
    api_key: str,
    *,
    tls: Optional[bool] = None,
    ca_cert: Union[str, "os.PathLike[str]", bytes, None] = None,
    server_name: Optional[str] = None,
    compression: Optional[str] = None,
    timeout: float = 60.0,
    retry: RetryPolicy = RetryPolicy(),
    check: bool = True,
) -> Client:
    """Connects to the annotation server at ``url``.

    Args:
        url: ``http://host:port`` (plain text), ``https://host:port`` (TLS), or ``host:port``
            (plain text unless ``tls`` or ``ca_cert`` is given).
        api_key: the account's key, sent as ``authorization: Bearer <api_key>`` on every call.
        tls: force TLS on or off (must agree with the URL's scheme when it has one).
        ca_cert: PEM file (path) or PEM bytes of the certificate authorities to trust; default:
            the system's roots.
        server_name: the name to check the server's certificate against, when it is not the URL's
            host.
        compression: ``"gzip"`` to send requests gzip-compressed (grpcio reads compressed
            responses either way).
        timeout: seconds each attempt of a call may take.
        retry: the retries of transient errors (:data:`NO_RETRIES` for none).
        check: make one usage call now, so that an unreachable server or a wrong key fails here
            (:class:`~stagger_client.Unavailable`, :class:`~stagger_client.Unauthenticated`)
            rather than at the first annotation.
    """
    client = Client(
        url,
        api_key,
        tls=tls,
        ca_cert=ca_cert,
        server_name=server_name,
        compression=compression,
        timeout=timeout,
        retry=retry,
    )
    if check:
        try:
            client.usage()
        except BaseException:
            client.close()
            raise
    return client
