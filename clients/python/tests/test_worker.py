"""The expert worker (``stagger_client.worker``) and the numpy experts it serves
(``stagger_client.sb2``), over real gRPC on loopback. These need no annotation server: each test
starts its own worker, in this process or as the command, and calls it with the generated
``expert.v1`` stub."""

from __future__ import annotations

import contextlib
import json
import pathlib
import re
import select
import signal
import subprocess
import sys
from decimal import Decimal, getcontext
from fractions import Fraction
from typing import Any, Callable, Iterator

import grpc
import numpy as np
import numpy.typing as npt
import pytest

from stagger_client import Space
from stagger_client import annotation_pb2 as pb
from stagger_client import expert_pb2, expert_pb2_grpc
from stagger_client.sb2 import Sb2Error, Sb2Expert, _fma, fast_tanh, parse_f32
from stagger_client.worker import Worker, serve

import bad_worker

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[2]
EXPERTS = ROOT / "core" / "experts"
VECTORS: dict[str, Any] = json.loads((EXPERTS / "test_vectors.json").read_text())["experts"]
LISTENING = re.compile(r"listening on (127\.0\.0\.1:(\d+))")

Stub = Any  # expert_pb2_grpc.ExpertWorkerStub (the generated gRPC module is untyped)


def vectors(name: str) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32], list[Any]]:
    """The test vectors of one expert: inputs x, outputs y, actions."""
    records = VECTORS[name]["records"]
    x = np.array([r["x"] for r in records], dtype=np.float32)
    y = np.array([r["y"] for r in records], dtype=np.float32)
    return x, y, [r["action"] for r in records]


def states(x: npt.NDArray[np.float32]) -> list[pb.State]:
    return [pb.State(values=row.tolist()) for row in x]


@contextlib.contextmanager
def connect(address: str) -> Iterator[Stub]:
    """A stub on a plain-text channel to ``address``, closed on exit."""
    channel = grpc.insecure_channel(address)
    try:
        yield expert_pb2_grpc.ExpertWorkerStub(channel)
    finally:
        channel.close()


@pytest.fixture
def call() -> Iterator[Callable[[Worker], Stub]]:
    """``call(worker)``: a stub on a channel to the worker, closed after the test."""
    with contextlib.ExitStack() as stack:
        yield lambda worker: stack.enter_context(connect(worker.address))


# --- The numpy experts -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(VECTORS))
def test_the_numpy_experts_reproduce_the_test_vectors(name: str) -> None:
    expert = Sb2Expert.load(EXPERTS / VECTORS[name]["file"])
    x, y, actions = vectors(name)
    np.testing.assert_allclose(expert.forward(x), y, rtol=0, atol=1e-5)
    got = expert(x)
    if expert.head == "categorical":
        assert got.dtype == np.int64 and got.tolist() == actions
    else:
        assert got.dtype == np.float32 and got.shape == (len(x), expert.act_dim)
        np.testing.assert_allclose(np.asarray(got, np.float32), np.array(actions, np.float32), rtol=0, atol=1e-5)
    # One state at a time gives the same bits as the batch (each output is summed alone).
    assert all((expert.forward(row) == expert.forward(x)[i]).all() for i, row in enumerate(x))


def test_the_time_feature_is_part_of_the_input_not_appended() -> None:
    expert = Sb2Expert.load(EXPERTS / "HalfCheetahBulletEnv-v0.safetensors")
    assert expert.time_feature_max_steps == 1000 and expert.obs_dim == 27
    x, _, _ = vectors("HalfCheetahBulletEnv-v0")
    assert (x[:, -1] <= 1).all() and x[0, -1] == 1.0  # the feature 1 - t/1000 ends each input
    with pytest.raises(ValueError, match=r"shape \(n, 27\)"):
        expert.act(x[:, :-1])


def test_the_fused_multiply_add_rounds_once() -> None:
    # 1 + 3 * 2^-24 - 2^-70 is just below a float32 midpoint: rounding through float64 lands on the
    # midpoint and then goes up to the even neighbour; a single rounding goes down.
    a, b = np.float32(1 + 2**-23), np.float32(2**-24 - 2**-47)
    assert (np.float64(a) * np.float64(b) + np.float64(a)).astype(np.float32) == np.float32(1 + 2**-22)
    assert _fma(np.array([a]), np.array([b]), np.array([a]))[0] == np.float32(1 + 2**-23)
    rng = np.random.default_rng(3)
    x, w = rng.standard_normal((2, 300)).astype(np.float32)
    c = (rng.standard_normal(300) * np.exp2(rng.integers(-30, 30, 300))).astype(np.float32)
    for xi, wi, ci, got in zip(x, w, c, _fma(x, w, c)):
        assert got == nearest_f32(Fraction(float(xi)) * Fraction(float(wi)) + Fraction(float(ci)))


def nearest_f32(exact: Fraction) -> np.float32:
    """The float32 nearest to an exact value, ties to even."""
    guess = np.float32(float(exact))
    candidates = [guess, np.nextafter(guess, np.float32(np.inf)), np.nextafter(guess, np.float32(-np.inf))]
    return min(candidates, key=lambda f: (abs(Fraction(float(f)) - exact), int(f.view(np.uint32)) & 1))


def test_parse_f32_rounds_the_decimal_once() -> None:
    getcontext().prec = 60
    text = str(Decimal(1) + Decimal(2) ** -24 + Decimal(2) ** -60)  # just above a float32 midpoint
    assert np.float32(float(text)) == np.float32(1.0)  # twice rounded: to the midpoint, then even
    assert parse_f32(text) == np.float32(1 + 2**-23)
    assert parse_f32(" 1e-08 ") == np.float32(1e-08) and parse_f32("10.0") == 10
    with pytest.raises(ValueError):
        parse_f32("1_0")


def test_fast_tanh_is_close_to_tanh() -> None:
    x = np.concatenate([np.linspace(-20, 20, 40_001, dtype=np.float32), np.array([0, -0.0, 1e-7, 3e38], np.float32)])
    assert np.abs(fast_tanh(x).astype(np.float64) - np.tanh(x.astype(np.float64))).max() < 1e-6


def test_a_malformed_file_is_a_clear_error(tmp_path: pathlib.Path) -> None:
    with pytest.raises(Sb2Error, match="not a safetensors file"):
        Sb2Expert.from_bytes(b"not a file")
    data = (EXPERTS / "CartPole-v1.safetensors").read_bytes()
    with pytest.raises(Sb2Error, match="metadata key `format`"):
        Sb2Expert.from_bytes(data.replace(b"sb2-mlp-actor/v1", b"sb2-mlp-actor/v9"))
    with pytest.raises(Sb2Error, match="outside the file"):
        Sb2Expert.from_bytes(data[:-8])


# --- The worker over gRPC --------------------------------------------------------------------------


def metadata_spaces(expert: Sb2Expert) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """The observation bounds as the metadata states them, null meaning unbounded."""
    m = expert.metadata
    low = [-np.inf if v is None else v for v in json.loads(m["obs_low"])]
    high = [np.inf if v is None else v for v in json.loads(m["obs_high"])]
    return np.array(low, dtype=np.float32), np.array(high, dtype=np.float32)


@pytest.mark.parametrize("name", ["CartPole-v1", "Pendulum-v0"])
def test_describe_and_act_serve_the_expert(name: str, call: Callable[[Worker], Stub]) -> None:
    expert = Sb2Expert.load(EXPERTS / f"{name}.safetensors")
    with serve(expert, expert.observation_space, expert.action_space, description=expert.description) as worker:
        assert worker.address == f"127.0.0.1:{worker.port}" and worker.port > 0
        stub = call(worker)
        d = stub.Describe(expert_pb2.DescribeRequest(), timeout=10)
        assert d.description == expert.description and name in d.description
        low, high = metadata_spaces(expert)
        assert d.observation_space.WhichOneof("kind") == "box"
        np.testing.assert_array_equal(np.array(d.observation_space.box.low, np.float32), low)
        np.testing.assert_array_equal(np.array(d.observation_space.box.high, np.float32), high)
        m = expert.metadata
        if m["action_space"] == "discrete":
            assert d.action_space.WhichOneof("kind") == "discrete"
            assert d.action_space.discrete.n == int(m["num_actions"]) == 2
        else:
            assert d.action_space.WhichOneof("kind") == "box"
            assert list(d.action_space.box.low) == json.loads(m["action_low"]) == [-2.0]
            assert list(d.action_space.box.high) == json.loads(m["action_high"]) == [2.0]

        x, _, actions = vectors(name)
        r = stub.Act(expert_pb2.ActRequest(states=states(x)), timeout=10)
        assert len(r.actions) == len(x)
        if m["action_space"] == "discrete":
            assert [a.discrete for a in r.actions] == actions
            assert {a.WhichOneof("kind") for a in r.actions} == {"discrete"}
        else:
            got = np.array([list(a.continuous.values) for a in r.actions], dtype=np.float32)
            np.testing.assert_allclose(got, np.array(actions, dtype=np.float32), rtol=0, atol=1e-5)
        assert stub.Act(expert_pb2.ActRequest(), timeout=10).actions == []


def cartpole_worker(act: Callable[[npt.NDArray[np.float32]], Any], actions: Space = Space.discrete(2)) -> Worker:
    return serve(act, Space.box([-np.inf] * 4, [np.inf] * 4), actions)


def refusal(stub: Stub, n: int = 3) -> grpc.RpcError:
    with pytest.raises(grpc.RpcError) as e:
        stub.Act(expert_pb2.ActRequest(states=states(np.zeros((n, 4), np.float32))), timeout=10)
    return e.value


def test_a_policy_that_raises_is_answered_with_internal(call: Callable[[Worker], Stub]) -> None:
    def broken(x: npt.NDArray[np.float32]) -> Any:
        raise KeyError("no such thing")

    with cartpole_worker(broken) as worker:
        e = refusal(call(worker))
    assert e.code() == grpc.StatusCode.INTERNAL
    assert e.details() == "the expert failed on a batch of 3 states: KeyError: 'no such thing'"


@pytest.mark.parametrize(
    ("answer", "actions", "message"),
    [
        (lambda x: np.zeros(len(x) - 1, np.int64), None, "the expert returned 2 actions for 3 states"),
        (lambda x: 0, None, "the expert returned a single value for 3 states"),
        (lambda x: np.zeros((len(x), 1), np.int64), None, r"have shape \(3, 1\); 3 states of Discrete\(2\) need shape \(3,\)"),
        (lambda x: np.zeros(len(x)), None, r"float64 actions for Discrete\(2\): they must be integers"),
        (lambda x: np.full(len(x), 7), None, r"action 7 of state 0 is outside Discrete\(2\)"),
        (lambda x: np.zeros(len(x)), Space.box([-2], [2]), r"shape \(3,\); 3 states of Box\(1\) need shape \(3, 1\)"),
        (lambda x: np.full((len(x), 1), 2.5), Space.box([-2], [2]), r"action \[2.5\] of state 0 is outside"),
        (lambda x: np.full((len(x), 1), np.nan), Space.box([-2], [2]), "is not finite"),
        (lambda x: [[0.0]] * len(x), Space.discrete(2), r"have shape \(3, 1\)"),
    ],
    ids=["one-too-few", "scalar", "column", "floats", "out-of-range", "box-flat", "out-of-bounds", "nan",
         "continuous-for-discrete"],
)
def test_an_answer_that_does_not_fit_is_refused_with_internal(
    answer: Callable[[npt.NDArray[np.float32]], Any],
    actions: Space | None,
    message: str,
    call: Callable[[Worker], Stub],
) -> None:
    with cartpole_worker(answer, actions or Space.discrete(2)) as worker:
        e = refusal(call(worker))
    assert e.code() == grpc.StatusCode.INTERNAL
    assert re.search(message, e.details() or ""), e.details()


def test_a_state_of_the_wrong_length_is_an_invalid_argument(call: Callable[[Worker], Stub]) -> None:
    with cartpole_worker(lambda x: np.zeros(len(x), np.int64)) as worker:
        with pytest.raises(grpc.RpcError) as e:
            call(worker).Act(expert_pb2.ActRequest(states=[pb.State(values=[1.0, 2.0])]), timeout=10)
    assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "has 2 values" in (e.value.details() or "")


def test_serve_refuses_malformed_spaces() -> None:
    with pytest.raises(ValueError, match="low <= high"):
        serve(lambda x: x, Space("box", low=np.array([1], np.float32), high=np.array([0], np.float32)), Space.discrete(2))
    with pytest.raises(ValueError, match="n >= 1"):
        serve(lambda x: x, Space.box([0], [1]), Space("discrete", n=0))
    with pytest.raises(ValueError, match="host:port"):
        serve(lambda x: x, Space.box([0], [1]), Space.discrete(2), address="nowhere")


# --- The commands ----------------------------------------------------------------------------------


def start_command(args: list[str]) -> tuple[subprocess.Popen[str], str]:
    """Starts a worker command and reads its ``listening on`` line: (process, host:port)."""
    proc = subprocess.Popen(
        args,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], 30)
    if not ready:
        proc.kill()
        pytest.fail(f"no listening line within 30 s: {proc.communicate()}")
    line = proc.stdout.readline()
    m = LISTENING.fullmatch(line.rstrip("\n"))
    if not m:
        proc.kill()
        pytest.fail(f"not a listening line: {line!r} {proc.communicate()}")
    return proc, m.group(1)


def stop_command(proc: subprocess.Popen[str]) -> tuple[int, str, str]:
    proc.send_signal(signal.SIGTERM)
    try:
        out, err = proc.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    return proc.returncode, out, err


def test_the_command_serves_an_expert_file_and_exits_0_on_sigterm() -> None:
    proc, address = start_command(
        [sys.executable, "-m", "stagger_client.worker", "--expert", str(EXPERTS / "CartPole-v1.safetensors")]
    )
    try:
        with connect(address) as stub:
            d = stub.Describe(expert_pb2.DescribeRequest(), timeout=10)
            assert d.action_space.discrete.n == 2 and len(d.observation_space.box.low) == 4
            x, _, actions = vectors("CartPole-v1")
            r = stub.Act(expert_pb2.ActRequest(states=states(x)), timeout=10)
            assert [a.discrete for a in r.actions] == actions
    finally:
        code, out, err = stop_command(proc)
    assert code == 0, err
    assert out == "", out  # the listening line was the only one
    usage = subprocess.run(
        [sys.executable, "-m", "stagger_client.worker", "--help"], capture_output=True, text=True, timeout=30
    )
    assert usage.returncode == 0 and "--expert" in usage.stdout and "listening on HOST:PORT" in usage.stdout


def test_the_command_says_why_it_cannot_load_a_file(tmp_path: pathlib.Path) -> None:
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"\x02\x00\x00\x00\x00\x00\x00\x00{}")
    r = subprocess.run(
        [sys.executable, "-m", "stagger_client.worker", "--expert", str(bad)], capture_output=True, text=True, timeout=30
    )
    assert r.returncode == 2 and r.stdout == "" and "metadata key `format` is missing" in r.stderr


@pytest.mark.parametrize("fault", bad_worker.FAULTS)
def test_the_bad_worker_answers_as_its_fault_says(fault: str, call: Callable[[Worker], Stub]) -> None:
    with bad_worker.worker_for(fault, "127.0.0.1:0", delay_ms=300) as worker:
        stub = call(worker)
        d = stub.Describe(expert_pb2.DescribeRequest(), timeout=10)
        assert len(d.observation_space.box.low) == (5 if fault == "wrong-space" else 4)
        assert set(d.observation_space.box.high) == {np.inf} and d.action_space.discrete.n == 2
        request = expert_pb2.ActRequest(states=states(np.zeros((3, 4), np.float32)))
        if fault == "slow":
            with pytest.raises(grpc.RpcError) as e:
                stub.Act(request, timeout=0.1)
            assert e.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
        if fault == "raise":
            assert refusal(stub).code() == grpc.StatusCode.INTERNAL
            return
        actions = stub.Act(request, timeout=10).actions
    kinds = [a.WhichOneof("kind") for a in actions]
    values = [a.discrete if k == "discrete" else list(a.continuous.values) for a, k in zip(actions, kinds)]
    assert values == {
        "slow": [0, 0, 0],
        "wrong-count": [0, 0],
        "wrong-kind": [[0.0]] * 3,
        "out-of-range": [7, 7, 7],
        "wrong-space": [0, 0, 0],
    }[fault]


def test_the_bad_worker_command_prints_the_listening_line_and_exits_0_on_sigterm() -> None:
    proc, address = start_command(
        [sys.executable, str(HERE / "bad_worker.py"), "--fault", "out-of-range", "--port", "0",
         "--observation-bounds", "cartpole"]
    )
    try:
        with connect(address) as stub:
            d = stub.Describe(expert_pb2.DescribeRequest(), timeout=10)
            cartpole = Sb2Expert.load(EXPERTS / "CartPole-v1.safetensors").observation_space
            assert cartpole.high is not None
            np.testing.assert_array_equal(np.array(d.observation_space.box.high, np.float32), cartpole.high)
            r = stub.Act(expert_pb2.ActRequest(states=states(np.zeros((2, 4), np.float32))), timeout=10)
            assert [a.discrete for a in r.actions] == [7, 7]
    finally:
        code, out, err = stop_command(proc)
    assert code == 0 and out == "", (out, err)
