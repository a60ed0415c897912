"""The client against a real server: runs, demonstrations, numpy annotations, usage, retries after
a really lost response, and the typed errors."""

from __future__ import annotations

import socket
from typing import Any, Callable

import grpc
import numpy as np
import pytest

import stagger_client
from stagger_client import NO_RETRIES, RetryPolicy

from lossy_proxy import LossyProxy

Account = Callable[..., str]


def test_catalog_describes_the_cartpole_expert(url: str, account: Account) -> None:
    with stagger_client.connect(url, account()) as client:
        catalog = client.catalog()
    cartpole = catalog.expert("cartpole")
    assert cartpole.environment == "cartpole"
    assert cartpole.observation_space.kind == "box" and cartpole.observation_space.dim == 4
    assert cartpole.action_space == stagger_client.Space("discrete", n=2)
    assert cartpole.default_prices == stagger_client.Prices(offline=1, interactive=1)
    assert cartpole.reference_return == pytest.approx(500.0)
    env = next(e for e in catalog.environments if e.name == "cartpole")
    assert env.horizon == 500
    with pytest.raises(KeyError):
        catalog.expert("no-such-expert")


def test_demonstrate_and_annotate_numpy_states_give_the_experts_actions_and_usage_is_the_charges(
    url: str, account: Account, expected: dict[str, Any]
) -> None:
    with stagger_client.connect(url, account(interactive_price=2)) as client:
        run = client.open_run("cartpole", label="python client test")
        assert run.info.prices == stagger_client.Prices(offline=1, interactive=2)
        assert not run.info.closed and run.info.expert == "cartpole"

        demo = run.demonstrate(2, seed=7)
        assert len(demo.trajectories) == 2 and not demo.replayed
        for traj in demo.trajectories:
            n = traj.episode_length
            assert traj.states.shape == (n, 4) and traj.states.dtype == np.float32
            assert traj.actions.shape == (n,) and traj.actions.dtype == np.int64
            assert list(traj.t) == list(range(n))
            assert traj.charged == n  # offline price 1
            assert traj.rewards.sum() == pytest.approx(traj.episode_return)
        assert demo.charged == demo.states().shape[0] == demo.actions().shape[0]

        # The demonstrated states, labelled interactively: the same deterministic expert.
        states = demo.states()[::50]
        labels = run.annotate(states)
        assert labels.actions.dtype == np.int64
        np.testing.assert_array_equal(labels.actions, demo.actions()[::50])
        assert labels.charged == 2 * len(states) and not labels.replayed

        # States the Rust side labelled with its own copy of the expert.
        rust = expected["cartpole"]
        labels2 = run.annotate(np.array(rust["states"], dtype=np.float64))
        np.testing.assert_array_equal(labels2.actions, np.array(rust["actions"]))
        assert set(labels2.actions.tolist()) == {0, 1}  # both actions occur: a real comparison

        # One state alone is a batch of one.
        one = run.annotate(np.array(rust["states"][0]))
        assert one.actions.tolist() == rust["actions"][:1] and one.charged == 2

        usage = run.usage()
        interactive = len(states) + len(rust["states"]) + 1
        assert usage.offline_count == demo.charged and usage.offline_cost == demo.charged
        assert usage.interactive_count == interactive
        assert usage.interactive_cost == labels.charged + labels2.charged + one.charged
        assert usage.spent == demo.charged + 2 * interactive
        account_usage = client.usage()
        assert account_usage.spent == usage.spent
        assert account_usage.remaining == account_usage.budget - usage.spent == 100_000 - usage.spent

        closed = run.close()
        assert closed.closed and closed.usage == usage
        with pytest.raises(stagger_client.RunClosed) as e:
            run.annotate(states)
        assert e.value.code == grpc.StatusCode.FAILED_PRECONDITION
        assert client.usage().spent == usage.spent


def test_a_subsampled_demonstration_delivers_every_kth_step_of_the_full_one(
    url: str, account: Account
) -> None:
    with stagger_client.connect(url, account()) as client:
        run = client.open_run("cartpole")
        full = run.demonstrate(2, seed=4)
        sub = run.demonstrate(2, seed=4, mode="subsampled", every=20)
        for f, s in zip(full.trajectories, sub.trajectories):
            phase = int(s.t[0])
            assert 0 <= phase < 20 and s.episode_length == f.episode_length
            keep = (f.t % 20) == phase
            np.testing.assert_array_equal(s.t, f.t[keep])
            np.testing.assert_array_equal(s.states, f.states[keep])
            assert s.charged == int(keep.sum())
        assert run.usage().spent == full.charged + sub.charged
        with pytest.raises(ValueError):
            run.demonstrate(1, mode="subsampled")
        with pytest.raises(ValueError):
            run.demonstrate(1, mode="subsampled", every=0)
        with pytest.raises(ValueError):
            run.demonstrate(1, every=5)
        assert run.usage().spent == full.charged + sub.charged


def test_continuous_actions_come_back_as_float_arrays(
    url: str, account: Account, expected: dict[str, Any]
) -> None:
    rust = expected["pendulum"]
    with stagger_client.connect(url, account()) as client, client.open_run("pendulum") as run:
        labels = run.annotate(rust["states"])
        assert labels.actions.dtype == np.float32
        assert labels.actions.shape == (len(rust["states"]), 1)
        np.testing.assert_array_equal(labels.actions, np.array(rust["actions"], dtype=np.float32))
        assert run.usage().interactive_count == len(rust["states"])
    assert run.info.closed  # the context closed it


def test_the_same_key_replays_free_and_another_payload_is_refused(
    url: str, account: Account, expected: dict[str, Any]
) -> None:
    states = np.array(expected["cartpole"]["states"][:5])
    with stagger_client.connect(url, account()) as client, client.open_run("cartpole") as run:
        first = run.annotate(states, idempotency_key="batch-1")
        again = run.annotate(states, idempotency_key="batch-1")
        assert again.replayed and not first.replayed
        assert again.charged == first.charged == 5
        np.testing.assert_array_equal(again.actions, first.actions)
        with pytest.raises(stagger_client.IdempotencyMismatch) as e:
            run.annotate(states[:4], idempotency_key="batch-1")
        assert e.value.code == grpc.StatusCode.FAILED_PRECONDITION
        assert e.value.category == "idempotency_mismatch"
        assert run.usage().spent == 5


@pytest.mark.parametrize("call", ["annotate", "demonstrate"])
def test_a_retry_after_a_lost_response_is_charged_once(
    target: str, url: str, account: Account, expected: dict[str, Any], call: str
) -> None:
    key = account()
    host, port = target.rsplit(":", 1)
    proxy = LossyProxy((host, int(port)))
    direct = stagger_client.connect(url, key)
    lossy = stagger_client.connect(proxy.address, key)
    try:
        run = lossy.open_run("cartpole")
        states = np.array(expected["cartpole"]["states"][:8])
        proxy.lose_next(1)
        if call == "annotate":
            result: Any = run.annotate(states)
            np.testing.assert_array_equal(result.actions, expected["cartpole"]["actions"][:8])
            price = len(states)
        else:
            result = run.demonstrate(1, seed=3, mode="one_state_per_episode")
            assert len(result.trajectories) == 1 and len(result.trajectories[0].states) == 1
            price = 1
        # The first answer was lost after the server charged; the retry with the same key got
        # the stored answer back.
        assert proxy.lost == 1 and proxy.connections >= 2
        assert lossy.retries == 1
        assert result.replayed, "the retry did not replay: a new key, or the lost attempt had not committed"
        assert result.charged == price
        usage = direct.usage()
        assert usage.spent == price
        assert (usage.interactive_count, usage.offline_count) == (
            (price, 0) if call == "annotate" else (0, price)
        )
    finally:
        direct.close()
        lossy.close()
        proxy.close()


def test_without_retries_a_lost_response_is_unavailable_and_the_same_key_then_replays(
    target: str, url: str, account: Account, expected: dict[str, Any]
) -> None:
    key = account()
    host, port = target.rsplit(":", 1)
    proxy = LossyProxy((host, int(port)))
    states = np.array(expected["cartpole"]["states"][:3])
    try:
        with stagger_client.connect(proxy.address, key, retry=NO_RETRIES) as client:
            run = client.open_run("cartpole")
            run_id = run.run_id
            proxy.lose_next(1)
            with pytest.raises(stagger_client.Unavailable) as e:
                run.annotate(states, idempotency_key="k-1")
            assert e.value.code == grpc.StatusCode.UNAVAILABLE and client.retries == 0
        # The proxy cut that connection; a call on the same channel without retries may still be
        # sent into the dead socket before the channel notices (CI saw "Broken pipe"), so the
        # checks below use new channels, as a caller that starts again would.
        with stagger_client.connect(url, key) as direct:
            assert direct.usage().spent == 3  # charged, though the labels never arrived
        with stagger_client.connect(proxy.address, key, retry=NO_RETRIES) as again:
            labels = again.run(run_id).annotate(states, idempotency_key="k-1")
            assert labels.replayed and labels.charged == 3
        with stagger_client.connect(url, key) as direct:
            assert direct.usage().spent == 3
    finally:
        proxy.close()


def test_a_request_over_the_budget_raises_budget_exhausted_and_charges_nothing(
    url: str, account: Account, expected: dict[str, Any]
) -> None:
    states = np.array(expected["cartpole"]["states"][:4])
    with stagger_client.connect(url, account(budget=6)) as client, client.open_run("cartpole") as run:
        assert run.annotate(states).charged == 4
        with pytest.raises(stagger_client.BudgetExhausted) as e:
            run.annotate(states)  # 4 more would make 8 > 6: refused whole
        assert isinstance(e.value, stagger_client.StaggerError)
        assert e.value.code == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert e.value.category == "budget_exhausted"
        assert "RESOURCE_EXHAUSTED" in str(e.value)
        with pytest.raises(stagger_client.BudgetExhausted):
            run.demonstrate(1, seed=0)  # a full episode is far over the 2 credits left
        usage = client.usage()
        assert (usage.spent, usage.remaining, usage.offline_count) == (4, 2, 0)
        assert run.annotate(states[:2]).charged == 2  # what is left can still be spent


def test_a_run_cap_is_a_budget_too(url: str, account: Account, expected: dict[str, Any]) -> None:
    states = np.array(expected["cartpole"]["states"][:3])
    with stagger_client.connect(url, account()) as client:
        run = client.open_run("cartpole", budget_cap=5)
        assert run.info.budget_cap == 5
        run.annotate(states)
        with pytest.raises(stagger_client.BudgetExhausted):
            run.annotate(states)
        assert run.usage().spent == 3 and client.usage().spent == 3


def test_bad_states_are_invalid_argument_and_charge_nothing(
    url: str, account: Account
) -> None:
    with stagger_client.connect(url, account()) as client, client.open_run("cartpole") as run:
        with pytest.raises(stagger_client.InvalidArgument) as e:
            run.annotate(np.zeros((2, 3)))  # cartpole states have 4 values
        assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT
        assert e.value.category == "invalid_argument"
        assert "expected 4 values, got 3" in e.value.details, e.value.details
        with pytest.raises(stagger_client.InvalidArgument):
            run.annotate(np.array([[0.0, np.nan, 0.0, 0.0]]))
        with pytest.raises(ValueError):
            run.annotate(np.zeros((2, 2, 4)))  # refused before sending
        assert run.usage().spent == 0 and client.usage().spent == 0
        with pytest.raises(stagger_client.NotFound) as nf:
            client.open_run("no-such-expert")
        assert nf.value.code == grpc.StatusCode.NOT_FOUND


def test_a_wrong_key_is_unauthenticated_at_connect(url: str) -> None:
    with pytest.raises(stagger_client.Unauthenticated) as e:
        stagger_client.connect(url, "stg_not-a-key")
    assert e.value.code == grpc.StatusCode.UNAUTHENTICATED


def test_another_accounts_run_is_permission_denied(url: str, account: Account) -> None:
    with stagger_client.connect(url, account()) as alice, stagger_client.connect(url, account()) as bob:
        run = alice.open_run("cartpole")
        with pytest.raises(stagger_client.PermissionDenied) as e:
            bob.run(run.run_id)
        assert e.value.code == grpc.StatusCode.PERMISSION_DENIED
        assert alice.run(run.run_id).info.run_id == run.run_id


def test_an_unreachable_server_is_unavailable_after_the_retries() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens there once closed
    retry = RetryPolicy(max_retries=2, initial_backoff=0.01)
    with pytest.raises(stagger_client.Unavailable) as e:
        stagger_client.connect(f"http://127.0.0.1:{port}", "stg_x", retry=retry, timeout=5)
    assert e.value.code == grpc.StatusCode.UNAVAILABLE


def test_gzip_compression_both_ways(url: str, account: Account, expected: dict[str, Any]) -> None:
    rust = expected["cartpole"]
    with stagger_client.connect(url, account(), compression="gzip") as client:
        with client.open_run("cartpole") as run:
            labels = run.annotate(rust["states"])
            np.testing.assert_array_equal(labels.actions, rust["actions"])
            demo = run.demonstrate(1, seed=1)
            assert demo.charged == len(demo.states()) > 0
    with pytest.raises(ValueError, match="gzip"):
        stagger_client.connect(url, "stg_x", compression="zstd")


def test_tls_with_the_servers_certificate(
    account: Account, expected: dict[str, Any]
) -> None:
    from conftest import env

    tls_url, ca = env("STAGGER_TEST_TLS_URL"), env("STAGGER_TEST_TLS_CA")
    assert tls_url.startswith("https://")
    # The TLS server is another server with its own ledger: make its account through its admin.
    key = env("STAGGER_TEST_TLS_API_KEY")
    with stagger_client.connect(tls_url, key, ca_cert=ca) as client, client.open_run("cartpole") as run:
        labels = run.annotate(expected["cartpole"]["states"][:6])
        np.testing.assert_array_equal(labels.actions, expected["cartpole"]["actions"][:6])
        assert run.usage().spent == 6
    # Without the certificate (the system's roots do not know it) the handshake fails.
    with pytest.raises(stagger_client.Unavailable):
        stagger_client.connect(tls_url, key, retry=NO_RETRIES, timeout=5)
    # Plain text to a TLS-only server fails too.
    with pytest.raises(stagger_client.StaggerError):
        stagger_client.connect(tls_url.replace("https://", "http://"), key, retry=NO_RETRIES, timeout=5)
    with pytest.raises(ValueError):
        stagger_client.Client(tls_url, key, tls=False)
