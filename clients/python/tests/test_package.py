"""The package itself: its generated modules match the proto, it is the one of this checkout, and
statuses map to the documented exceptions. These need no server."""

from __future__ import annotations

import pathlib
import shutil
import subprocess
import sys
import zipfile

import grpc
import pytest

import stagger_client
from stagger_client.errors import error_for

HERE = pathlib.Path(__file__).resolve().parent
PACKAGE = HERE.parent


def test_the_checked_in_stubs_are_what_the_proto_generates() -> None:
    r = subprocess.run(
        [str(PACKAGE / "generate.sh"), "--check"],
        env={"PYTHON": sys.executable, "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, f"{r.stdout}\n{r.stderr}"
    assert "current" in r.stderr


@pytest.mark.parametrize(
    ("proto", "message", "stale"),
    [
        ("annotation/v1/annotation.proto", "message Usage {", "annotation_pb2.py"),
        ("expert/v1/expert.proto", "message ActResponse {", "expert_pb2.py"),
    ],
)
def test_the_check_notices_a_stale_stub(tmp_path: pathlib.Path, proto: str, message: str, stale: str) -> None:
    # A copy of the package and the protos with one field added to a message: --check must fail.
    root = tmp_path / "repo"
    (root / "clients").mkdir(parents=True)
    subprocess.run(["cp", "-r", str(PACKAGE), str(root / "clients" / "python")], check=True)
    subprocess.run(["cp", "-r", str(PACKAGE.parent.parent / "proto"), str(root / "proto")], check=True)
    path = root / "proto" / proto
    text = path.read_text()
    assert message in text
    path.write_text(text.replace(message, message + "\n  uint64 extra = 99;"))
    r = subprocess.run(
        [str(root / "clients/python/generate.sh"), "--check"],
        env={"PYTHON": sys.executable, "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1, f"{r.stdout}\n{r.stderr}"
    assert "stale" in r.stderr and stale in r.stderr


def test_the_installed_package_is_this_checkouts() -> None:
    assert pathlib.Path(stagger_client.__file__).resolve().is_relative_to(PACKAGE / "src")
    assert (PACKAGE / "src/stagger_client/py.typed").is_file()


@pytest.mark.parametrize(
    ("code", "category", "cls"),
    [
        (grpc.StatusCode.RESOURCE_EXHAUSTED, "budget_exhausted", stagger_client.BudgetExhausted),
        (grpc.StatusCode.RESOURCE_EXHAUSTED, None, stagger_client.BudgetExhausted),
        (grpc.StatusCode.RESOURCE_EXHAUSTED, "rate_limited", stagger_client.RateLimited),
        (grpc.StatusCode.FAILED_PRECONDITION, "run_closed", stagger_client.RunClosed),
        (grpc.StatusCode.FAILED_PRECONDITION, "idempotency_mismatch", stagger_client.IdempotencyMismatch),
        (grpc.StatusCode.FAILED_PRECONDITION, "rate_limited", stagger_client.FailedPrecondition),
        (grpc.StatusCode.ABORTED, "in_flight", stagger_client.InFlight),
        (grpc.StatusCode.INVALID_ARGUMENT, "invalid_argument", stagger_client.InvalidArgument),
        (grpc.StatusCode.UNAVAILABLE, None, stagger_client.Unavailable),
        (grpc.StatusCode.DEADLINE_EXCEEDED, None, stagger_client.DeadlineExceeded),
        (grpc.StatusCode.DATA_LOSS, None, stagger_client.StaggerError),
    ],
)
def test_statuses_map_to_their_exceptions(
    code: grpc.StatusCode, category: str | None, cls: type[stagger_client.StaggerError]
) -> None:
    e = error_for(code, "message", category)
    assert type(e) is cls and isinstance(e, stagger_client.StaggerError)
    assert e.code == code and e.details == "message" and e.category == category


def test_retry_policy_waits() -> None:
    p = stagger_client.RetryPolicy()
    assert p.wait(error_for(grpc.StatusCode.UNAVAILABLE, ""), 0.1) == 0.1
    assert p.wait(error_for(grpc.StatusCode.ABORTED, "", "in_flight"), 0.1) == 0.1
    assert p.wait(error_for(grpc.StatusCode.RESOURCE_EXHAUSTED, "", "budget_exhausted"), 0.1) is None
    limited = error_for(grpc.StatusCode.RESOURCE_EXHAUSTED, "", "rate_limited", retry_after_ms=250)
    assert p.wait(limited, 0.1) == 0.25
    assert p.wait(error_for(grpc.StatusCode.INVALID_ARGUMENT, ""), 0.1) is None


def test_the_package_its_tests_and_the_example_type_check_strictly() -> None:
    # The configuration is pyproject.toml's [tool.mypy] (strict; the generated modules excluded).
    r = subprocess.run(
        [sys.executable, "-m", "mypy", "--cache-dir", "/dev/null"],
        cwd=PACKAGE,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, f"{r.stdout}\n{r.stderr}"
    assert "Success: no issues found" in r.stdout


def test_the_wheel_holds_the_typed_package_and_the_stubs(tmp_path: pathlib.Path) -> None:
    # What `pip install clients/python` installs (built offline with the environment's setuptools,
    # from a copy, so the build leaves nothing in the checkout).
    source = tmp_path / "source"
    shutil.copytree(PACKAGE, source, ignore=shutil.ignore_patterns("build", "*.egg-info", ".*cache"))
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
         "--disable-pip-version-check", "-w", str(tmp_path), str(source)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, f"{r.stdout}\n{r.stderr}"
    (wheel,) = tmp_path.glob("stagger_client-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for f in ["__init__.py", "client.py", "errors.py", "models.py", "sb2.py", "worker.py", "py.typed",
              "_proto/__init__.py", "_proto/annotation_pb2.py", "_proto/annotation_pb2.pyi",
              "_proto/annotation_pb2_grpc.py", "_proto/expert_pb2.py", "_proto/expert_pb2.pyi",
              "_proto/expert_pb2_grpc.py"]:
        assert f"stagger_client/{f}" in names, sorted(names)
    metadata = zipfile.ZipFile(wheel).read(
        next(n for n in names if n.endswith(".dist-info/METADATA"))
    ).decode()
    assert "Requires-Dist: grpcio>=1.85.1" in metadata and "Requires-Dist: numpy" in metadata
