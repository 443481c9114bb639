"""Viewer layer, MCAP export: `write_run_mcap(run_dir)` writes run_dir/run.mcap from a finished run directory
(record.json + record.bin, and events.jsonl, frames.log, summary.json when present) for Foxglove and any
MCAP reader. It runs after the run, never inside the cycle, and never changes the run's other files.

Channels and schemas: hilgate.viz_messages. Time: every message's log time and publish time is the run's
own clock in nanoseconds (the record's `time_s`, the frame log's timestamps, the events' `time_s`, or for
an event without one the time of the record row of its cycle): simulated time from the start of the run
in lockstep, the executive's monotonic seconds in realtime. A viewer therefore shows 1970-01-01 plus the
run's seconds. Messages are written in log-time order (frames within a 50 000-frame reorder window).
"""

from __future__ import annotations

import argparse
import heapq
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hilgate.records import load_run
from hilgate.runview import RunDirectory, RunDirectoryError, iter_frame_log, read_events

if TYPE_CHECKING:  # the encoders are imported by the export: the command line imports this module for its options
    from hilgate.viz_messages import RunEncoder

DEFAULT_SCENE_RATE_HZ = 50.0
FRAME_REORDER_WINDOW = 50_000  # frames.log is drained in batches per bus: order restored within this window
Message = tuple[int, str, bytes]  # log time ns, topic, payload


@dataclass
class McapExport:
    """What `export_run_mcap` wrote: messages per topic, frame-log lines that were not frames, notes."""

    path: Path
    rows: int = 0
    messages: dict[str, int] = field(default_factory=dict)
    frame_lines: int = 0
    frame_lines_skipped: int = 0
    events: int = 0
    notes: list[str] = field(default_factory=list)


def write_run_mcap(run_dir: str | Path, *, out: str | Path | None = None, scene: bool = True,
                   scene_rate_hz: float = DEFAULT_SCENE_RATE_HZ, frames: bool = True) -> Path:
    """Write run_dir/run.mcap (or `out`) and return its path; see `export_run_mcap`."""
    return export_run_mcap(run_dir, out=out, scene=scene, scene_rate_hz=scene_rate_hz, frames=frames).path


def export_run_mcap(run_dir: str | Path, *, out: str | Path | None = None, scene: bool = True,
                    scene_rate_hz: float = DEFAULT_SCENE_RATE_HZ, frames: bool = True,
                    block_rows: int = 2048) -> McapExport:
    """Write the MCAP file of a run directory (sim, run, or `hilgate record`).

    Columns that a record lacks leave their channels out; a missing events.jsonl or frames.log leaves those
    channels empty (the summary's faults stand in for a missing events.jsonl); `frames=False` leaves the
    /can/frames channel out. The file is written beside
    and renamed into place when complete. Raises RunDirectoryError when there is no run record.
    """
    from mcap.writer import CompressionType, Writer

    from hilgate.scene import scene_for_run
    from hilgate.viz_messages import CAN_TOPIC, RunEncoder

    rd = RunDirectory.open(run_dir)
    if rd.header is None or not (rd.path / "record.bin").exists():
        raise RunDirectoryError(f"{rd.path}: no run record (record.json + record.bin) to export")
    try:
        rec = load_run(rd.path)
    except (ValueError, KeyError, TypeError) as err:
        raise RunDirectoryError(f"{rd.path}: the run record cannot be read: {err}") from err
    rmap = rd.record_map()
    builder = None
    result = McapExport(path=Path(out) if out is not None else rd.path / "run.mcap")
    if scene:
        builder, note = scene_for_run(rd.info, rd.header)
        if note:
            result.notes.append(f"scene: {note}")
    enc = RunEncoder(rmap, scene=builder)
    rate = rd.info.rate_hz or 2000.0
    scene_every = max(1, round(rate / scene_rate_hz)) if scene_rate_hz > 0 else 0
    rows = rec.rows
    result.rows = len(rows)
    events = read_events(rd.path / "events.jsonl") if (rd.path / "events.jsonl").exists() else None
    if events is None and rd.summary:
        events = [{"type": "fault", **f} for f in rd.summary.get("faults", []) if isinstance(f, dict)]
        result.notes.append("events: no events.jsonl; the summary's faults only")
    frame_path = rd.path / "frames.log"
    if frames and not frame_path.exists():
        result.notes.append("frames: no frames.log (the run did not log its frames)")

    tmp = result.path.with_name(result.path.name + ".part")
    with tmp.open("wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library="hilgate")
        ids: dict[str, int] = {}
        for spec in enc.channels():
            if spec.topic == CAN_TOPIC and not frames:  # left out: no channel, not an empty one
                continue
            sid = w.register_schema(name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data)
            ids[spec.topic] = w.register_channel(topic=spec.topic, message_encoding=spec.message_encoding,
                                                 schema_id=sid)
        streams: list[Iterator[Message]] = [_row_messages(enc, rmap, rows, block_rows, scene_every)]
        if events:
            streams.append(_event_messages(enc, events, rows, result))
        if frames and frame_path.exists():
            streams.append(_frame_messages(frame_path, result))
        seq: dict[str, int] = dict.fromkeys(ids, 0)
        for t_ns, topic, payload in heapq.merge(*streams, key=lambda m: m[0]):
            seq[topic] += 1
            w.add_message(channel_id=ids[topic], log_time=t_ns, publish_time=t_ns, data=payload,
                          sequence=seq[topic])
        result.messages = {t: n for t, n in seq.items()}
        first = int(np.round(rows["time_s"][0] * 1e9)) if len(rows) and "time_s" in rmap.names else 0
        w.add_metadata("hilgate.run", _metadata(rd, result, scene_every))
        for name in ("record.json", "summary.json"):
            p = rd.path / name
            if p.exists():
                w.add_attachment(create_time=0, log_time=first, name=name, media_type="application/json",
                                 data=p.read_bytes())
        w.finish()
    os.replace(tmp, result.path)
    return result


def _metadata(rd: RunDirectory, result: McapExport, scene_every: int) -> dict[str, str]:
    info = rd.info
    meta = {"kind": info.kind, "rig": info.rig, "platform": str(info.platform), "controller": str(info.controller),
            "seed": str(info.seed), "rate_hz": str(info.rate_hz), "source": info.source,
            "axis_names": ", ".join(info.axis_names), "rows": str(result.rows),
            "time_base": "log and publish times: the run's clock (record time_s), ns; simulated time in lockstep",
            "scene_every_rows": str(scene_every), "torque_limit_nm": str(info.torque_limit_nm),
            "torque_limit_source": info.torque_limit_source,
            "motor_scale_rad_per_m": str(info.motor_scale_rad_per_m)}
    if result.notes:
        meta["notes"] = "; ".join(result.notes)
    return meta


def _row_messages(enc: RunEncoder, rmap: Any, rows: np.ndarray, block_rows: int,
                  scene_every: int) -> Iterator[Message]:
    for start in range(0, len(rows), block_rows):
        b = rmap.block(rows[start:start + block_rows])
        for i in range(b.n):
            t = int(b.time_ns[i])
            scene = scene_every > 0 and (start + i) % scene_every == 0
            for topic, payload in enc.encode_row(b, i, with_scene=scene):
                yield t, topic, payload


def _event_messages(enc: RunEncoder, events: list[dict[str, Any]], rows: np.ndarray,
                    result: McapExport) -> Iterator[Message]:
    names = rows.dtype.names or ()
    cycles = np.asarray(rows["cycle"]) if "cycle" in names else None
    times = np.asarray(rows["time_s"]) if "time_s" in names else None
    timed: list[tuple[int, int, dict[str, Any]]] = []
    for n, ev in enumerate(events):
        t = ev.get("time_s")
        if not isinstance(t, (int, float)) and cycles is not None and times is not None and len(cycles):
            c = ev.get("cycle")
            j = int(np.searchsorted(cycles, c, side="right")) - 1 if isinstance(c, int) else 0
            t = float(times[max(j, 0)])
        timed.append((int(round(float(t) * 1e9)) if isinstance(t, (int, float)) else 0, n, ev))
    timed.sort(key=lambda x: (x[0], x[1]))
    result.events = len(timed)
    for t_ns, _n, ev in timed:
        for topic, payload in enc.encode_event(ev, t_ns):
            yield t_ns, topic, payload


def _frame_messages(path: Path, result: McapExport) -> Iterator[Message]:
    from hilgate.viz_messages import CAN_TOPIC, RunEncoder

    heap: list[tuple[int, int, bytes]] = []
    encode = RunEncoder.encode_frame
    for i, fr in iter_frame_log(path):
        result.frame_lines = i + 1
        if fr is None:
            result.frame_lines_skipped += 1
            continue
        heapq.heappush(heap, (round(fr.timestamp_s * 1e9), i, encode(fr)))
        if len(heap) > FRAME_REORDER_WINDOW:
            t, _i, payload = heapq.heappop(heap)
            yield t, CAN_TOPIC, payload
    while heap:
        t, _i, payload = heapq.heappop(heap)
        yield t, CAN_TOPIC, payload
    if result.frame_lines_skipped:
        result.notes.append(f"frames: {result.frame_lines_skipped} line(s) of frames.log are not frames")


# -- command line --------------------------------------------------------------------------------------------
def add_mcap_options(parser: argparse.ArgumentParser) -> None:
    """`--mcap` for `hilgate sim` / `hilgate run`: write run.mcap into the output directory after the run."""
    parser.add_argument("--mcap", action="store_true",
                        help="after the run, write run.mcap (Foxglove / MCAP) into the output directory")


@dataclass(frozen=True)
class McapOptions:
    scene: bool = True
    scene_rate_hz: float = DEFAULT_SCENE_RATE_HZ

    def write(self, run_dir: str | Path) -> Path:
        """Export `run_dir` (after the run: its record, events and frame log are closed)."""
        return write_run_mcap(run_dir, scene=self.scene, scene_rate_hz=self.scene_rate_hz)


def mcap_options_from_args(args: argparse.Namespace) -> McapOptions | None:
    """The export asked for by `--mcap`, or None."""
    return McapOptions() if getattr(args, "mcap", False) else None


def _run_dirs(path: Path) -> list[Path]:
    """The run directories of DIR: itself (record.json), a comparison's runs (compare.json: its
    subdirectories) or a fault campaign's (faults.json: runs/*); nothing else is searched."""
    if (path / "record.json").exists():
        return [path]
    if (path / "compare.json").exists():
        parent = path
    elif (path / "faults.json").exists():
        parent = path / "runs"
    else:
        return []
    return sorted(p for p in parent.iterdir() if (p / "record.json").exists()) if parent.is_dir() else []


def _cmd_mcap(args: argparse.Namespace) -> int:
    from hilgate.viz_messages import CAN_TOPIC

    path = Path(args.dir)
    dirs = _run_dirs(path)
    if not dirs:
        raise RunDirectoryError(f"{path}: not a run directory (no record.json), nor a compare or faults directory "
                                "with run directories")
    if args.out and len(dirs) > 1:
        raise RunDirectoryError(f"{path}: --out names one file but {len(dirs)} run directories were found")
    for d in dirs:
        res = export_run_mcap(d, out=args.out, scene=not args.no_scene, scene_rate_hz=args.scene_rate,
                              frames=not args.no_frames)
        size = res.path.stat().st_size
        print(f"wrote {res.path} ({size / 1e6:.1f} MB): {res.rows} rows, "
              f"{sum(res.messages.values())} messages on {sum(1 for n in res.messages.values() if n)} channels"
              + (f" ({res.messages.get(CAN_TOPIC, 0)} CAN frames)" if res.messages.get(CAN_TOPIC) else ""))
        for note in res.notes:
            print(f"  note: {note}")
    return 0


def register(subparsers: Any) -> None:
    """Add `hilgate mcap DIR`: export a run directory (or each run directory inside DIR) to run.mcap."""
    p = subparsers.add_parser("mcap", help="write run.mcap (Foxglove / MCAP) from a run directory",
                              description="Write DIR/run.mcap from a run directory (record, events, frame log); "
                              "for a compare or faults directory, one file in each of its run directories.")
    p.add_argument("dir", help="run directory (hilgate sim/run/record --out), or a compare / faults directory")
    p.add_argument("--out", help="output file (default: DIR/run.mcap)")
    p.add_argument("--no-frames", action="store_true", help="leave the CAN frames out")
    p.add_argument("--no-scene", action="store_true", help="leave the 3D scene out")
    p.add_argument("--scene-rate", type=float, default=DEFAULT_SCENE_RATE_HZ,
                   help=f"scene updates per second of run time (default {DEFAULT_SCENE_RATE_HZ:g})")
    p.set_defaults(func=_cmd_mcap)


__all__ = ["McapExport", "McapOptions", "add_mcap_options", "export_run_mcap", "mcap_options_from_args",
           "register", "write_run_mcap"]
