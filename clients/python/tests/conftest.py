"""Fixtures of the client's tests, which run against a real annotation server.

The Rust integration test ``tests/integration/python_client.rs`` starts the servers (a real ledger,
the real experts) and runs this suite with:

- ``STAGGER_TEST_URL``: the plain-text gRPC address, ``http://127.0.0.1:PORT``;
- ``STAGGER_TEST_ADMIN_KEY``: that server's admin key (each test creates accounts of its own);
- ``STAGGER_TEST_EXPECTED``: a JSON file of states and the actions the Rust experts give on them;
- ``STAGGER_TEST_TLS_URL``, ``STAGGER_TEST_TLS_CA`` and ``STAGGER_TEST_TLS_API_KEY``: a second
  server serving TLS only, the PEM certificate it serves (self-signed for 127.0.0.1), and the key
  of an account on it.

Without them every test that needs a server fails, saying so: run
``cargo test -p stagger-tests --test integration python_client``. (The package, worker and ONNX
tests need none of these fixtures.)
"""

from __future__ import annotations

import json
import os
import uuid
from typing import Any, Callable, Iterator

import grpc
import pytest

from stagger_client import annotation_pb2 as pb
from stagger_client import annotation_pb2_grpc as pb_grpc

HOW = "run this suite through `cargo test -p stagger-tests --test integration python_client`"


def env(name: str) -> str:
    value = os.environ.get(name)
    if not value:
        pytest.fail(f"{name} is not set: {HOW}", pytrace=False)
    return value


@pytest.fixture(scope="session")
def url() -> str:
    return env("STAGGER_TEST_URL")


@pytest.fixture(scope="session")
def target(url: str) -> str:
    """``host:port`` of the plain-text server."""
    return url.removeprefix("http://")


@pytest.fixture(scope="session")
def admin(target: str) -> Iterator[Callable[..., Any]]:
    """Calls an Admin method with the server's admin key: ``admin("CreateAccount", request)``."""
    metadata = (("authorization", f"Bearer {env('STAGGER_TEST_ADMIN_KEY')}"),)
    channel = grpc.insecure_channel(target)
    stub = pb_grpc.AdminStub(channel)

    def call(method: str, request: Any) -> Any:
        return getattr(stub, method)(request, timeout=30, metadata=metadata)

    yield call
    channel.close()


@pytest.fixture
def account(admin: Callable[..., Any]) -> Callable[..., str]:
    """Creates a fresh account, ``account(budget=..., interactive_price=...)``; returns its key."""

    def make(budget: int = 100_000, **prices: int) -> str:
        r = admin(
            "CreateAccount",
            pb.CreateAccountRequest(name=f"py-{uuid.uuid4().hex[:12]}", budget=budget, **prices),
        )
        assert r.api_key
        return str(r.api_key)

    return make


@pytest.fixture(scope="session")
def expected() -> dict[str, Any]:
    """``{"cartpole": {"states": [[...]], "actions": [...]}, "pendulum": {...}}`` from the Rust
    experts."""
    with open(env("STAGGER_TEST_EXPECTED")) as f:
        data: dict[str, Any] = json.load(f)
    return data
