"""run.mcap of real run directories (hilgate sim of both machines, hilgate record, a faulted run), read back
with the `mcap` reader: one joint-state message per record row, one CAN-frame message per frames.log line,
every message decoded by its own channel's schema, log times on the run's clock."""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from hilgate.mcap_export import export_run_mcap, write_run_mcap
from hilgate.records import RecordWriter, load_run
from hilgate.runview import RunDirectoryError
from tests.viz.support import McapContent, decoder, read_mcap

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def hybrid_mcap(hybrid_run: Path) -> McapContent:
    return read_mcap(write_run_mcap(hybrid_run))


@pytest.fixture(scope="module")
def delta_mcap(delta_run: Path) -> McapContent:
    return read_mcap(write_run_mcap(delta_run))


def _lines(path: Path) -> int:
    return sum(1 for _ in path.open())


def test_a_sim_run_gives_one_joint_state_per_cycle_and_one_message_per_frame(hybrid_run: Path) -> None:
    path = write_run_mcap(hybrid_run)
    assert path == hybrid_run / "run.mcap"
    m = read_mcap(path)
    rec = load_run(hybrid_run)
    n_rows = len(rec.rows)
    assert n_rows > 1000
    assert m.count("/joint_states") == n_rows == m.summary_counts["/joint_states"]
    assert m.count("/joints/measured") == n_rows
    assert m.count("/cycle") == n_rows
    n_frames = _lines(hybrid_run / "frames.log")
    assert n_frames > 10_000
    assert m.count("/can/frames") == n_frames == m.summary_counts["/can/frames"]
    # log time and publish time = the record's time_s in ns, row for row
    t = np.array([x[0] for x in m.messages["/joint_states"]])
    assert (t == np.round(rec["time_s"] * 1e9).astype(np.int64)).all()
    assert all(x[0] == x[1] for x in m.messages["/joint_states"])
    # the frames are the frame log's: the same identifiers and data as python-can's own reader finds
    frames = m.decoded("/can/frames")
    by_line = sorted(frames, key=lambda f: (f["timestamp"]["sec"], f["timestamp"]["nsec"]))
    reader = list(can.LogReader(hybrid_run / "frames.log"))
    assert len(reader) == len(frames)
    ours = sorted((round(f["timestamp"]["sec"] * 1e9 + f["timestamp"]["nsec"]), f["channel"], f["id"], f["data_hex"])
                  for f in by_line)
    theirs = sorted((round(msg.timestamp * 1e9), msg.channel, msg.arbitration_id, msg.data.hex().upper())
                    for msg in reader)
    assert ours == theirs
    assert {f["function"] for f in frames} >= {"SYNC", "TPDO1", "RPDO1", "heartbeat", "SDO rx", "SDO tx"}
    assert any(f["fd"] and f["brs"] for f in frames)  # the hybrid rig's buses are CAN FD


@pytest.mark.parametrize("which", ["hybrid_mcap", "delta_mcap"])
def test_every_channel_decodes_its_messages_with_its_own_schema(which: str, request: pytest.FixtureRequest) -> None:
    m = request.getfixturevalue(which)
    assert m.metadata["hilgate.run"]["kind"] == ("hybrid" if which == "hybrid_mcap" else "delta-gough")
    assert set(m.attachments) == {"record.json", "summary.json"}
    for topic, (name, encoding, data) in m.schemas.items():
        assert encoding in ("protobuf", "jsonschema"), topic
        assert m.encodings[topic] == ("protobuf" if encoding == "protobuf" else "json")
        if encoding == "protobuf":
            assert name.startswith("foxglove."), (topic, name)
        msgs = m.messages[topic]
        parse, validate = decoder(name, encoding, data, validate=False), decoder(name, encoding, data)
        for _log, _pub, payload in msgs:  # every message parses (JSON) or decodes (protobuf)
            parse(payload)
        step = max(1, len(msgs) // 300)  # and 300 of each channel, spread over the run, validate
        for _log, _pub, payload in msgs[::step] + msgs[-1:]:
            validate(payload)
    scenes = m.decoded("/scene")
    assert scenes and {e.id for e in scenes[-1].entities} >= {"robot"}
    assert sum(len(e.lines) for e in scenes[-1].entities) >= 3
    assert len(m.decoded("/events")) == len(m.decoded("/events/structured")) > 0


def test_hybrid_channels_carry_the_platform_pose_and_the_redundancy(hybrid_run: Path, hybrid_mcap: McapContent) -> None:
    m = hybrid_mcap
    rec = load_run(hybrid_run)
    assert {"/pose/platform_estimated", "/pose/platform_desired", "/tf", "/platform/redundancy"} <= set(m.schemas)
    assert m.schemas["/pose/platform_estimated"][0] == "foxglove.PoseInFrame"
    last = m.decoded("/pose/platform_estimated")[-1]
    assert last.frame_id == "base"
    assert np.allclose([last.pose.position.x, last.pose.position.y, last.pose.position.z], rec["p_est"][-1])
    js = m.decoded("/joint_states")
    names = [a["name"] for a in js[0]["axes"]]
    assert names == [f"motor {n % 3 + 1}-{n // 3 + 1}" for n in range(9)]
    row = len(js) // 2
    axis = js[row]["axes"][4]
    assert axis["position_rad"] == pytest.approx(rec["theta"][row][4])
    assert axis["position_desired_rad"] == pytest.approx(rec["theta_d"][row][4])
    assert axis["statusword"] == int(rec["statusword"][row][4]) and axis["state"] == "OPERATION_ENABLED"
    assert js[0]["axes"][0]["position_desired_rad"] is None  # enabling: no reference yet
    red = m.decoded("/platform/redundancy")[row]
    assert red["unit"] == "rad" and red["estimated"] == pytest.approx(list(rec["r_est"][row]))


def test_the_delta_gough_record_maps_its_own_columns(delta_run: Path, delta_mcap: McapContent) -> None:
    m = delta_mcap
    rec = load_run(delta_run)
    assert m.count("/joint_states") == len(rec.rows)
    assert m.count("/can/frames") == _lines(delta_run / "frames.log")
    assert {"/pose/tool_measured", "/pose/tool_actuator", "/pose/tool_desired", "/record/other"} <= set(m.schemas)
    assert "/platform/redundancy" not in m.schemas  # a hybrid-only quantity: absent, not empty or failing
    js = m.decoded("/joint_states")
    row = len(js) // 2
    axes = js[row]["axes"]
    assert [a["name"] for a in axes] == ["carriage 1", "carriage 2", "carriage 3"]
    scale = 2 * math.pi / 0.02  # the rig's screw lead, from summary.json's controller_config
    assert axes[1]["joint_desired_m"] == pytest.approx(rec["q_d"][row][1])
    assert axes[1]["position_desired_rad"] == pytest.approx(rec["q_d"][row][1] * scale)
    assert axes[1]["joint_m"] == pytest.approx(rec["theta"][row][1] / scale)
    other = m.decoded("/record/other")[row]
    assert other["leg_lengths"] == pytest.approx(list(rec["leg_lengths"][row]))
    assert "true_tool" in other and "theta" not in other


def test_a_faulted_run_shows_its_fault_as_an_error_log(faults_dir: Path) -> None:
    run = faults_dir / "runs" / "drive-fault-8611"
    res = export_run_mcap(run)
    m = read_mcap(res.path)
    logs = m.decoded("/events")
    errors = [x for x in logs if x.level == 4]  # foxglove.Log ERROR
    assert errors and "0x8611" in errors[0].message
    structured = [e for e in m.decoded("/events/structured") if e["type"] == "fault"]
    assert structured[0]["node"] == 5 and structured[0]["code"] == 0x8611
    # an event without time_s takes the time of its cycle's record row
    rec = load_run(run)
    phases = [(lt, e) for (lt, _p, _d), e in zip(m.messages["/events/structured"], m.decoded("/events/structured"),
                                                  strict=True) if e["type"] == "phase" and "time_s" not in e]
    for lt, e in phases:
        j = int(np.searchsorted(rec["cycle"], e["cycle"], side="right")) - 1
        assert lt == round(rec["time_s"][max(j, 0)] * 1e9)


def test_missing_columns_and_files_leave_channels_out_and_never_fail(tmp_path: Path) -> None:
    w = RecordWriter(tmp_path, [("cycle", "i8", ()), ("time_s", "f8", ()), ("theta", "f8", (2,))],
                     header={"rig": "bare", "rate_hz": 1000})
    for k in range(50):
        w.cols["cycle"][w.i] = k
        w.cols["time_s"][w.i] = k / 1000
        w.cols["theta"][w.i] = (k, -k)
        w.commit()
    w.close()
    res = export_run_mcap(tmp_path)
    m = read_mcap(res.path)
    assert m.count("/joint_states") == 50 and m.count("/joints/measured") == 50
    assert m.count("/can/frames") == 0 and m.count("/events") == 0
    assert not any(t.startswith("/pose/") for t in m.schemas) and "/scene" not in m.schemas
    assert [a["name"] for a in m.decoded("/joint_states")[7]["axes"]] == ["axis 1", "axis 2"]
    assert any("frames.log" in n for n in res.notes)
    with pytest.raises(RunDirectoryError):
        write_run_mcap(tmp_path / "nothing-here")


def test_a_hilgate_record_directory_exports_like_a_run(tmp_path: Path) -> None:
    """`hilgate record` (a Zenoh subscriber writing the run record) of a short sim with telemetry on."""
    import socket

    from hilgate.monitor import record
    from hilgate.rig.sim import SimOptions, run_sim

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    result: dict[str, object] = {}

    def subscriber() -> None:
        result["rec"] = record(endpoint, "hybrid-pa1", tmp_path / "rec", duration_s=120.0, layout_timeout_s=60.0,
                               listen=True)

    t = threading.Thread(target=subscriber, daemon=True)
    t.start()
    time.sleep(1.0)
    config = Path(__file__).resolve().parents[2] / "config" / "hybrid-pa1.toml"
    run_sim(SimOptions(config=config, out_dir=tmp_path / "gw", duration_s=0.1, progress=False, plots=False,
                       frame_log=False,
                       extra_overrides={"telemetry": {"enabled": True, "endpoint": endpoint, "listen": False}}))
    t.join(timeout=60.0)
    assert not t.is_alive()
    rec = load_run(tmp_path / "rec")
    assert rec.header["source"] == "hilgate record"
    m = read_mcap(write_run_mcap(tmp_path / "rec"))
    assert m.count("/joint_states") == len(rec.rows) > 100
    assert m.metadata["hilgate.run"]["source"] == "hilgate record"
    assert m.count("/pose/platform_estimated") > 0


def test_hilgate_mcap_exports_each_run_of_a_compare_directory(compare_dir: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    import argparse

    from hilgate import mcap_export

    p = argparse.ArgumentParser(prog="hilgate")
    mcap_export.register(p.add_subparsers(dest="command"))
    args = p.parse_args(["mcap", str(compare_dir), "--no-scene"])
    assert args.func(args) == 0
    runs = sorted(d for d in compare_dir.iterdir() if d.is_dir())
    assert len(runs) == 8 and all((d / "run.mcap").exists() for d in runs)
    assert capsys.readouterr().out.count("wrote ") == 8
    m = read_mcap(runs[0] / "run.mcap")
    assert m.count("/joint_states") == len(load_run(runs[0]).rows) and "/scene" not in m.schemas
    with pytest.raises(RunDirectoryError, match="not a run directory"):
        args = p.parse_args(["mcap", str(compare_dir.parent)])
        args.func(args)


def test_without_frames_the_can_channel_is_left_out_not_empty(hybrid_run: Path, tmp_path: Path) -> None:
    m = read_mcap(export_run_mcap(hybrid_run, out=tmp_path / "no-frames.mcap", frames=False).path)
    assert "/can/frames" not in m.schemas and "/can/frames" not in m.summary_counts
    assert m.count("/joint_states") == len(load_run(hybrid_run).rows)
