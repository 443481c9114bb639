"""The command line as a user meets it: bad paths and bad options exit 2 with a message that names them (no
traceback, nothing run), errors blamed on the flag that caused them, every option documented, the progress
figures true, MuJoCo's warning text in the run directory."""

from __future__ import annotations

import argparse
from pathlib import Path

import mujoco
import numpy as np
import pytest

from hilgate.cli import build_parser, main
from hilgate.paths import CONFIG_DIR
from hilgate.rig.mujoco_log import route_mujoco_warnings
from hilgate.rig.sim import RunProgress, SimOptions, build_sim

DELTA = str(CONFIG_DIR / "delta-gough.toml")
HYBRID = str(CONFIG_DIR / "hybrid-pa1.toml")


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """Exit code, and stderr with the log records (`run` and `drives` report through logging, which the
    command line sends to stderr)."""
    import logging

    records: list[str] = []

    class _Keep(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record.getMessage())

    keep = _Keep(level=logging.WARNING)
    logging.getLogger().addHandler(keep)
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse
        code = int(exit_.code or 0)
    finally:
        logging.getLogger().removeHandler(keep)
    err = capsys.readouterr().err + "\n".join(records)
    assert "Traceback" not in err
    return code, err


@pytest.fixture
def bad_paths(tmp_path: Path) -> dict[str, Path]:
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\x00\xff\xfe\x00")
    (tmp_path / "adir").mkdir()
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    return {"binary": binary, "dir": tmp_path / "adir", "file": a_file}


@pytest.mark.parametrize("command", [["sim"], ["check-config"], ["run"], ["drives"], ["bus-budget"]])
@pytest.mark.parametrize("which", ["binary", "dir"])
def test_a_config_that_is_not_a_rig_file_exits_2_naming_it(command: list[str], which: str,
                                                           bad_paths: dict[str, Path],
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    path = bad_paths[which]
    argv = [*command, str(path)] if command == ["check-config"] else [*command, "--config", str(path)]
    code, err = _run(argv, capsys)
    assert code == 2
    assert str(path) in err and ("UTF-8" in err if which == "binary" else "directory" in err)


@pytest.mark.parametrize("command", [["sim", "--duration", "0.01"], ["faults"], ["compare"], ["design", "gough"]])
@pytest.mark.parametrize("case", ["is-a-file", "parent-is-a-file", "cannot-create"])
def test_an_output_directory_that_cannot_be_made_exits_2_before_any_work(
        command: list[str], case: str, bad_paths: dict[str, Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = {"is-a-file": bad_paths["file"], "parent-is-a-file": bad_paths["file"] / "run",
           "cannot-create": Path("/proc/hilgate-no-such/run")}[case]
    code, err = _run([*command, "--out", str(out)], capsys)
    assert code == 2
    assert f"--out {out}" in err
    assert not (tmp_path / "out").exists()


def test_a_bad_set_key_is_blamed_on_the_flag_not_on_the_rig_file(capsys: pytest.CaptureFixture[str],
                                                                  tmp_path: Path) -> None:
    code, err = _run(["sim", "--out", str(tmp_path), "--duration", "0.01", "--set", "executive.rate_hx=500"], capsys)
    assert code == 2
    assert "command line (--set executive.rate_hx=500)" in err and "unknown key 'rate_hx'" in err
    assert "--duration" not in err  # a valid override is not blamed
    assert "is valid without it" in err


def test_an_out_of_range_option_names_the_option(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, err = _run(["sim", "--out", str(tmp_path), "--seed", "-5"], capsys)
    assert code == 2 and "command line (--seed -5)" in err and "out of range" in err
    code, err = _run(["sim", "--out", str(tmp_path), "--set", "plant.seed=-5"], capsys)
    assert code == 2 and "command line (--set plant.seed=-5)" in err


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "soon"])
@pytest.mark.parametrize("command", ["sim", "run", "compare", "monitor", "record"])
def test_duration_must_be_a_positive_number_of_seconds(value: str, command: str,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    argv = ([command, f"--duration={value}"] + (["--config", DELTA] if command == "run" else [])
            + (["--out", "/nonexistent/never"] if command == "record" else []))
    code, err = _run(argv, capsys)
    assert code == 2 and "--duration" in err


def test_set_without_a_section_exits_2(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, err = _run(["sim", "--out", str(tmp_path), "--set", "rate_hz=500"], capsys)
    assert code == 2 and "--set 'rate_hz=500'" in err and "SECTION.KEY=VALUE" in err


def test_set_reaches_a_key_of_a_sub_table_and_keeps_its_other_keys() -> None:
    from hilgate.cli import _set_overrides
    from hilgate.rig.load import load_rig

    args = argparse.Namespace(set=["trajectory.ramp.settle_s=0.01", "trajectory.ramp.min_duration_s=0.1",
                                   "executive.rate_hz=1000"])
    ov = _set_overrides(args)
    assert ov == {"trajectory": {"ramp": {"settle_s": 0.01, "min_duration_s": 0.1}}, "executive": {"rate_hz": 1000}}
    base = load_rig(HYBRID).machine.trajectory.ramp
    ramp = load_rig(HYBRID, overrides=ov).machine.trajectory.ramp
    assert (ramp.settle_s, ramp.min_duration_s) == (0.01, 0.1)
    others = {f: getattr(ramp, f) for f in ramp.__dataclass_fields__ if f not in ("settle_s", "min_duration_s")}
    assert others == {f: getattr(base, f) for f in others}  # the file's other ramp keys are kept


def test_platform_on_a_machine_without_platforms_is_refused(capsys: pytest.CaptureFixture[str],
                                                            tmp_path: Path) -> None:
    code, err = _run(["sim", "--config", DELTA, "--platform", "pa2", "--out", str(tmp_path)], capsys)
    assert code == 2 and "command line (--platform pa2)" in err and "no platforms" in err
    assert not (tmp_path / "summary.json").exists()


def test_kinematics_on_the_delta_rig_says_what_the_command_supports(capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _run(["kinematics", "--config", DELTA, "--bench", "--samples", "5"], capsys)
    assert code == 2 and "hybrid" in err and "unknown key" not in err


def _actions(parser: argparse.ArgumentParser, path: str = "hilgate") -> list[tuple[str, argparse.Action]]:
    out = []
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                out.extend(_actions(sub, f"{path} {name}"))
        elif not isinstance(a, argparse._HelpAction):
            out.append((path, a))
    return out


def test_every_option_has_help_text() -> None:
    missing = [f"{path} {'/'.join(a.option_strings) or a.dest}" for path, a in _actions(build_parser())
               if not (a.help or "").strip()]
    assert missing == []


def test_progress_reports_motion_cycles_out_of_the_true_total(tmp_path: Path) -> None:
    seen: list[RunProgress] = []
    sim = build_sim(SimOptions(config=CONFIG_DIR / "hybrid-pa1.toml", out_dir=tmp_path, duration_s=0.2,
                               progress=False, plots=False, frame_log=False))
    try:
        sim.configure()
        sim.arm()
        result = sim.run(progress=seen.append)
        total = sim.task.n_cycles + sim.ex.hold_after_cycles  # the move to the start, the test, the hold
    finally:
        sim.close()
    assert seen, "no progress report"
    assert [p.cycle for p in seen] == sorted(p.cycle for p in seen) and seen[-1].cycle <= result.cycles
    assert {p.motion_total for p in seen} == {total}
    assert all(0 <= p.motion_cycle <= p.motion_total for p in seen)
    assert {p.phase for p in seen} <= {"enabling", "running", "stopping", "done"} and "running" in {
        p.phase for p in seen}


def test_mujoco_warnings_go_to_the_run_directory_not_the_cwd(tmp_path: Path,
                                                              monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    log_path = tmp_path / "run" / "mujoco.log"
    log_path.parent.mkdir()
    undo = route_mujoco_warnings(log_path)
    try:
        m = mujoco.MjModel.from_xml_string(
            "<mujoco><worldbody><body><joint/><geom size='.1'/></body></worldbody></mujoco>")
        d = mujoco.MjData(m)
        d.qpos[:] = np.nan
        mujoco.mj_step(m, d)
    finally:
        undo()
    assert "Nan, Inf or huge value" in log_path.read_text()
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_a_run_says_what_it_wrote_and_names_its_phase_codes(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from hilgate.executive import Phase
    from hilgate.records import load_run

    code, _ = _run(["sim", "--out", str(tmp_path), "--duration", "0.05", "--no-plots", "--quiet", "--seed", "3"],
                   capsys)
    assert code == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    # every file of the run but the run's lock (a hidden file, kept after the run, unlocked)
    assert s["files"] == sorted(p.name for p in tmp_path.iterdir() if p.name != ".hilgate-run.lock")
    assert (tmp_path / ".hilgate-run.lock").exists()
    assert {"record.json", "record.bin", "events.jsonl", "summary.json", "frames.log"} <= set(s["files"])
    rec = load_run(tmp_path)
    assert rec.header["phase_codes"] == [p.value for p in Phase]
    assert rec.header["seed"] == s["seed"] == 3
    names = {rec.header["phase_codes"][c] for c in rec.rows["phase"]}
    assert {"enabling", "running", "stopping"} <= names


def test_exit_status_of_a_stop_signal_is_the_shells() -> None:
    import signal

    from hilgate.signals import exit_status_of, signal_name

    assert exit_status_of(signal_name(signal.SIGINT)) == 130
    assert exit_status_of(signal_name(signal.SIGTERM)) == 143
    assert exit_status_of(signal_name(signal.SIGHUP)) == 129
    assert exit_status_of("not a signal") == 130 and exit_status_of(None) == 130


def test_ctrl_c_stops_a_sim_cleanly_and_leaves_an_interrupted_summary(tmp_path: Path) -> None:
    import json
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(CONFIG_DIR.parent))
    proc = subprocess.Popen([sys.executable, "-m", "hilgate.cli", "sim", "--out", str(out), "--no-plots", "--quiet"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300.0  # a bound, never asserted on
        while time.monotonic() < deadline and proc.poll() is None:
            rec = out / "record.bin"
            if rec.exists() and rec.stat().st_size > 0:  # the first batch of rows is out: the loop runs
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr and "interrupted by SIGINT" in stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "interrupted" and s["stop_reason"] == "SIGINT" and s["shutdown_clean"] is True
    assert s["faults"] == [] and s["cycles"] >= 1000  # (the first batch of rows was out)
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert any(e.get("event") == "signal" for e in events)
    header = json.loads((out / "record.json").read_text())
    assert header["closed"] is True and header["complete"] is False and header["interrupted_by"] == "SIGINT"
    assert header["rows"] == s["cycles"]


def test_a_second_run_into_the_output_directory_of_a_running_one_is_refused(tmp_path: Path,
                                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """`sim`, `run` and `record` into a directory another run holds exit 2 naming the holder, write nothing
    there, and the first run ends with its files whole."""
    import json
    import os
    import re
    import subprocess
    import sys
    import time

    from hilgate.records import load_run

    out = tmp_path / "run"
    env = dict(os.environ, PYTHONPATH=str(CONFIG_DIR.parent))
    proc = subprocess.Popen([sys.executable, "-m", "hilgate.cli", "sim", "--out", str(out), "--no-plots", "--quiet",
                             "--duration", "0.3"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300.0  # a bound, never asserted on
        while time.monotonic() < deadline and proc.poll() is None:
            rec_bin = out / "record.bin"
            if rec_bin.exists() and rec_bin.stat().st_size > 0:  # the first run is writing its record
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        refused = {
            "sim": ["sim", "--out", str(out), "--no-plots", "--quiet", "--duration", "0.05"],
            "run": ["run", "--config", str(CONFIG_DIR / "vcan-pa1.toml"), "--out", str(out)],
            "record": ["record", "--connect", "tcp/127.0.0.1:9", "--out", str(out), "--duration", "0.5"],
        }
        for name, argv in refused.items():
            code, err = _run(argv, capsys)
            assert code == 2, (name, err)
            assert f"{out}: output directory is in use by pid {proc.pid}" in err, (name, err)
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["outcome"] == "done" and s["faults"] == []
    rec = load_run(out)
    assert rec.complete and rec.truncated_bytes == 0 and len(rec.rows) == s["cycles"]
    assert (rec["cycle"] == np.arange(len(rec.rows))).all()  # one run's rows, none interleaved
    lines = (out / "events.jsonl").read_text().splitlines()
    assert lines and all(isinstance(json.loads(line), dict) for line in lines)
    frame = re.compile(r"^\(\d{10}\.\d{6}\) leg[123] [0-9A-F]{3}##?[0-9A-F]*$")
    frames = (out / "frames.log").read_text().splitlines()
    assert frames and all(frame.match(line) for line in frames)
    times = [float(line[1:line.index(")")]) for line in frames]
    assert times == sorted(times)  # the frames of one run only: one time line, never restarted at 0
    from hilgate.records import claim_run_dir

    claim_run_dir(out).release()  # free again once the run is over


def test_monitor_says_when_nothing_answers_and_refuses_a_bad_endpoint(capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket() as sock:  # a free port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    code, err = _run(["monitor", "--connect", f"tcp/127.0.0.1:{port}", "--duration", "0.5"], capsys)
    assert code == 1 and f"nothing answered on tcp/127.0.0.1:{port}" in err
    code, err = _run(["monitor", "--connect", "tcp/127.0.0.1:notaport", "--duration", "0.5"], capsys)
    assert code == 2 and "--connect 'tcp/127.0.0.1:notaport'" in err and "'notaport' is not a number" in err
    code, err = _run(["record", "--connect", "tls/127.0.0.1:7447", "--out", "/nonexistent/never", "--duration", "1"],
                     capsys)
    assert code == 2 and "--tls-root-ca" in err
    code, err = _run(["monitor", "--connect", "tls/127.0.0.1:7447", "--tls-cert", str(CONFIG_DIR / "elmo-cst.eds"),
                      "--duration", "1"], capsys)
    assert code == 2 and "--tls-cert is set but --tls-key is not" in err


@pytest.mark.parametrize(("missed", "dropped", "code"), [(0, 0, 0), (7, 0, 3), (0, 4, 3)])
def test_record_prints_what_it_missed_and_exits_3_when_incomplete(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                                  monkeypatch: pytest.MonkeyPatch, missed: int,
                                                                  dropped: int, code: int) -> None:
    from hilgate import monitor

    def fake_record(endpoint: str, rig: str, out_dir: Path, **kw: object) -> monitor.RecordResult:
        return monitor.RecordResult(out_dir=Path(out_dir), samples=100, batches=5, missed_samples=missed,
                                    dropped_at_source=dropped, first_cycle=0, last_cycle=99 + missed + dropped,
                                    ended_by="last batch", stream_end_seen=True)

    monkeypatch.setattr(monitor, "record", fake_record)
    got = main(["record", "--connect", "tcp/127.0.0.1:7447", "--out", str(tmp_path / "r")])
    out = capsys.readouterr().out
    assert got == code
    assert f"missed samples {missed}" in out and f"dropped at source {dropped}" in out
    assert ("complete: yes" in out) == (code == 0)


def test_the_exit_note_says_what_the_telemetry_did_not_deliver() -> None:
    from hilgate.rig.summary import delivery_note

    assert delivery_note({"telemetry": {"complete": True}, "event_write_errors": 0}) == ""
    note = delivery_note({"telemetry": {"complete": False, "samples_unconfirmed": 40, "samples_missed_by_clients": 2,
                                        "samples_not_published": 1, "events_unconfirmed": 3, "peers_without_ack": 0},
                          "event_write_errors": 2})
    assert note == ("telemetry NOT complete: 43 samples not delivered (40 unconfirmed, 2 missed by clients, 1 not "
                    "published); 3 events not delivered; 2 events could not be written to events.jsonl")
