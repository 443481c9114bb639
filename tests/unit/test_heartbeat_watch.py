"""The master's heartbeat consumer (`HeartbeatWatch`) against a brute-force model of CiA 301's consumer: a
monitored node times out at the first check after its last heartbeat plus its timeout, counted from the
arming (the first check after NMT start); a heartbeat brings it back. `due` must never hide a timeout, and
the kept deadline is the earliest one."""

from __future__ import annotations

import math

from hypothesis import example, given, settings
from hypothesis import strategies as st

from hilgate.fieldbus.heartbeat import HeartbeatWatch


class _Model:
    def __init__(self, timeout_s: list[float], monitored: list[bool]) -> None:
        self.timeout_s, self.monitored = timeout_s, monitored
        self.last = [-math.inf] * len(timeout_s)
        self.expired = [False] * len(timeout_s)
        self.armed = self.pending = False

    def seen(self, i: int, now: float) -> bool:
        self.last[i] = now
        resumed, self.expired[i] = self.expired[i], False
        return resumed

    def check(self, now: float) -> list[int]:
        if self.pending:
            self.pending, self.armed = False, True
            self.last = [max(t, now) for t in self.last]
        if not self.armed:
            return []
        out = [i for i, t in enumerate(self.last)
               if self.monitored[i] and not self.expired[i] and now - t > self.timeout_s[i]]
        for i in out:
            self.expired[i] = True
        return out

    def deadline(self) -> float:
        return min((t + self.timeout_s[i] for i, t in enumerate(self.last)
                    if self.monitored[i] and not self.expired[i]), default=math.inf)


_op = st.one_of(st.tuples(st.just("seen"), st.integers(0, 3), st.floats(0.0, 0.05)),
                st.tuples(st.just("check"), st.just(0), st.floats(0.0, 0.05)),
                st.tuples(st.just("arm"), st.just(0), st.just(0.0)))


@settings(max_examples=300, deadline=None)
@example(timeouts=[0.02] * 4, monitored=[False, False, False, True],  # now - last > timeout at now == last + timeout
         ops=[("seen", 0, 0.03125), ("arm", 0, 0.0), ("check", 0, 0.0), ("check", 0, 0.02)])
@given(timeouts=st.lists(st.sampled_from([0.02, 0.03, 0.06]), min_size=4, max_size=4),
       monitored=st.lists(st.booleans(), min_size=4, max_size=4), ops=st.lists(_op, max_size=60))
def test_heartbeat_watch_matches_the_consumer_model(timeouts: list[float], monitored: list[bool],
                                                    ops: list[tuple[str, int, float]]) -> None:
    watch = HeartbeatWatch(timeouts, monitored)
    model = _Model(timeouts, monitored)
    now = 0.0
    for kind, i, step in ops:
        now += step
        if kind == "seen":
            assert watch.seen(i, now) == model.seen(i, now)
        elif kind == "arm":
            watch.request_arm()
            model.pending = True
        else:
            would = model.check(now)
            if would:
                assert watch.due(now), "due() hid a timeout"
            got = watch.check(now) if watch.due(now) else []
            assert got == would
        if model.armed:  # the earliest deadline, kept exact (so `due` costs one comparison)
            assert watch.next_deadline == model.deadline()
        assert watch.expired.tolist() == model.expired
        assert [t for t in watch.last_s if t > -1e299] == [t for t in model.last if t != -math.inf]
