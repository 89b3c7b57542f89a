"""The plant's node lockstep (qmhil.procs.plant.NodeSync): a wait ends when every engaged node of the role has
answered the instant (an answer for a later instant counts), a node that stays silent is reported and dropped
from later waits until it answers again, and answers of another role or an older instant do not end it."""

import threading
import time
from types import SimpleNamespace

import pytest

from qmhil.cli import main
from qmhil.config import load_scenario
from qmhil.procs.plant import NodeSync
from qmhil.sitl.orchestrator import child_commands


def _answer(sync: NodeSync, role: str, i: int, t_ns: int) -> None:
    sync.answer(role, i)(SimpleNamespace(t_ns=t_ns))


def _later(delay_s: float, fn, *args) -> threading.Thread:
    th = threading.Thread(target=lambda: (time.sleep(delay_s), fn(*args)))
    th.start()
    return th


def test_a_wait_ends_when_the_last_engaged_node_answers():
    sync, stop = NodeSync(timeout_s=5.0), threading.Event()
    for i in range(3):
        _answer(sync, "agent", i, 0)  # engaged
    ths = [_later(0.05, _answer, sync, "agent", 0, 10), _later(0.1, _answer, sync, "supervisor", 0, 10),
           _later(0.1, _answer, sync, "agent", 1, 5),  # an older instant: still late
           _later(0.15, _answer, sync, "agent", 1, 20), _later(0.2, _answer, sync, "agent", 2, 10)]
    assert sync.wait("agent", 10, stop) == []
    assert not sync.timeouts
    for th in ths:
        th.join()
    assert sync.wait("agent", 10, stop) == []  # already answered: at once


def test_a_silent_node_is_reported_and_then_not_awaited():
    sync, stop = NodeSync(timeout_s=0.2), threading.Event()
    _answer(sync, "agent", 0, 0)
    _answer(sync, "agent", 1, 0)
    th = _later(0.02, _answer, sync, "agent", 0, 10)
    republished: list[list[int]] = []
    assert sync.wait("agent", 10, stop, republished.append) == ["agent-1"]
    th.join()
    assert sync.timeouts == {"agent-1": 1} and republished and all(r == [1] for r in republished)
    assert sync.wait("agent", 20, stop) == ["agent-0"]  # agent 1 is no longer awaited; agent 0 now is late
    _answer(sync, "agent", 1, 30)  # back: awaited again
    _answer(sync, "agent", 0, 30)
    assert sync.wait("agent", 30, stop) == []


def test_stop_ends_a_wait():
    sync, stop = NodeSync(timeout_s=30.0), threading.Event()
    _answer(sync, "agent", 0, 0)
    th = _later(0.05, stop.set)
    assert sync.wait("agent", 10, stop) == []
    th.join()


def test_with_a_lag_a_wait_asks_for_the_answer_a_lag_before():
    """``--node-lag 1`` at 100 Hz: the wait at 30 ms ends on the answers to 20 ms; a node still at 10 ms is late."""
    sync, stop = NodeSync(timeout_s=0.3, lag_ns={"agent": 10}), threading.Event()
    _answer(sync, "agent", 0, 20)
    _answer(sync, "agent", 1, 20)
    assert sync.wait("agent", 30, stop) == []  # neither has answered 30 yet
    assert sync.wait("supervisor", 30, stop) == []  # no lag for a role without one (and none engaged)
    _answer(sync, "agent", 0, 30)
    th = _later(0.05, _answer, sync, "agent", 1, 30)
    assert sync.wait("agent", 40, stop) == []  # agent 1 answers 30 while the plant waits
    th.join()
    assert sorted(sync.wait("agent", 50, stop)) == ["agent-0", "agent-1"]  # both at 30: 40 is needed
    assert sync.timeouts == {"agent-0": 1, "agent-1": 1}


def test_the_sitl_plant_gets_the_lag_and_a_negative_one_is_refused(tmp_path, capsys):
    sc = load_scenario("configs/transport.toml")
    plant = next(c for c in child_commands(sc, sc.source, [], tmp_path, 1.0, node_lag=2) if c.role == "plant")
    assert "--node-lag=2" in plant.argv and "--no-node-lockstep" not in plant.argv
    plant0 = next(c for c in child_commands(sc, sc.source, [], tmp_path, 1.0) if c.role == "plant")
    assert not any(a.startswith("--node-lag") for a in plant0.argv)
    with pytest.raises(SystemExit) as e:
        main(["plant", "configs/transport.toml", "--node-lag", "-1"])
    assert e.value.code == 2 and "--node-lag: expected a non-negative integer, got '-1'" in capsys.readouterr().err
