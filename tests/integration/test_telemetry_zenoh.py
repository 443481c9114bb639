"""Telemetry over real Zenoh: two sessions on tcp/127.0.0.1 (free ports, multicast scouting off).

The publisher is fed synthetic cycles through `on_cycle` with a minimal fake executive (`FakeExecutive`
holds exactly what `TelemetryPublisher` and its default fill read), and once through the real
`Executive` with a fake master, for phase, EMCY and fault events. Waits are bounded polls; nothing
asserts a wall-clock duration.
"""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hilgate.cycle import LockstepClock, run_cycles
from hilgate.executive import Executive, Fault, Phase, TaskStatus
from hilgate.fieldbus.cia402 import State402
from hilgate.fieldbus.emcy import EmcyEvent
from hilgate.fieldbus.waiter import LockstepWaiter
from hilgate.monitor import monitor, record
from hilgate.records import load_run
from hilgate.rig.load import load_rig
from hilgate.telemetry import PHASE_CODES, SampleLayout, executive_fields, keys_for, publisher_from_rig
from tests.integration.telemetry_support import (
    KEYS,
    N_AXES,
    RIG,
    Collector,
    FakeExecutive,
    FakeMaster,
    connected,
    decode_all,
    feed,
    free_port,
    make_publisher,
    wait_until,
)

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def peer(endpoint: str) -> Iterator[Collector]:
    c = Collector(endpoint)
    try:
        yield c
    finally:
        c.close()


# -- tests ----------------------------------------------------------------------------------------------
def test_every_sample_arrives_in_order_and_decodes(endpoint: str, peer: Collector) -> None:
    pub = make_publisher(endpoint, batch=64)
    try:
        peer.subscribe()
        assert connected(pub)
        ex = FakeExecutive()
        n = 3000
        feed(pub, ex, range(n))
        # the layout a late subscriber would ask for
        (desc,) = peer.query(KEYS.query_layout)
    finally:
        pub.close()
    assert wait_until(peer.last_batch_seen)
    layout = SampleLayout.from_descriptor(desc)
    assert desc["decimation"] == 1 and desc["batch"] == 64 and desc["config_digest"] == "abc123"
    rows, batches = decode_all(peer.samples, layout)
    assert len(rows) == n
    np.testing.assert_array_equal(rows["cycle"], np.arange(n))
    np.testing.assert_array_equal(np.concatenate([b.cycles for b in batches]), np.arange(n))
    # full batches, the partial one, then the end of the stream: an empty batch at the next cycle
    assert [b.count for b in batches[:-2]] == [64] * (len(batches) - 2) and batches[-2].count == n % 64
    assert batches[-1].count == 0 and batches[-1].header.last and batches[-1].first_cycle == n
    assert [b.header.seq for b in batches] == list(range(len(batches)))
    assert all(b.header.dropped == 0 for b in batches)
    k = np.arange(n)
    np.testing.assert_allclose(rows["time_s"], k * 5e-4)
    np.testing.assert_allclose(rows["theta"], 0.001 * k[:, None] + np.arange(N_AXES))
    np.testing.assert_allclose(rows["dtheta"][:, 4], -0.5 * k)
    np.testing.assert_allclose(rows["torque_cmd"][:, 0], np.sin(k * 0.01))
    np.testing.assert_allclose(rows["torque_actual"][:, 8], np.cos(k * 0.01))
    assert set(rows["statusword"].ravel()) == {0x0627}
    assert {PHASE_CODES[c] for c in rows["phase"]} == {"running"}
    np.testing.assert_array_equal(rows["compute_ns"], 1000 + k % 50)
    assert pub.counters()["samples_published"] == n and pub.samples_dropped == 0
    # status and stats came, versioned, with the final counters
    assert wait_until(lambda: any(s["telemetry"]["samples_published"] == n for s in peer.status))
    assert all(s["v"] == 1 and s["type"] == "status" for s in peer.status)
    assert all(s["v"] == 1 and s["type"] == "stats" for s in peer.stats)
    *during, last = peer.status
    assert during and all(s["phase"] == "running" for s in during)
    assert last["phase"] == "done" and last["delivery"]["complete"] is False  # a peer that does not acknowledge
    assert len(last["drives"]) == N_AXES
    assert last["drives"][0] == {"name": "motor 1-1", "node": 1, "state": "OPERATION_ENABLED",
                                 "error_code": 0}
    assert sum(s.get("window", {}).get("cycles", 0) for s in peer.stats) == n


def test_decimation_publishes_every_nth_cycle(endpoint: str, peer: Collector) -> None:
    pub = make_publisher(endpoint, decimation=7, batch=10)
    try:
        peer.subscribe()
        assert connected(pub)
        feed(pub, FakeExecutive(), range(1000))
    finally:
        pub.close()
    assert wait_until(peer.last_batch_seen)
    rows, batches = decode_all(peer.samples, pub.layout)
    np.testing.assert_array_equal(rows["cycle"], np.arange(0, 1000, 7))
    assert {b.header.stride for b in batches} == {7}
    np.testing.assert_array_equal(np.concatenate([b.cycles for b in batches]), np.arange(0, 1000, 7))


def test_fault_and_other_events_arrive_reliably(endpoint: str, peer: Collector) -> None:
    pub = make_publisher(endpoint)
    try:
        peer.subscribe()
        assert connected(pub)
        ex = FakeExecutive()
        feed(pub, ex, range(100))
        ex.events.append({"cycle": 100, "event": "emcy", "node": 4,
                          "detail": "node 4: EMCY 0x8611 Following error (error register 0x01, manufacturer 00)"})
        fault = Fault(100, 0.05, "emcy", "0x8611 following error", node=4, code=0x8611)
        ex.faults.append(fault)
        pub.on_fault(fault)
        ex.master.state[3] = State402.FAULT
        pub.event({"type": "operator", "text": "hello"})
        feed(pub, ex, range(100, 300))
        assert wait_until(lambda: len(peer.events) >= 3)
        (qs,) = peer.query(KEYS.query_status)
    finally:
        pub.close()
    # queue order: on_fault and event() at once, the executive's EMCY entry at the next on_cycle; close()
    # adds the end of the run (phase done) and the delivery report
    assert wait_until(lambda: len(peer.events) >= 5)
    assert [e["type"] for e in peer.events] == ["fault", "operator", "emcy", "phase", "delivery"]
    fe = next(e for e in peer.events if e["type"] == "fault")
    assert fe == {"v": 1, "type": "fault", "rig": RIG, "seq": fe["seq"], "cycle": 100, "time_s": 0.05,
                  "source": "emcy", "cause": "0x8611 following error", "node": 4, "code": 0x8611}
    assert [e["seq"] for e in peer.events] == list(range(5))
    assert peer.events[2]["code"] == 0x8611 and peer.events[2]["node"] == 4
    # the queryable: lifecycle, drive states with the fault's error code, last fault, digest
    assert qs["v"] == 1 and qs["type"] == "query-status" and qs["phase"] == "running"
    assert qs["config_digest"] == "abc123" and qs["layout_hash"] == pub.layout.hash_hex
    assert qs["drives"][3] == {"name": "motor 1-2", "node": 4, "state": "FAULT", "error_code": 0x8611}
    assert qs["last_fault"]["code"] == 0x8611 and qs["faults"] == 1


@dataclass(frozen=True)
class _Node:
    node_id: int
    name: str


class _FakeBusMaster(FakeMaster):
    """Just enough of the Master for the real Executive: axis 3 faults (EMCY 0x8611) at cycle `fault_at`."""

    def __init__(self, n: int, fault_at: int, *, stuck_in_quick_stop: bool = False) -> None:
        super().__init__(n)
        self.stuck_in_quick_stop = stuck_in_quick_stop
        self.state = [State402.SWITCH_ON_DISABLED] * n
        self.tpdo_age_cycles = np.zeros(n, dtype=np.int64)
        self.tpdo_all_fresh = False  # the executive reads the ages
        self.fault_at = fault_at
        self.k = 0
        self._pending: list[Any] = []
        self.last_emcy: list[EmcyEvent | None] = [None] * n
        self.wanted: State402 | None = None
        self.axes = [_Node(j + 1, name) for j, name in enumerate(self.axis_names)]
        self.nodes = self.axes
        self.period_s = 5e-4

    def boot(self, waiter: Any, timeout_s: float, *, reset_node: bool = False) -> None: ...

    def read_drive_states(self, waiter: Any) -> None: ...

    def shutdown(self, waiter: Any, **timeouts: Any) -> bool:
        return True

    def configure(self, waiter: Any) -> None: ...

    def start(self) -> None: ...

    def send_sync(self, now_s: float) -> bool:
        self.k += 1
        return True

    def collect(self, now_s: float) -> None:
        w = self.wanted
        if w is State402.OPERATION_ENABLED and self.k >= 3:
            self.state = [State402.OPERATION_ENABLED] * len(self.state)
        elif w is State402.QUICK_STOP_ACTIVE:
            left = State402.QUICK_STOP_ACTIVE if self.stuck_in_quick_stop else State402.SWITCH_ON_DISABLED
            self.state = [s if s is State402.FAULT else left for s in self.state]
        if self.k == self.fault_at:
            self.state[2] = State402.FAULT
            ev = EmcyEvent(now_s, 3, 0x8611, 0x01, bytes(5), "Following error")
            self.last_emcy[2] = ev
            self._pending.append(ev)

    def drain_events(self) -> list[Any]:
        out, self._pending = self._pending, []
        return out

    def request_state(self, target: State402, axes: Sequence[int] | None = None) -> bool:
        self.wanted = target
        return True

    def set_torque_nm(self, torques: Any) -> bool:
        return True

    def send_rpdos(self, now_s: float) -> bool:
        return True


class _Task:
    n_cycles = 10_000
    timings_ns: dict[str, int] = {}

    def start(self, k: int, now_s: float, position_rad: np.ndarray, velocity_rad_s: np.ndarray) -> TaskStatus:
        return TaskStatus()

    def step(self, k: int, now_s: float, position_rad: np.ndarray, velocity_rad_s: np.ndarray,
             torque_out: np.ndarray) -> TaskStatus:
        torque_out[:] = 0.01 * k
        return TaskStatus()


def test_real_executive_phase_emcy_and_fault_events(endpoint: str, peer: Collector) -> None:
    pub = make_publisher(endpoint, batch=50)
    master = _FakeBusMaster(N_AXES, fault_at=400)
    ex = Executive(master=master, task=_Task(), period_s=5e-4, n_axes=N_AXES, missing_tpdo_cycles=3,
                   max_consecutive_overruns=20, enable_timeout_s=0.1, stop_timeout_s=0.1, hooks=[pub],
                   capacity=2000)
    try:
        peer.subscribe()
        assert connected(pub)
        pub.attach(ex)
        ex.configure(LockstepWaiter(None), boot_timeout_s=0.1)
        ex.arm()
        clock = LockstepClock(period_s=ex.period_s, start_s=0.0)
        result = run_cycles(ex, clock, peer=None, max_cycles=2000, gc_off=False)
        assert ex.phase is Phase.DONE
    finally:
        pub.close()
    assert wait_until(peer.last_batch_seen)
    assert wait_until(lambda: any(e["type"] == "phase" and e["phase"] == "done" for e in peer.events))
    phases = [e["phase"] for e in peer.events if e["type"] == "phase"]
    assert phases == ["enabling", "running", "stopping", "done"]
    emcy = [e for e in peer.events if e["type"] == "emcy"]
    faults = [e for e in peer.events if e["type"] == "fault"]
    assert len(emcy) == 1 and emcy[0]["node"] == 3
    assert faults and faults[0]["source"] == "emcy" and faults[0]["code"] == 0x8611 and faults[0]["node"] == 3
    assert faults[0]["cycle"] == ex.first_fault_k
    assert sorted(e["seq"] for e in peer.events) == list(range(len(peer.events)))
    rows, _ = decode_all(peer.samples, pub.layout)
    np.testing.assert_array_equal(rows["cycle"], np.arange(result.cycles))
    codes = [PHASE_CODES[c] for c in rows["phase"]]
    assert codes[0] == "enabling" and codes[-1] == "done" and "stopping" in codes
    np.testing.assert_allclose(rows["compute_ns"], ex.stats.compute_ns[:result.cycles])
    assert wait_until(lambda: bool(peer.status) and peer.status[-1]["phase"] == "done")
    final = peer.status[-1]
    assert final["drives"][2]["state"] == "FAULT" and final["drives"][2]["error_code"] == 0x8611
    assert final["last_fault"]["source"] == "emcy"


def test_stalled_peer_never_blocks_on_cycle_and_drops_are_counted(endpoint: str, peer: Collector) -> None:
    big = np.arange(2000.0)  # 16 kB rows fill Zenoh's and TCP's buffers after a few thousand cycles

    def fill(cols: dict[str, np.ndarray], i: int, ex: Any) -> None:
        cols["big"][i] = big

    pub = make_publisher(endpoint, batch=8, queue=64, fields=[("cycle", "i8", ()), ("big", "f8", (2000,))],
                         fill=fill, event_capacity=4, block_timeout_s=30.0)
    release = threading.Event()
    entered = threading.Event()
    got: list[bytes] = []

    def stalled(sample: Any) -> None:  # a subscriber that stops reading (its Zenoh thread waits)
        entered.set()
        release.wait(20.0)
        got.append(sample.payload.to_bytes())

    ex = FakeExecutive()
    k = 0
    try:
        peer.subscribe(on_sample=stalled)
        assert connected(pub)
        # pace the cycles so that only a stalled publisher thread can fall behind
        stalled_now = False
        while not stalled_now and k < 20_000:
            feed(pub, ex, range(k, k + 32))
            k += 32
            drained = wait_until(lambda: pub.ring.pending() == 0, 0.2)
            stalled_now = not drained and entered.is_set()
        assert stalled_now
        assert pub.samples_dropped == 0  # paced: no loss until the peer stalled
        feed(pub, ex, range(k, k + 500))  # returns although the publisher thread is blocked
        k += 500
        for i in range(10):
            pub.event({"type": "operator", "i": i})
        assert pub.samples_dropped >= 500 - pub.ring.capacity
        assert pub.samples_accepted + pub.samples_dropped == k
        assert pub.events_dropped == 10 - 4
    finally:
        release.set()
        pub.close()
    assert not pub.close_timed_out
    # every accepted sample arrived; the loss is reported in the batch headers, the status and an event
    assert wait_until(lambda: any(p[5] & 1 for p in got), 10.0)
    _, batches = decode_all(got, pub.layout)
    assert sum(b.count for b in batches) == pub.samples_accepted
    assert batches[-1].header.dropped == pub.samples_dropped
    dropped = pub.samples_dropped
    assert wait_until(lambda: any(s["telemetry"]["samples_dropped"] == dropped for s in peer.status))
    assert wait_until(lambda: any(e["type"] == "events-dropped" and e["count"] == 6 for e in peer.events))
    assert len([e for e in peer.events if e["type"] == "operator"]) == 4


def test_close_is_bounded_while_the_peer_stays_stalled(endpoint: str, peer: Collector) -> None:
    big = np.arange(2000.0)

    def fill(cols: dict[str, np.ndarray], i: int, ex: Any) -> None:
        cols["big"][i] = big

    pub = make_publisher(endpoint, batch=8, queue=64, fields=[("cycle", "i8", ()), ("big", "f8", (2000,))],
                         fill=fill, close_timeout_s=0.1, block_timeout_s=1.0, flush_timeout_s=0.0)
    release = threading.Event()
    try:
        def stalled(sample: Any) -> None:
            release.wait(20.0)

        peer.subscribe(on_sample=stalled)
        assert connected(pub)
        ex = FakeExecutive()
        k = 0
        while k < 20_000:
            feed(pub, ex, range(k, k + 32))
            k += 32
            if not wait_until(lambda: pub.ring.pending() == 0, 0.1):
                break
        assert pub.ring.pending() > 0
        # the publisher thread is inside a put the stalled peer blocks (up to block_timeout_s = 1 s)
        assert wait_until(lambda: pub.put_blocked_s() > 0.1, 5.0)
        pub.close()  # close gives up waiting (0.1 s) and closes the session, which releases the put
        assert pub.close_timed_out
        assert not pub._thread.is_alive()
    finally:
        release.set()
        pub.close()


def test_absent_peer_costs_nothing_and_close_returns(endpoint: str) -> None:
    # the gateway connects to an endpoint nobody listens on
    pub = make_publisher(endpoint, listen=False, queue=256)
    ex = FakeExecutive()
    try:
        assert not pub.has_sample_subscribers()
        feed(pub, ex, range(5000))
    finally:
        pub.close()
    assert not pub.close_timed_out and not pub._thread.is_alive()
    assert pub.samples_accepted + pub.samples_dropped == 5000
    assert pub.ring.pending() == 0


def test_record_writes_a_run_record_load_run_reads(endpoint: str, tmp_path: Path) -> None:
    pub = make_publisher(endpoint, batch=40, meta={"rate_hz": 2000})
    out = tmp_path / "rec"
    result: dict[str, Any] = {}

    def run() -> None:
        result["r"] = record(endpoint, RIG, out, duration_s=20.0)

    th = threading.Thread(target=run)
    th.start()
    try:
        assert connected(pub)
        feed(pub, FakeExecutive(), range(1234))
    finally:
        pub.close()
        th.join(25.0)
    res = result["r"]
    assert res.ended_by == "last batch" and res.samples == 1234 and res.gap_cycles == 0
    rec = load_run(out)
    assert rec.truncated_bytes == 0 and rec.header["layout_hash"] == pub.layout.hash_hex
    assert rec.header["rate_hz"] == 2000 and rec.header["samples"] == 1234
    assert rec.fields == [f[0] for f in executive_fields(N_AXES)]
    np.testing.assert_array_equal(rec["cycle"], np.arange(1234))
    np.testing.assert_allclose(rec["theta"][1000], 1.0 + np.arange(N_AXES))


def test_record_adds_cycle_column_and_stops_at_max_samples(endpoint: str, tmp_path: Path) -> None:
    fields = [("x", "f4", (2,))]

    def fill(cols: dict[str, np.ndarray], i: int, ex: Any) -> None:
        cols["x"][i] = (ex.k_motion, -ex.k_motion)

    pub = make_publisher(endpoint, decimation=3, batch=16, fields=fields, fill=fill)
    out = tmp_path / "rec2"
    result: dict[str, Any] = {}
    th = threading.Thread(target=lambda: result.setdefault("r", record(endpoint, RIG, out, max_samples=100)))
    th.start()
    try:
        assert connected(pub)
        feed(pub, FakeExecutive(), range(3000))
        th.join(20.0)
    finally:
        pub.close()
        th.join(5.0)
    res = result["r"]
    assert res.ended_by == "max_samples" and res.samples == 100
    rec = load_run(out)
    assert rec.fields == ["cycle", "x", "time_s"]  # every layout has the run time
    np.testing.assert_allclose(rec["time_s"], np.arange(0, 300, 3) * 5e-4)
    np.testing.assert_array_equal(rec["cycle"], np.arange(0, 300, 3))
    np.testing.assert_array_equal(rec["x"][:, 1], -np.arange(0, 300, 3))


def test_monitor_shows_the_live_status(endpoint: str) -> None:
    pub = make_publisher(endpoint, idle_status_s=0.05)
    buf = io.StringIO()
    result: dict[str, Any] = {}
    th = threading.Thread(target=lambda: result.setdefault(
        "s", monitor(endpoint, RIG, duration_s=1.0, out=buf, refresh_s=0.1, ansi=True)))
    th.start()
    try:
        ex = FakeExecutive()
        feed(pub, ex, range(500))
        assert wait_until(lambda: pub.has_subscribers("events") and pub.has_subscribers("status"))
        time.sleep(0.2)
        pub.on_fault(Fault(500, 0.25, "drive", "node 2 left OPERATION_ENABLED: FAULT", node=2, code=0x2310))
        th.join(10.0)
    finally:
        pub.close()
    state = result["s"]
    assert state.statuses > 0 and state.status["phase"] == "running"
    text = buf.getvalue()
    assert "\x1b[H\x1b[2J" in text and "phase: running" in text and "motor 1-1" in text
    assert state.events_received >= 1 and "node 2 left OPERATION_ENABLED" in text


def test_publisher_from_rig_file(endpoint: str) -> None:
    rig_file = Path(__file__).resolve().parents[2] / "config" / "hybrid-pa1.toml"
    assert publisher_from_rig(load_rig(rig_file), executive_fields(N_AXES)) is None  # [telemetry] off
    rig = load_rig(rig_file, overrides={"telemetry": {"enabled": True, "endpoint": endpoint}})
    pub = publisher_from_rig(rig, executive_fields(N_AXES))
    assert pub is not None
    peer = Collector(endpoint)
    try:
        peer.subscribe(keys=keys_for(rig.rig.name))
        assert connected(pub)
        (qs,) = peer.query(keys_for(rig.rig.name).query_status)
        (desc,) = peer.query(keys_for(rig.rig.name).query_layout)
    finally:
        pub.close()
        peer.session.close()
    assert qs["rig"] == "hybrid-pa1" and qs["config_digest"] == rig.digest() and qs["phase"] == "starting"
    assert desc["meta"] == {"rate_hz": rig.executive.rate_hz, "kind": "hybrid", "clock": rig.executive.clock}
    assert desc["time_base"]["period_s"] == rig.executive.period_s
    assert SampleLayout.from_descriptor(desc).layout_hash == pub.layout.layout_hash


# -- one time base ---------------------------------------------------------------------------------------
def test_one_time_base_for_every_sample_and_event_of_a_lockstep_run(endpoint: str, peer: Collector) -> None:
    """A lockstep run whose executive clock starts at 841 s (as `hilgate run` has it): every sample and every
    event carries its run time, seconds since the first cycle (here cycle x period exactly), codes in fields."""
    T = 5e-4
    pub = make_publisher(endpoint, batch=50, period_s=T)
    master = _FakeBusMaster(N_AXES, fault_at=400, stuck_in_quick_stop=True)
    ex = Executive(master=master, task=_Task(), period_s=T, n_axes=N_AXES, missing_tpdo_cycles=3,
                   max_consecutive_overruns=20, enable_timeout_s=0.1, stop_timeout_s=0.05, hooks=[pub],
                   capacity=2000)
    try:
        peer.subscribe()
        assert connected(pub) and connected(pub, "events")
        pub.attach(ex)
        ex.configure(LockstepWaiter(None), boot_timeout_s=0.1)
        ex.arm()
        clock = LockstepClock(period_s=ex.period_s, start_s=841.0)
        result = run_cycles(ex, clock, peer=None, max_cycles=2000, gc_off=False)
        assert ex.phase is Phase.DONE
        (desc,) = peer.query(KEYS.query_layout)
    finally:
        pub.close()
    assert wait_until(peer.last_batch_seen)
    assert wait_until(lambda: any(e["type"] == "delivery" for e in peer.events))
    rows, _ = decode_all(peer.samples, pub.layout)
    np.testing.assert_array_equal(rows["cycle"], np.arange(result.cycles))
    np.testing.assert_allclose(rows["time_s"], rows["cycle"] * T, rtol=0, atol=1e-9)
    for e in peer.events:
        assert isinstance(e["time_s"], float), e
        if e["type"] != "delivery":
            assert e["time_s"] == pytest.approx(e["cycle"] * T, abs=1e-9), e
    kinds = {e["type"] for e in peer.events}
    assert {"phase", "emcy", "fault", "stop-timeout"} <= kinds
    (emcy,) = [e for e in peer.events if e["type"] == "emcy"]
    assert emcy["node"] == 3 and emcy["code"] == 0x8611 and emcy["error_register"] == 0x01
    fault = next(e for e in peer.events if e["type"] == "fault")
    assert fault["code"] == 0x8611 and fault["node"] == 3 and fault["cycle"] == ex.first_fault_k
    # the layout and the status say what the base is and when (UTC) the run started
    tb = desc["time_base"]
    assert tb["origin"] == "first cycle" and tb["period_s"] == T and tb["t0_utc"].endswith("Z")
    assert wait_until(lambda: any(s.get("time_base", {}).get("t0_utc") for s in peer.status))
    final = peer.status[-1]
    assert final["time_s"] == pytest.approx((result.cycles - 1) * T, abs=1e-9)


def test_a_realtime_run_counts_monotonic_time_since_its_first_cycle(endpoint: str, peer: Collector) -> None:
    pub = make_publisher(endpoint, batch=16)
    ex = FakeExecutive()
    rng = np.random.default_rng(3)
    now = 841.3 + 5e-4 * np.arange(400) + rng.uniform(0, 2e-4, 400)  # a monotonic clock with jitter
    try:
        peer.subscribe()
        assert connected(pub)
        for k in range(400):
            ex.step(k)
            pub.on_cycle(k, float(now[k]), ex)  # type: ignore[arg-type]
    finally:
        pub.close()
    assert wait_until(peer.last_batch_seen)
    rows, _ = decode_all(peer.samples, pub.layout)
    np.testing.assert_array_equal(rows["time_s"], now - now[0])


def test_close_publishes_phase_done_whatever_ended_the_run(endpoint: str, peer: Collector) -> None:
    pub = make_publisher(endpoint)
    ex = FakeExecutive()  # still RUNNING: the runner stopped after --duration, or the loop was cut short
    try:
        peer.subscribe()
        assert connected(pub, "events")
        feed(pub, ex, range(200))
    finally:
        pub.close()
    assert wait_until(lambda: any(e["type"] == "delivery" for e in peer.events))
    (done,) = [e for e in peer.events if e["type"] == "phase"]
    assert done["phase"] == "done" and done["by"] == "close" and done["executive_phase"] == "running"
    assert done["cycle"] == 200 and done["time_s"] == pytest.approx(200 * 5e-4)
    assert peer.status[-1]["phase"] == "done"


def test_query_status_before_attach_says_starting(endpoint: str, peer: Collector) -> None:
    pub = make_publisher(endpoint)
    try:
        peer.subscribe()
        assert wait_until(lambda: bool(peer.query(KEYS.query_status)))
        (qs,) = peer.query(KEYS.query_status)
    finally:
        pub.close()
    assert qs["phase"] == "starting" and qs["cycle"] is None and qs["time_s"] is None
