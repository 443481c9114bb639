"""The Foxglove live view during real runs, seen by a client of the Foxglove WebSocket protocol written from
the protocol's description (tests.viz.support.FoxgloveClient): it subscribes, then decodes the joint states,
poses, events and the 3D scene of a short in-process run with each channel's advertised schema."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hilgate.foxglove_live import FoxgloveLiveView, add_live_options, live_view_from_args, live_view_from_rig
from hilgate.records import RecordWriter, load_run
from hilgate.rig.load import load_rig
from hilgate.rig.sim import SimOptions, build_sim
from tests.viz.support import SUBPROTOCOLS, FoxgloveClient

pytestmark = pytest.mark.timeout(300)

CONFIG = Path(__file__).resolve().parents[2] / "config"
N_JOINT_STATES = 50  # a 0.3 s trajectory at 100 Hz of run time gives about 110 samples


def _wait(pred: Any, timeout_s: float = 20.0) -> bool:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            return False
        time.sleep(0.02)
    return True


def _settle(client: FoxgloveClient, topic: str) -> None:
    """Wait until the client has stopped receiving on `topic` (the server sends what it had queued)."""
    last = -1
    while len(client.received(topic)) != last:
        last = len(client.received(topic))
        time.sleep(0.3)


def test_a_foxglove_client_decodes_the_joint_states_and_the_scene_of_a_run(tmp_path: Path) -> None:
    sim = build_sim(SimOptions(config=CONFIG / "hybrid-pa1.toml", out_dir=tmp_path / "run", duration_s=0.3,
                               progress=False, plots=False, frame_log=False))
    topics = {"/joint_states", "/joints/measured", "/pose/platform_estimated", "/scene", "/events", "/cycle"}
    live = client = None
    try:
        assert sim.recorder is not None
        live = live_view_from_rig(sim.rig, sim.recorder.writer, task=sim.task, port=0)
        sim.ex.add_hook(live)  # after the recorder, as the runner wires it
        client = FoxgloveClient(live.url, topics)
        assert _wait(lambda: all(live.has_subscribers(t) for t in topics)), "the client did not subscribe"
        sim.configure()
        sim.arm()
        sim.run()
        sim.shutdown()
    finally:
        sim.close()
        if live is not None:
            live.close()
    assert client is not None and live is not None
    _settle(client, "/joint_states")
    client.close()
    assert client.subprotocol in SUBPROTOCOLS and client.server_info is not None
    advertised = {c["topic"] for c in client.channels.values()}
    assert {"/joint_states", "/joints/measured", "/joints/desired", "/pose/platform_estimated", "/tf",
            "/platform/redundancy", "/cycle", "/scene", "/events", "/events/structured"} <= advertised
    assert "/can/frames" not in advertised  # the hook sees the executive, not the bus
    assert not client.errors
    counters = live.counters()
    assert counters["errors"] == 0 and counters["samples_dropped"] == 0

    rec = load_run(tmp_path / "run")
    by_cycle = {int(c): i for i, c in enumerate(rec["cycle"])}
    decode = client.decoder("/joint_states")
    got = client.received("/joint_states")
    assert len(got) >= N_JOINT_STATES
    for log_time, payload in got:
        msg = decode(payload)  # JSON Schema validation + required keys
        i = by_cycle[msg["cycle"]]
        assert msg["cycle"] % live.decimation == 0
        assert log_time == round(rec["time_s"][i] * 1e9)  # the run's clock
        assert [a["position_rad"] for a in msg["axes"]] == pytest.approx(list(rec["theta"][i]))
        assert msg["axes"][3]["name"] == "motor 1-2"
    times = [t for t, _ in got]
    assert times == sorted(times)
    measured = [client.decoder("/joints/measured")(p) for _t, p in client.received("/joints/measured")]
    assert len(measured) >= N_JOINT_STATES and len(measured[0].joints) == 9
    scenes = [client.decoder("/scene")(p) for _t, p in client.received("/scene")]
    assert scenes and scenes[-1].entities[0].id == "robot" and len(scenes[-1].entities[0].lines) >= 3
    assert len(scenes) <= len(got)  # at most scene_rate_hz of run time, below the sample rate
    poses = [client.decoder("/pose/platform_estimated")(p) for _t, p in client.received("/pose/platform_estimated")]
    assert poses and poses[-1].frame_id == "base"
    logs = [client.decoder("/events")(p) for _t, p in client.received("/events")]
    assert any("phase -> running" in x.message for x in logs)


def test_the_live_view_draws_the_delta_gough_machine_from_its_record_rows(delta_run: Path, tmp_path: Path) -> None:
    """The delta-gough runner takes no extra hook yet: its real record rows are replayed through the hook."""
    src = load_run(delta_run)
    fields = [(n, d, tuple(s)) for n, d, s in src.header["fields"]]
    writer = RecordWriter(tmp_path, fields, header={k: v for k, v in src.header.items() if k != "fields"})
    rig = load_rig(CONFIG / "delta-gough.toml")

    class Ex:
        events: list[dict[str, Any]] = [{"cycle": 0, "event": "phase", "phase": "enabling"}]

    topics = {"/joint_states", "/scene", "/pose/tool_measured", "/events"}
    live = live_view_from_rig(rig, writer, port=0, scene_rate_hz=50.0)
    client = FoxgloveClient(live.url, topics)
    try:
        assert _wait(lambda: all(live.has_subscribers(t) for t in topics))
        ex = Ex()
        for row in src.rows:
            writer.rows[writer.i] = row
            writer.commit()
            live.on_cycle(int(row["cycle"]), float(row["time_s"]), ex)  # type: ignore[arg-type]
    finally:
        live.close()
        writer.close()
    _settle(client, "/joint_states")
    client.close()
    js = [client.decoder("/joint_states")(p) for _t, p in client.received("/joint_states")]
    assert len(js) >= N_JOINT_STATES
    assert [a["name"] for a in js[0]["axes"]] == ["carriage 1", "carriage 2", "carriage 3"]
    assert all("joint_m" in a for a in js[-1]["axes"])
    scenes = [client.decoder("/scene")(p) for _t, p in client.received("/scene")]
    robot = scenes[-1].entities[0]
    assert robot.id == "robot" and {"rods", "hexapod legs"} <= set(robot.metadata[0].value.split(", "))
    tool = [client.decoder("/pose/tool_measured")(p) for _t, p in client.received("/pose/tool_measured")][-1]
    i = int(np.flatnonzero(src["cycle"] % live.decimation == 0)[-1])
    assert tool.pose.position.z == pytest.approx(src["tool_measured"][i][2])
    assert len(client.received("/events")) == 1


def test_the_cycle_side_never_waits_and_counts_what_it_drops(tmp_path: Path) -> None:
    writer = RecordWriter(tmp_path, [("cycle", "i8", ()), ("time_s", "f8", ()), ("theta", "f8", (2,))],
                          header={"rig": "r", "rate_hz": 100})

    class Ex:
        events: list[dict[str, Any]] = []

    live = FoxgloveLiveView(record=writer, port=0, queue=2, poll_s=30.0, rate_hz=100.0, event_capacity=3)
    try:
        assert _wait(lambda: live.pumps >= 1)  # the publisher thread has run its first (empty) pump: it waits poll_s
        ex = Ex()
        for k in range(10):
            writer.cols["cycle"][writer.i] = k
            writer.commit()
            Ex.events.append({"cycle": k, "event": "state", "detail": f"{k}"})
            live.on_cycle(k, k / 100, ex)  # type: ignore[arg-type]
        c = live.counters()
        assert c["samples_accepted"] == 2 and c["samples_dropped"] == 8
        assert c["events_queued"] == 3 and c["events_dropped"] == 7
    finally:
        live.close()
        writer.close()
    assert live.counters()["ring_pending"] == 0  # close() pumped what was accepted
    live.close()  # twice is safe


def test_the_command_line_options_build_a_loopback_view(tmp_path: Path) -> None:
    p = argparse.ArgumentParser()
    add_live_options(p)
    rig = load_rig(CONFIG / "hybrid-pa1.toml")
    writer = RecordWriter(tmp_path, [("cycle", "i8", ()), ("time_s", "f8", ())], header={"rate_hz": 2000})
    try:
        assert live_view_from_args(p.parse_args([]), rig=rig, record=writer) is None
        view = live_view_from_args(p.parse_args(["--foxglove", "0", "--foxglove-rate", "50"]), rig=rig,
                                   record=writer)
        assert view is not None
        try:
            assert view.host == "127.0.0.1" and view.port > 0 and view.decimation == 40
        finally:
            view.close()
        assert p.parse_args(["--foxglove"]).foxglove == "127.0.0.1:8765"
    finally:
        writer.close()
