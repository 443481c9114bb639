"""Viewer layer, live view: an executive hook serving a running gateway's record rows, events and a 3D scene
over the Foxglove WebSocket protocol (foxglove-sdk's server, loopback by default); never blocks, allocates a
buffer or raises inside the cycle, and never writes anything of the run.

Inside the cycle (`on_cycle`, after the run record's hook): every `decimation`-th cycle, one byte copy of
the row the record has just committed into a preallocated ring (hilgate.telemetry.SampleRing; a full ring
drops the sample and counts it); new executive events and faults are queued by reference in a bounded
deque (a full deque counts the loss). A publisher thread wakes every `poll_s`, decodes the rows with
hilgate.runview, encodes them with hilgate.viz_messages only for the channels a client subscribed to, and
logs them with the row's time (the run's clock, ns) as log time. The channels are those of run.mcap
(hilgate.mcap_export) except /can/frames: the hook sees the executive, not the bus (the frame log is
written by the recorder). The scene (foxglove.SceneUpdate) is sent at most `scene_rate_hz` times per second
of run time.

The foxglove-sdk server speaks the protocol's current subprotocol name, `foxglove.sdk.v1` (formerly
`foxglove.websocket.v1`; the frames are the same: JSON text operations, binary messageData = opcode 1,
subscription id u32, log time u64, payload, little-endian).
"""

from __future__ import annotations

import argparse
import collections
import logging
import sys
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from hilgate.errors import ConfigError, TransportError
from hilgate.runview import RecordMap, run_info

if TYPE_CHECKING:
    from hilgate.executive import Executive, Fault
    from hilgate.records import RecordWriter
    from hilgate.scene import SceneBuilder

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765  # Foxglove's default WebSocket port
DEFAULT_RATE_HZ = 100.0
DEFAULT_SCENE_RATE_HZ = 30.0


class FoxgloveLiveView:
    """Executive hook: a Foxglove WebSocket server showing the run as it happens.

    Inputs: `on_cycle(k, now_s, ex)` (inside the cycle: copies one row, never blocks, never raises),
    `on_fault(fault)` (queues it). Output: the channels of hilgate.viz_messages on ws://host:port, from
    one publisher thread. `close()` publishes what is left in the ring and the event queue, then stops the
    server (bounded by `close_timeout_s`); safe to call twice.

    `record` is the run record's writer of a hook that runs before this one: each sample is a copy of the
    row it committed last (`RecordWriter.last_row`). `header_extra` adds to the record's header what the
    viewers read from it (axis_names, screw_lead_m, torque_limit_nm, tool_offset_m: see runview.run_info).
    Counters: samples_accepted, samples_dropped (ring full), samples_published, samples_unwatched (no
    subscriber: not encoded), messages_logged, events_queued, events_dropped, events_published, errors, pumps (the
    publisher thread's passes).

    Raises ConfigError (bad rates, a ring of < 1 row, a record layout the ring cannot hold) and TransportError
    (the server cannot listen, e.g. the port is taken).
    """

    split_name = "foxglove"  # the executive times this hook on its own (stats.split_ns["foxglove"])

    def __init__(self, *, record: RecordWriter, scene: SceneBuilder | None = None,
                 header_extra: dict[str, Any] | None = None, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 rate_hz: float = DEFAULT_RATE_HZ, scene_rate_hz: float = DEFAULT_SCENE_RATE_HZ,
                 queue: int = 4096, event_capacity: int = 1024, poll_s: float = 0.02,
                 close_timeout_s: float = 2.0, name: str = "hilgate") -> None:
        import foxglove

        # imported when a live view is made: the command line imports this module for its options
        from hilgate.telemetry import SampleLayout, SampleRing
        from hilgate.viz_messages import CAN_TOPIC, SCENE_TOPIC, RunEncoder

        self._scene_topic = SCENE_TOPIC
        if rate_hz <= 0.0 or scene_rate_hz < 0.0:
            raise ConfigError(f"foxglove live view: rate_hz (={rate_hz}) must be > 0 and scene_rate_hz "
                              f"(={scene_rate_hz}) >= 0")
        self.layout = SampleLayout.from_fields(record.fields)
        if record.dtype != self.layout.dtype:
            raise ConfigError(f"foxglove live view: the run record's layout {record.dtype} is not packed "
                              "little-endian")
        header = {**record.header, **(header_extra or {})}
        self.info = run_info(header)
        self.rmap = RecordMap(self.info, list(self.layout.fields))
        self.encoder = RunEncoder(self.rmap, scene=scene)
        record_rate = self.info.rate_hz or 2000.0
        self.decimation = max(1, round(record_rate / rate_hz))
        self.scene_every_cycles = max(1, round(record_rate / scene_rate_hz)) if scene_rate_hz > 0 else 0
        self.ring = SampleRing(self.layout, int(queue))
        self._ring_bytes = self.ring.rows.view(np.uint8).reshape(self.ring.capacity, self.layout.row_bytes)
        self._last_row = record.last_row
        self.poll_s = poll_s
        self.close_timeout_s = close_timeout_s
        self._event_capacity = event_capacity
        self._events: collections.deque[tuple[float, dict[str, Any]]] = collections.deque()
        self.samples_accepted = self.samples_dropped = self.samples_published = self.samples_unwatched = 0
        self.messages_logged = self.events_queued = self.events_dropped = self.events_published = 0
        self.errors = 0
        self.pumps = 0  # the publisher thread's passes over the queues (its first one comes right after the start)
        self._ex_events_seen = 0
        self._now_s = 0.0
        self._last_scene_slot = -1
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context)
        except Exception as err:  # the SDK raises its own error types (port in use, bad address)
            raise TransportError(f"foxglove live view: cannot listen on {host}:{port}: {err}") from err
        self.host = host
        self.port = int(self.server.port)
        self.channels: dict[str, Any] = {}
        for spec in self.encoder.channels():
            if spec.topic == CAN_TOPIC:
                continue
            schema = foxglove.Schema(name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data)
            self.channels[spec.topic] = foxglove.Channel(spec.topic, schema=schema,
                                                         message_encoding=spec.message_encoding,
                                                         context=self.context)
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="foxglove-live", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    # -- Hooks protocol (inside the cycle) -----------------------------------------------------------------
    def on_cycle(self, k: int, now_s: float, ex: Executive) -> None:
        """Copy cycle k's record row into the ring (every `decimation`-th cycle); queue new executive events."""
        try:
            self._now_s = now_s
            evs = ex.events
            n = len(evs)
            if n != self._ex_events_seen:
                for i in range(self._ex_events_seen, n):
                    self._queue_event(now_s, evs[i])
                self._ex_events_seen = n
            if k % self.decimation:
                return
            ring = self.ring
            slot = ring.reserve()
            if slot < 0:
                self.samples_dropped += 1
                return
            self._ring_bytes[slot] = self._last_row()
            ring.commit(k)
            self.samples_accepted += 1
        except Exception:  # the hot path never raises: counted
            self.errors += 1

    def on_fault(self, fault: Fault) -> None:
        """Queue a fault for /events (never blocks; a full queue counts the loss)."""
        self._queue_event(fault.time_s, {"type": "fault", **fault.as_dict()})

    def _queue_event(self, now_s: float, ev: dict[str, Any]) -> None:
        if len(self._events) >= self._event_capacity:
            self.events_dropped += 1
            return
        self._events.append((now_s, ev))
        self.events_queued += 1

    # -- publisher thread ------------------------------------------------------------------------------------
    def has_subscribers(self, topic: str) -> bool:
        ch = self.channels.get(topic)
        return bool(ch is not None and ch.has_sinks())

    def _watched(self) -> set[str]:
        return {t for t, ch in self.channels.items() if ch.has_sinks()}

    def _log(self, topic: str, payload: bytes, t_ns: int) -> None:
        try:
            self.channels[topic].log(payload, log_time=t_ns)
            self.messages_logged += 1
        except Exception as err:  # a closed channel or a stopped server: counted, the thread carries on
            self.errors += 1
            if self.errors <= 3:
                log.warning("foxglove live view: log on %s failed: %s", topic, err)

    def _publish_events(self) -> bool:
        q = self._events
        did = False
        while q:
            now_s, ev = q.popleft()
            did = True
            t = ev.get("time_s")
            t_ns = round(float(t if isinstance(t, (int, float)) else now_s) * 1e9)
            ev = {"type": ev.get("event", "event"), **ev} if "type" not in ev else ev
            for topic, payload in self.encoder.encode_event(ev, t_ns):
                self._log(topic, payload, t_ns)
            self.events_published += 1
        return did

    def _publish_rows(self) -> bool:
        got = self.ring.take(self.ring.capacity, self.decimation)
        if got is None:
            return False
        _first, n, data = got
        watched = self._watched()
        if not watched:
            self.samples_unwatched += n
            return True
        rows = np.frombuffer(data, dtype=self.layout.dtype, count=n)
        b = self.rmap.block(rows)
        every = self.scene_every_cycles
        for i in range(b.n):
            scene = False
            if every and self._scene_topic in watched:
                slot = int(b.cycle[i]) // every
                if slot != self._last_scene_slot:
                    self._last_scene_slot = slot
                    scene = True
            t_ns = int(b.time_ns[i])
            for topic, payload in self.encoder.encode_row(b, i, with_scene=scene, topics=watched):
                self._log(topic, payload, t_ns)
            time.sleep(0)  # offer the GIL to the cycle between rows (a row takes ~0.3-1 ms to encode)
        self.samples_published += n
        return True

    def _pump(self) -> bool:
        did = self._publish_events()
        while self._publish_rows():
            did = True
        return did

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                self._pump()
                self.pumps += 1
                self._stop.wait(self.poll_s)
            self._pump()
        except Exception:  # pragma: no cover - a bug here must be loud and must not hang close()
            self.errors += 1
            log.exception("foxglove live view: publisher thread failed")

    # -- shutdown ----------------------------------------------------------------------------------------------
    def counters(self) -> dict[str, int]:
        return {"samples_accepted": self.samples_accepted, "samples_dropped": self.samples_dropped,
                "samples_published": self.samples_published, "samples_unwatched": self.samples_unwatched,
                "messages_logged": self.messages_logged, "events_queued": self.events_queued,
                "events_dropped": self.events_dropped, "events_published": self.events_published,
                "errors": self.errors, "ring_pending": self.ring.pending(), "pumps": self.pumps}

    def close(self) -> None:
        """Publish what is pending, then stop the server. Bounded by close_timeout_s; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._thread.join(self.close_timeout_s)
        if self._thread.is_alive():
            log.warning("foxglove live view: publisher thread still busy after %.1f s; stopping the server",
                        self.close_timeout_s)
        for ch in self.channels.values():
            try:
                ch.close()
            except Exception:  # already closed with the server
                self.errors += 1
        self.server.stop()

    def __enter__(self) -> FoxgloveLiveView:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


# -- construction from a rig and from the command line ---------------------------------------------------------
def header_extra_for_rig(rig: Any, task: Any | None = None) -> dict[str, Any]:
    """What the viewers read of a record header (as the gateway writes it, `hilgate.rig.gateway`): the
    machine's header (kind, robot, torque limit, the delta-gough's screw lead and tool offset) and the axis
    names."""
    from hilgate.rig.load import machine_of

    extra: dict[str, Any] = {"axis_names": [a.name for a in rig.axes], "kind": rig.rig.kind,
                             "robot": str(rig.resolve(rig.rig.robot))}
    if task is not None:
        extra.update(machine_of(rig).record_header(rig, task))
    return extra


def live_view_from_rig(rig: Any, record: RecordWriter, *, task: Any | None = None, host: str = "127.0.0.1",
                       port: int = DEFAULT_PORT, rate_hz: float = DEFAULT_RATE_HZ,
                       scene_rate_hz: float = DEFAULT_SCENE_RATE_HZ, scene: bool = True) -> FoxgloveLiveView:
    """The live view of a rig's run (its robot description for the scene). Raises ConfigError, TransportError."""
    from hilgate.scene import scene_for_rig

    builder = scene_for_rig(rig) if scene else None
    return FoxgloveLiveView(record=record, scene=builder, header_extra=header_extra_for_rig(rig, task), host=host,
                            port=port, rate_hz=rate_hz, scene_rate_hz=scene_rate_hz, name=f"hilgate {rig.rig.name}")


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "127.0.0.1", text
    try:
        p = int(port)
    except ValueError as err:
        raise ConfigError(f"--foxglove {text!r}: expected [HOST:]PORT, e.g. 8765 or 127.0.0.1:8765") from err
    if not 0 <= p <= 65535:
        raise ConfigError(f"--foxglove port (={p}) must be in [0...65535]")
    return host or "127.0.0.1", p


def add_live_options(parser: argparse.ArgumentParser) -> None:
    """`--foxglove [[HOST:]PORT]`, `--foxglove-rate HZ`, `--foxglove-scene-rate HZ` for `hilgate sim` / `run`."""
    parser.add_argument("--foxglove", nargs="?", const=f"127.0.0.1:{DEFAULT_PORT}", metavar="[HOST:]PORT",
                        help=f"serve the run live to Foxglove over WebSocket (default 127.0.0.1:{DEFAULT_PORT}; "
                        "loopback unless a host is given)")
    parser.add_argument("--foxglove-rate", type=float, default=DEFAULT_RATE_HZ, metavar="HZ",
                        help=f"live samples per second of run time (default {DEFAULT_RATE_HZ:g})")
    parser.add_argument("--foxglove-scene-rate", type=float, default=DEFAULT_SCENE_RATE_HZ, metavar="HZ",
                        help=f"3D scene updates per second of run time (default {DEFAULT_SCENE_RATE_HZ:g}; 0: none)")


def live_view_from_args(args: argparse.Namespace, *, rig: Any, record: RecordWriter,
                        task: Any | None = None) -> FoxgloveLiveView | None:
    """The live view asked for by `--foxglove`, or None. Raises ConfigError, TransportError."""
    spec = getattr(args, "foxglove", None)
    if not spec:
        return None
    host, port = _host_port(str(spec))
    view = live_view_from_rig(rig, record, task=task, host=host, port=port,
                              rate_hz=float(getattr(args, "foxglove_rate", DEFAULT_RATE_HZ)),
                              scene_rate_hz=float(getattr(args, "foxglove_scene_rate", DEFAULT_SCENE_RATE_HZ)))
    print(f"foxglove live view on {view.url} (Foxglove: Open connection -> Foxglove WebSocket)", file=sys.stderr)
    return view


__all__ = ["DEFAULT_PORT", "FoxgloveLiveView", "add_live_options", "header_extra_for_rig", "live_view_from_args",
           "live_view_from_rig"]
