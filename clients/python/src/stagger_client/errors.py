"""The exceptions of the client: one class per kind of refusal, all carrying the gRPC status.

Every error the server sends is a gRPC status plus a stable category in the ``x-stagger-error``
metadata entry (``budget_exhausted``, ``idempotency_mismatch``, ``in_flight``, ...). The client
raises it as a :class:`StaggerError` subclass chosen by code and category, so callers can catch
``BudgetExhausted`` rather than compare codes:

======================  ==========================  ==========================================
gRPC code               category                    exception
======================  ==========================  ==========================================
INVALID_ARGUMENT        ``invalid_argument``        :class:`InvalidArgument`
NOT_FOUND               ``not_found``               :class:`NotFound`
UNAUTHENTICATED         ``unauthenticated``         :class:`Unauthenticated`
PERMISSION_DENIED       ``permission_denied``       :class:`PermissionDenied`
RESOURCE_EXHAUSTED      ``budget_exhausted``        :class:`BudgetExhausted`
RESOURCE_EXHAUSTED      ``rate_limited``            :class:`RateLimited`
FAILED_PRECONDITION     ``idempotency_mismatch``    :class:`IdempotencyMismatch`
FAILED_PRECONDITION     ``run_closed``              :class:`RunClosed`
ABORTED                 ``in_flight``               :class:`InFlight`
UNAVAILABLE             ``unavailable``             :class:`Unavailable`
DEADLINE_EXCEEDED                                   :class:`DeadlineExceeded`
INTERNAL                ``internal``                :class:`Internal`
anything else                                       :class:`StaggerError`
======================  ==========================  ==========================================

Transient ones (UNAVAILABLE, DEADLINE_EXCEEDED, ABORTED, a rate limit) are retried by the client
before they are raised; see :class:`stagger_client.RetryPolicy`.
"""

from __future__ import annotations

from typing import Optional

import grpc

#: Metadata entry holding the error's category.
ERROR_KEY = "x-stagger-error"
#: Metadata entry holding the delay, in milliseconds, a rate-limited call should wait.
RETRY_AFTER_MS_KEY = "x-stagger-retry-after-ms"


class StaggerError(Exception):
    """A call the server refused, or that could not reach it.

    Attributes:
        code: the gRPC status code (``grpc.StatusCode``).
        details: the server's message.
        category: the server's error category (``x-stagger-error``), or ``None`` for a status the
            server did not make itself (a lost connection, a missed deadline).
        retry_after_ms: for a rate-limited call, the wait the server asked for.
    """

    def __init__(
        self,
        code: grpc.StatusCode,
        details: str,
        category: Optional[str] = None,
        retry_after_ms: Optional[int] = None,
    ) -> None:
        super().__init__(code, details, category)
        self.code = code
        self.details = details
        self.category = category
        self.retry_after_ms = retry_after_ms

    def __str__(self) -> str:
        category = f" ({self.category})" if self.category else ""
        return f"{self.code.name}{category}: {self.details}"


class InvalidArgument(StaggerError):
    """INVALID_ARGUMENT: a malformed request (a state of the wrong length, NaN, out of bounds, an
    oversized batch, ...). Nothing was charged."""


class NotFound(StaggerError):
    """NOT_FOUND: an unknown run, expert or environment. Nothing was charged."""


class Unauthenticated(StaggerError):
    """UNAUTHENTICATED: a missing, wrong or revoked API key."""


class PermissionDenied(StaggerError):
    """PERMISSION_DENIED: a run of another account, or an admin call with an account key."""


class BudgetExhausted(StaggerError):
    """RESOURCE_EXHAUSTED: the request would overspend the account's budget or the run's cap.

    A refused request is refused whole: nothing of it was charged.
    """


class RateLimited(StaggerError):
    """RESOURCE_EXHAUSTED with category ``rate_limited``: the account is over its request rate.

    Raised only once the retries (which wait :attr:`retry_after_ms` each) are used up.
    """


class FailedPrecondition(StaggerError):
    """FAILED_PRECONDITION: see :class:`IdempotencyMismatch` and :class:`RunClosed`."""


class IdempotencyMismatch(FailedPrecondition):
    """The idempotency key was used before with another payload; nothing was charged."""


class RunClosed(FailedPrecondition):
    """The run is closed: it takes no more charging requests."""


class InFlight(StaggerError):
    """ABORTED: a request with the same idempotency key is still being processed (retried)."""


class Unavailable(StaggerError):
    """UNAVAILABLE: the server could not be reached or its ledger is down (retried first)."""


class DeadlineExceeded(StaggerError):
    """DEADLINE_EXCEEDED: no answer within the client's timeout (retried first)."""


class Internal(StaggerError):
    """INTERNAL: a fault in the server, or a response this client cannot read."""


_BY_CATEGORY: dict[tuple[grpc.StatusCode, str], type[StaggerError]] = {
    (grpc.StatusCode.RESOURCE_EXHAUSTED, "budget_exhausted"): BudgetExhausted,
    (grpc.StatusCode.RESOURCE_EXHAUSTED, "rate_limited"): RateLimited,
    (grpc.StatusCode.FAILED_PRECONDITION, "idempotency_mismatch"): IdempotencyMismatch,
    (grpc.StatusCode.FAILED_PRECONDITION, "run_closed"): RunClosed,
    (grpc.StatusCode.ABORTED, "in_flight"): InFlight,
}

_BY_CODE: dict[grpc.StatusCode, type[StaggerError]] = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidArgument,
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.UNAUTHENTICATED: Unauthenticated,
    grpc.StatusCode.PERMISSION_DENIED: PermissionDenied,
    grpc.StatusCode.RESOURCE_EXHAUSTED: BudgetExhausted,
    grpc.StatusCode.FAILED_PRECONDITION: FailedPrecondition,
    grpc.StatusCode.ABORTED: InFlight,
    grpc.StatusCode.UNAVAILABLE: Unavailable,
    grpc.StatusCode.DEADLINE_EXCEEDED: DeadlineExceeded,
    grpc.StatusCode.INTERNAL: Internal,
}


def error_for(
    code: grpc.StatusCode,
    details: str,
    category: Optional[str] = None,
    retry_after_ms: Optional[int] = None,
) -> StaggerError:
    """The exception of a status: by code and category where the category refines the code,
    else by code alone."""
    cls = _BY_CATEGORY.get((code, category or "")) or _BY_CODE.get(code, StaggerError)
    return cls(code, details, category, retry_after_ms)


def from_rpc_error(error: grpc.RpcError) -> StaggerError:
    """The :class:`StaggerError` of a failed gRPC call (a ``grpc.RpcError`` that is a ``grpc.Call``)."""
    code_fn = getattr(error, "code", None)
    code = code_fn() if callable(code_fn) else None
    if not isinstance(code, grpc.StatusCode):
        code = grpc.StatusCode.UNKNOWN
    details_fn = getattr(error, "details", None)
    details = details_fn() if callable(details_fn) else None
    trailers_fn = getattr(error, "trailing_metadata", None)
    trailers = (trailers_fn() if callable(trailers_fn) else None) or ()
    category: Optional[str] = None
    retry_after_ms: Optional[int] = None
    for key, value in trailers:
        text = value.decode("utf-8", "replace") if isinstance(value, bytes) else str(value)
        if key == ERROR_KEY:
            category = text
        elif key == RETRY_AFTER_MS_KEY:
            try:
                retry_after_ms = int(text)
            except ValueError:
                retry_after_ms = None
    return error_for(code, details or str(error), category, retry_after_ms)
