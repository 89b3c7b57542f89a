"""``truth/tick`` in windows: the metrics of every plant tick survive one message per window plus one per event."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Any

import numpy as np

from qmhil.recording.topics import RunTopics
from qmhil.runner.metrics import MetricsAccumulator

DT_NS = 1_000_000


def _ticks(seed: int, n_steps: int = 3000, n: int = 3) -> list[Any]:
    """Plant states as RunTopics.plant reads them: grasps that release and re-engage, an environment contact that
    comes and goes, margins that wander (NaN once), counters that step, at random plant ticks."""
    rng = np.random.default_rng(seed)
    engaged = [True] * n
    env, slips, losses = False, 0, 0
    ground = [[False, 0, 0, 0.0] for _ in range(n)]  # on ground, crashes, touchdowns, impact speed
    changes, saturated = 0, 0
    out = []
    for k in range(n_steps):
        for i in range(n):
            if rng.random() < 0.004:
                engaged[i] = not engaged[i]
                losses += not engaged[i]
            if rng.random() < 0.002:  # a touchdown (a crash when fast) or a lift-off
                g = ground[i]
                g[0] = not g[0]
                changes += 1
                if g[0]:
                    g[3] = float(rng.uniform(0.1, 4.0))
                    g[1 if g[3] > 1.0 else 2] += 1
        if rng.random() < 0.003:
            env = not env
        slips += rng.random() < 0.002
        saturated += int(rng.random() < 0.3)  # moves often, emits nothing by itself
        margins = rng.uniform(0.05, 3.0, n)
        if k == 1234:
            margins[0] = math.nan  # a non-finite margin is never the smallest
        contacts = [SimpleNamespace(engaged=e, margin_N=float(m)) for e, m in zip(engaged, margins, strict=True)]
        vehicles = [SimpleNamespace(on_ground=g[0], crashes=g[1], touchdowns=g[2], impact_speed_m_s=g[3])
                    for g in ground]
        out.append(SimpleNamespace(t_ns=(k + 1) * DT_NS, contacts=contacts, env_in_contact=env, slip_events=slips,
                                   contact_losses=losses, vehicles=vehicles, ground_changes=changes,
                                   inputs_saturated=saturated, inputs_nonfinite=0))
    return out


def _replay(states: list[Any], window: int) -> tuple[MetricsAccumulator, list[tuple[int, dict[str, Any]]]]:
    metrics = MetricsAccumulator(3)
    sent: list[tuple[int, dict[str, Any]]] = []

    def on_message(topic: str, t_ns: int, p: dict[str, Any]) -> None:
        if topic == "truth/tick":
            sent.append((t_ns, p))
        metrics.on_message(topic, t_ns, p)

    topics = RunTopics(None, None, SimpleNamespace(on_message=on_message), tick_window=window)
    for k, ps in enumerate(states):
        topics.plant(k, ps)
    topics.flush_ticks()
    return metrics, sent


def test_windows_keep_every_ticks_margin_contact_event_and_counter() -> None:
    for seed in range(4):
        states = _ticks(seed)
        every, sent_every = _replay(states, 1)
        win, sent_win = _replay(states, 5)
        assert len(sent_every) == len(states)
        assert len(sent_win) < 0.4 * len(states)  # about one in five, plus the events
        assert math.isfinite(every.min_margin) and win.min_margin == every.min_margin
        assert win.new_contact_t == every.new_contact_t and every.new_contact_t  # the same instants, exactly
        assert (win.slip_events, win.contact_losses) == (every.slip_events, every.contact_losses) != (0, 0)
        assert win.last_tick_ns == every.last_tick_ns == states[-1].t_ns  # the run's duration
        # vehicle touchdowns and crashes: the same events at the same instants with their impact speeds
        s_every, s_win = every.summary(), win.summary()
        assert s_win["crashes"] == s_every["crashes"] and s_win["touchdowns"] == s_every["touchdowns"]
        assert s_every["crashes"] and s_every["touchdowns"]
        assert s_win["inputs_saturated"] == s_every["inputs_saturated"] == states[-1].inputs_saturated
        # each message carries its own tick's flags and counters; events land on the tick they happened at
        by_t = {ps.t_ns: ps for ps in states}
        for t_ns, p in sent_win:
            ps = by_t[t_ns]
            assert p["engaged"] == [c.engaged for c in ps.contacts] and p["env_contact"] == ps.env_in_contact
            assert (p["slip_events"], p["contact_losses"]) == (ps.slip_events, ps.contact_losses)
        emitted = {t for t, _ in sent_win}
        for prev, ps in zip(states, states[1:], strict=False):
            changed = ([c.engaged for c in ps.contacts] != [c.engaged for c in prev.contacts]
                       or ps.env_in_contact != prev.env_in_contact or ps.slip_events != prev.slip_events
                       or ps.contact_losses != prev.contact_losses or ps.ground_changes != prev.ground_changes)
            assert not changed or ps.t_ns in emitted
        # the margins: each message's is the smallest engaged one since the message before
        start = 0
        times = [ps.t_ns for ps in states]
        for t_ns, p in sent_win:
            end = times.index(t_ns) + 1
            ms = [c.margin_N for ps in states[start:end] for c in ps.contacts if c.engaged and c.margin_N == c.margin_N]
            assert p["margin_min_N"] == (min(ms) if ms else None)
            start = end
