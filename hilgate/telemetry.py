"""Telemetry layer: a rig's samples, status and events on Zenoh; never blocks or raises inside the cycle.

The executive calls `TelemetryPublisher.on_cycle` once per cycle (the `Hooks` protocol). It copies one
sample into a preallocated ring of packed rows and returns: no Zenoh call, no lock, no wait, no buffer
allocated (only CPython's own small objects; a new entry in `Executive.events`, rare, is queued by
reference). A publisher thread empties the ring in batches and sends everything else. When the ring
is full the sample is dropped and counted; the count is in every status, stats message and batch
header, so a loss is never silent.

Zenoh: peer mode by default, multicast scouting always off, one explicit endpoint (`open_session`).

Key space (`<rig>` is the rig name of the rig file, `[rig] name`)
-----------------------------------------------------------------
=============================  ===========================  ==========================================
key                            payload                      QoS
=============================  ===========================  ==========================================
hilgate/<rig>/samples          binary batch (below)         RELIABLE, BLOCK, priority DATA
hilgate/<rig>/layout           JSON "layout"                RELIABLE, BLOCK; at start and every 10th status
hilgate/<rig>/status           JSON "status"                DROP, priority DATA_HIGH; every
                                                            `status_period_s` of cycle time (0.1 s)
                                                            and at least every `idle_status_s` of wall time
hilgate/<rig>/stats            JSON "stats"                 DROP, priority DATA_HIGH; with each status
hilgate/<rig>/events           JSON "phase" | "fault" |     RELIABLE, BLOCK, priority INTERACTIVE_HIGH;
                               <executive event kind> |     sent in order, numbered (`seq`)
                               "event" | "events-dropped"
hilgate/<rig>/query/status     JSON "query-status"          queryable
hilgate/<rig>/query/layout     JSON "layout"                queryable
=============================  ===========================  ==========================================

Samples are sent with congestion control BLOCK so that a slow subscriber slows the publisher thread,
the ring fills and the loss is counted at the source (a DROP publisher would lose batches inside Zenoh
without anyone knowing). A peer blocked for longer than `block_timeout_s` (1 s) has its link closed by
Zenoh (`transport/link/tx/queue/congestion_control/block/wait_before_close`; a connecting peer then
reconnects), which bounds `close()` against a stalled peer to about close_timeout_s + block_timeout_s
+ 1 s of Zenoh's own link teardown.

JSON payloads (UTF-8, encoding application/json). Every one has ``"v": 1`` (payload version),
``"type"`` and ``"rig"``; readers ignore keys they do not know.

- layout: ``{"v":1, "type":"layout", "rig", "layout_hash": "<16 hex>", "fields": [[name, dtype,
  [shape...]], ...], "row_bytes", "byteorder": "little", "decimation", "batch", "phase_codes":
  ["unconfigured", ...], "config_digest", "meta": {...}, "header": {"magic": "HGTS", "version": 1,
  "struct": "<4sBBH8sqIIIIQ", "bytes": 48}}``
- status: ``{"v":1, "type":"status", "rig", "seq", "cycle", "time_s", "phase", "k_motion",
  "drives": [{"name", "node", "state": "OPERATION_ENABLED", "error_code": 0}, ...],
  "cycle_stats": {"window_cycles", "compute_us": {"median", "p99", "max"}, "lateness_us": {...},
  "overruns", "cycles"} (quantiles of the last non-empty window of cycles between two statuses),
  "telemetry": {counters, below}, "faults": n, "last_fault": fault | null,
  "master": {the master's counters}, "config_digest"}``
- stats: ``{"v":1, "type":"stats", "rig", "seq", "cycle", "time_s", "window": {"from_cycle",
  "to_cycle", "cycles", "compute_us", "lateness_us", "period_us", "telemetry_us": {"min",
  "median", "p99", "max"}}, "total": {"cycles", "overruns"}, "telemetry": {counters}}``
- events: ``{"v":1, "type", "rig", "seq", ...}``: "fault" carries `Fault.as_dict()` (cycle, time_s,
  source, cause, node, code); the executive's own events (`Executive.events`, keyed "event" →
  "type": "phase" with "phase", "emcy"/"heartbeat"/"boot-up"/"nmt"/"state" with "node" and
  "detail", "stop-timeout"; "cycle" and "time_s" as the executive wrote them) keep their keys; `event(dict)`
  publishes the dict with its "type" (default "event"); "events-dropped" carries "count", the total
  of events refused because the event queue was full.
- query-status: ``{"v":1, "type":"query-status", "rig", "phase", "cycle", "drives", "last_fault",
  "faults", "config_digest", "layout_hash", "telemetry"}``.

Telemetry counters: samples_accepted, samples_dropped (ring full), samples_published,
batches_published, fill_errors, events_queued, events_dropped (event queue full), events_published,
publish_errors, ring_pending (samples waiting in the ring).

Binary sample batch (``hilgate/<rig>/samples``), little-endian
------------------------------------------------------------------
======  ====  =============  ==============================================================
offset  size  field          meaning
======  ====  =============  ==============================================================
0       4     magic          b"HGTS"
4       1     version        1
5       1     flags          bit 0: last batch of the publisher (sent by close(); may hold 0 rows)
6       2     header_bytes   48 (rows start here; a later version may append header fields)
8       8     layout_hash    first 8 bytes of SHA-256 of the canonical layout (see `SampleLayout`)
16      8     first_cycle    int64: executive cycle k of the first row
24      4     count          uint32: rows in the batch
28      4     stride         uint32: cycles between consecutive rows (= decimation)
32      4     row_bytes      uint32: bytes per row (the layout's itemsize)
36      4     seq            uint32: batch number from 0, wraps
40      8     dropped        uint64: samples dropped at the source so far (ring full)
48      ...   rows           count x row_bytes: numpy structured rows of the layout, packed
                             (no padding), every field little-endian
======  ====  =============  ==============================================================

The rows of a batch are contiguous: row i is cycle ``first_cycle + i * stride``. A dropped sample
ends the batch it would have belonged to, so gaps are visible between batches, never inside one.
`decode_batch` checks magic, version, hash and sizes and returns a `SampleBatch`.
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import json
import logging
import struct
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hilgate.errors import ConfigError, ProtocolError
from hilgate.executive import Fault, Phase
from hilgate.records import FieldSpec, make_dtype

if TYPE_CHECKING:
    import zenoh

    from hilgate.config import Rig, TelemetrySection
    from hilgate.executive import Executive
    from hilgate.records import RecordWriter

log = logging.getLogger(__name__)

PAYLOAD_VERSION = 1
BATCH_MAGIC = b"HGTS"
BATCH_VERSION = 1
BATCH_HEADER = struct.Struct("<4sBBH8sqIIIIQ")  # 48 bytes, see the module docstring
FLAG_LAST = 0x01
PHASE_CODES: tuple[str, ...] = tuple(p.value for p in Phase)  # the "phase" column: index into this
_PHASE_CODE = {p: i for i, p in enumerate(Phase)}

Fill = Callable[[dict[str, np.ndarray], int, "Executive"], None]


# -- key space -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Keys:
    """The key expressions of one rig (see the module docstring)."""

    rig: str

    @property
    def root(self) -> str:
        return f"hilgate/{self.rig}"

    @property
    def samples(self) -> str:
        return f"{self.root}/samples"

    @property
    def layout(self) -> str:
        return f"{self.root}/layout"

    @property
    def status(self) -> str:
        return f"{self.root}/status"

    @property
    def events(self) -> str:
        return f"{self.root}/events"

    @property
    def stats(self) -> str:
        return f"{self.root}/stats"

    @property
    def query_status(self) -> str:
        return f"{self.root}/query/status"

    @property
    def query_layout(self) -> str:
        return f"{self.root}/query/layout"


def keys_for(rig: str) -> Keys:
    """Key expressions of rig `rig`. Raises ConfigError if the name cannot be one chunk of a key."""
    if not rig or any(c in rig for c in "/*$?#") or rig != rig.strip():
        raise ConfigError(f"rig name {rig!r} cannot be a Zenoh key chunk (non-empty, no '/', '*', '$', '?', "
                          "'#', no leading/trailing spaces)")
    return Keys(rig)


# -- binary layout (pure codec) ------------------------------------------------------------------------
@dataclass(frozen=True)
class SampleLayout:
    """The row layout of sample batches: the run record's FieldSpec list, packed, little-endian.

    `layout_hash` = SHA-256 of the canonical JSON ``{"byteorder":"<","fields":[[name,dtype,[shape]],...]}``
    (sorted keys, no spaces), first 8 bytes. `dtype` is the wire dtype (little-endian, no padding).
    """

    fields: tuple[FieldSpec, ...]
    dtype: np.dtype
    layout_hash: bytes

    @classmethod
    def from_fields(cls, fields: Iterable[FieldSpec]) -> SampleLayout:
        """Raises ConfigError for an empty list, a repeated name, a bad dtype or shape."""
        specs: list[FieldSpec] = []
        for f in fields:
            try:
                name, dt, shape = f
            except (TypeError, ValueError) as err:
                raise ConfigError(f"telemetry field {f!r}: expected (name, dtype, shape)") from err
            shape_t = tuple(int(s) for s in shape)
            if not isinstance(name, str) or not name:
                raise ConfigError(f"telemetry field {f!r}: name must be a non-empty string")
            if any(s <= 0 for s in shape_t):
                raise ConfigError(f"telemetry field '{name}': shape {shape_t} must have positive sizes")
            try:
                d = np.dtype(dt)
            except TypeError as err:
                raise ConfigError(f"telemetry field '{name}': dtype {dt!r} is not a numpy dtype") from err
            if d.hasobject or d.fields is not None or d.subdtype is not None:
                raise ConfigError(f"telemetry field '{name}': dtype {dt!r} must be a plain scalar dtype")
            specs.append((name, str(dt), shape_t))
        if not specs:
            raise ConfigError("telemetry needs at least one field")
        names = [s[0] for s in specs]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ConfigError(f"telemetry fields repeated: {dup}")
        dtype = make_dtype(specs).newbyteorder("<")
        return cls(tuple(specs), dtype, _layout_hash(specs))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s[0] for s in self.fields)

    @property
    def row_bytes(self) -> int:
        return int(self.dtype.itemsize)

    @property
    def hash_hex(self) -> str:
        return self.layout_hash.hex()

    def descriptor(self, rig: str, **extra: Any) -> dict[str, Any]:
        """The JSON layout descriptor published on hilgate/<rig>/layout."""
        d: dict[str, Any] = {
            "v": PAYLOAD_VERSION, "type": "layout", "rig": rig, "layout_hash": self.hash_hex,
            "fields": [[n, dt, list(s)] for n, dt, s in self.fields], "row_bytes": self.row_bytes,
            "byteorder": "little", "phase_codes": list(PHASE_CODES),
            "header": {"magic": BATCH_MAGIC.decode(), "version": BATCH_VERSION, "struct": BATCH_HEADER.format,
                       "bytes": BATCH_HEADER.size}}
        d.update(extra)
        return d

    @classmethod
    def from_descriptor(cls, desc: dict[str, Any]) -> SampleLayout:
        """Rebuild a layout from its JSON descriptor; raises ProtocolError if not one or its hash differs."""
        if desc.get("type") != "layout" or int(desc.get("v", 0)) != PAYLOAD_VERSION:
            raise ProtocolError(f"not a version-{PAYLOAD_VERSION} layout descriptor: "
                                f"type={desc.get('type')!r} v={desc.get('v')!r}")
        try:
            layout = cls.from_fields((str(n), str(dt), tuple(s)) for n, dt, s in desc["fields"])
        except (KeyError, TypeError, ValueError) as err:
            raise ProtocolError(f"layout descriptor has bad fields: {err}") from err
        if desc.get("layout_hash") != layout.hash_hex:
            raise ProtocolError(f"layout descriptor hash {desc.get('layout_hash')!r} differs from its "
                                f"fields' hash {layout.hash_hex}")
        return layout


def _layout_hash(specs: Sequence[FieldSpec]) -> bytes:
    canon = json.dumps({"byteorder": "<", "fields": [[n, dt, list(s)] for n, dt, s in specs]},
                       sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canon.encode()).digest()[:8]


@dataclass(frozen=True)
class BatchHeader:
    version: int
    flags: int
    header_bytes: int
    layout_hash: bytes
    first_cycle: int
    count: int
    stride: int
    row_bytes: int
    seq: int
    dropped: int

    @property
    def last(self) -> bool:
        return bool(self.flags & FLAG_LAST)


@dataclass(frozen=True)
class SampleBatch:
    """A decoded batch: `rows` (structured array of the layout), row i is cycle first_cycle + i·stride."""

    header: BatchHeader
    rows: np.ndarray

    @property
    def first_cycle(self) -> int:
        return self.header.first_cycle

    @property
    def count(self) -> int:
        return self.header.count

    @property
    def cycles(self) -> np.ndarray:
        h = self.header
        return h.first_cycle + h.stride * np.arange(h.count, dtype=np.int64)


def encode_batch(layout: SampleLayout, rows: bytes, *, first_cycle: int, count: int, stride: int, seq: int,
                 dropped: int, last: bool = False) -> bytes:
    """Header + rows. `rows` holds `count` packed rows of `layout`. Raises ValueError when out of range."""
    if len(rows) != count * layout.row_bytes:
        raise ValueError(f"rows: {len(rows)} bytes for {count} rows of {layout.row_bytes} bytes")
    if not 0 <= count <= 0xFFFF_FFFF or not 1 <= stride <= 0xFFFF_FFFF:
        raise ValueError(f"count (={count}) must be in [0, 2^32-1], stride (={stride}) in [1, 2^32-1]")
    if not -(1 << 63) <= first_cycle < (1 << 63):
        raise ValueError(f"first_cycle (={first_cycle}) must fit an int64")
    if dropped < 0:
        raise ValueError(f"dropped (={dropped}) must be >= 0")
    hdr = BATCH_HEADER.pack(BATCH_MAGIC, BATCH_VERSION, FLAG_LAST if last else 0, BATCH_HEADER.size,
                            layout.layout_hash, first_cycle, count, stride, layout.row_bytes,
                            seq & 0xFFFF_FFFF, min(dropped, (1 << 64) - 1))
    return hdr + rows


def decode_header(payload: bytes) -> BatchHeader:
    """Parse and check a batch header. Raises ProtocolError (bad magic, newer version, short payload)."""
    if len(payload) < BATCH_HEADER.size:
        raise ProtocolError(f"sample batch of {len(payload)} bytes is shorter than its "
                            f"{BATCH_HEADER.size}-byte header")
    magic, version, flags, hbytes, lhash, first, count, stride, row_bytes, seq, dropped = \
        BATCH_HEADER.unpack_from(payload)
    if magic != BATCH_MAGIC:
        raise ProtocolError(f"sample batch magic {magic!r} is not {BATCH_MAGIC!r}")
    if version != BATCH_VERSION:
        raise ProtocolError(f"sample batch version {version} (this decoder reads {BATCH_VERSION})")
    if hbytes < BATCH_HEADER.size or hbytes > len(payload):
        raise ProtocolError(f"sample batch header_bytes {hbytes} out of range")
    if stride < 1:
        raise ProtocolError("sample batch stride 0")
    return BatchHeader(version, flags, hbytes, lhash, first, count, stride, row_bytes, seq, dropped)


def decode_batch(payload: bytes, layout: SampleLayout) -> SampleBatch:
    """Decode a batch with `layout`. Raises ProtocolError if the header, layout hash or size differ."""
    h = decode_header(payload)
    if h.layout_hash != layout.layout_hash:
        raise ProtocolError(f"sample batch layout {h.layout_hash.hex()} is not the known layout "
                            f"{layout.hash_hex}")
    if h.row_bytes != layout.row_bytes:
        raise ProtocolError(f"sample batch row_bytes {h.row_bytes} != layout's {layout.row_bytes}")
    body = len(payload) - h.header_bytes
    if body != h.count * h.row_bytes:
        raise ProtocolError(f"sample batch carries {body} bytes of rows, header says "
                            f"{h.count} x {h.row_bytes}")
    rows = np.frombuffer(payload, dtype=layout.dtype, count=h.count, offset=h.header_bytes)
    return SampleBatch(h, rows)


# -- the ring between the cycle and the publisher thread ---------------------------------------------
class SampleRing:
    """Bounded single-producer / single-consumer ring of packed rows.

    Producer (the cycle): ``slot = reserve()`` (−1 when full), write ``cols[name][slot]``, ``commit(k)``.
    Consumer (the publisher thread): ``take(max_rows, stride)``. `cols` are strided views into the
    packed rows, so a batch is one memory copy. Under the GIL the producer's `head` store after its
    writes and the consumer's `tail` store after its copy keep the two apart without a lock.
    """

    def __init__(self, layout: SampleLayout, capacity: int) -> None:
        if capacity < 1:
            raise ConfigError(f"telemetry queue (={capacity}) must be >= 1")
        self.layout = layout
        self.capacity = capacity
        self.rows = np.zeros(capacity, dtype=layout.dtype)
        self.cols: dict[str, np.ndarray] = {name: self.rows[name] for name in layout.names}
        self.cycle = np.zeros(capacity, dtype=np.int64)
        self.head = 0  # written by the producer only
        self.tail = 0  # written by the consumer only

    # producer side (inside the cycle) ------------------------------------------------------------------
    def reserve(self) -> int:
        """The slot to fill, or −1 when the ring is full. Runs inside the cycle."""
        head = self.head
        if head - self.tail >= self.capacity:
            return -1
        return head % self.capacity

    def commit(self, cycle: int) -> None:
        """Publish the reserved slot as cycle `cycle`. Runs inside the cycle."""
        head = self.head
        self.cycle[head % self.capacity] = cycle
        self.head = head + 1

    # consumer side ---------------------------------------------------------------------------------------
    def pending(self) -> int:
        return self.head - self.tail

    def take(self, max_rows: int, stride: int) -> tuple[int, int, bytes] | None:
        """Up to `max_rows` oldest rows whose cycles step by `stride`: (first_cycle, count, packed bytes).

        The run stops before the first gap (a dropped sample). Returns None when the ring is empty.
        """
        tail = self.tail
        n = min(self.head - tail, max_rows)
        if n <= 0:
            return None
        cap = self.capacity
        i0 = tail % cap
        if i0 + n <= cap:
            cyc = self.cycle[i0:i0 + n]
        else:
            cyc = np.concatenate((self.cycle[i0:], self.cycle[:i0 + n - cap]))
        if n > 1:
            gaps = np.flatnonzero(np.diff(cyc) != stride)
            if gaps.size:
                n = int(gaps[0]) + 1
        first = int(cyc[0])
        if i0 + n <= cap:
            data = self.rows[i0:i0 + n].tobytes()
        else:
            data = self.rows[i0:].tobytes() + self.rows[:i0 + n - cap].tobytes()
        self.tail = tail + n
        return first, n, data


# -- the executive's standard sample -------------------------------------------------------------------
def executive_fields(n_axes: int) -> list[FieldSpec]:
    """The per-cycle fields `hilgate sim` records (SimRecorder), filled by the default fill."""
    n = n_axes
    return [("cycle", "i8", ()), ("time_s", "f8", ()), ("phase", "u1", ()), ("k_motion", "i8", ()),
            ("theta", "f8", (n,)), ("dtheta", "f8", (n,)), ("torque_cmd", "f8", (n,)),
            ("torque_actual", "f8", (n,)), ("statusword", "u2", (n,)), ("compute_ns", "i8", ())]


def make_executive_fill(names: Iterable[str]) -> Fill:
    """The default fill: writes the `executive_fields` present in `names` from the executive.

    Reads ex.phase, ex.k_motion, ex.torque_command (N·m passed to the master this cycle),
    ex.stats.n / ex.stats.compute_ns, ex.master.position_rad, .velocity_rad_s, .torque_actual_nm,
    .statusword — as SimRecorder does. (`cycle` and `time_s` are written by the publisher from
    on_cycle's arguments.) Other fields are left as they are (zero).
    """
    have = set(names)
    phase = "phase" in have
    k_motion = "k_motion" in have
    torque_cmd = "torque_cmd" in have
    axes = [(col, attr) for col, attr in (("theta", "position_rad"), ("dtheta", "velocity_rad_s"),
                                          ("torque_actual", "torque_actual_nm"), ("statusword", "statusword"))
            if col in have]
    compute = "compute_ns" in have
    codes = _PHASE_CODE

    def fill(cols: dict[str, np.ndarray], i: int, ex: Executive) -> None:
        if phase:
            cols["phase"][i] = codes[ex.phase]
        if k_motion:
            cols["k_motion"][i] = ex.k_motion
        if torque_cmd:
            cols["torque_cmd"][i] = ex.torque_command
        m = ex.master
        for col, attr in axes:
            cols[col][i] = getattr(m, attr)
        if compute:
            st = ex.stats
            n = st.n
            cols["compute_ns"][i] = st.compute_ns[n - 1] if n else 0

    return fill


# -- session -------------------------------------------------------------------------------------------
def zenoh_config(endpoint: str, *, listen: bool, mode: str = "peer",
                 block_timeout_s: float = 1.0) -> zenoh.Config:
    """A Zenoh configuration with multicast scouting off and exactly one endpoint (listen or connect).

    `block_timeout_s`: how long a BLOCK put may wait for a stalled peer before Zenoh closes that link.
    Raises ConfigError for an endpoint without a protocol (e.g. 'tcp/127.0.0.1:7447') or a bad mode.
    """
    import zenoh

    if "/" not in endpoint or endpoint.startswith("/"):
        raise ConfigError(f"telemetry endpoint {endpoint!r}: expected <protocol>/<address>, "
                          "e.g. tcp/127.0.0.1:7447")
    if mode not in ("peer", "client"):
        raise ConfigError(f"telemetry mode {mode!r}: expected peer or client")
    if mode == "client" and listen:
        raise ConfigError("telemetry mode 'client' cannot listen: set listen = false "
                          "(connect to a router or peer)")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("scouting/multicast/enabled", "false")
    ep = json.dumps([endpoint])
    conf.insert_json5("listen/endpoints", ep if listen else "[]")
    conf.insert_json5("connect/endpoints", "[]" if listen else ep)
    conf.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                      str(max(1000, int(block_timeout_s * 1e6))))
    return conf


def open_session(config: TelemetrySection, *, block_timeout_s: float = 1.0) -> zenoh.Session:
    """Open the gateway's Zenoh session from the rig's [telemetry] section (multicast scouting off).

    Raises ConfigError for a bad endpoint/mode, TransportError when Zenoh refuses (e.g. port in use).
    """
    return open_endpoint(config.endpoint, listen=config.listen, mode=config.mode,
                         block_timeout_s=block_timeout_s)


def open_endpoint(endpoint: str, *, listen: bool, mode: str = "peer",
                  block_timeout_s: float = 1.0) -> zenoh.Session:
    """Open a Zenoh session on one endpoint (see `zenoh_config`). Raises ConfigError, TransportError."""
    import zenoh

    from hilgate.errors import TransportError

    conf = zenoh_config(endpoint, listen=listen, mode=mode, block_timeout_s=block_timeout_s)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as err:
        how = "listen" if listen else "connect"
        raise TransportError(f"Zenoh session on {endpoint} ({how}) failed: {err}") from err


def _pct(x: np.ndarray, scale: float = 1e-3) -> dict[str, float]:
    if x.size == 0:
        return {}
    y = x.astype(np.float64) * scale
    return {"min": round(float(y.min()), 3), "median": round(float(np.median(y)), 3),
            "p99": round(float(np.percentile(y, 99)), 3), "max": round(float(y.max()), 3)}


def _dumps(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), default=str).encode()


# -- the publisher -------------------------------------------------------------------------------------
class TelemetryPublisher:
    """Executive hook publishing samples, status, statistics and events of one rig on Zenoh.

    Inputs: `on_cycle(k, now_s, ex)` (inside the cycle: copies one sample, never blocks, never raises),
    `on_fault(fault)` and `event(dict)` (queue an event; never block). Output: the key space of the
    module docstring, from one publisher thread. `close()` flushes the last partial batch and the
    queued events, sends a final status, then closes the session (bounded by `close_timeout_s` plus
    the session's `block_timeout_s` if a peer is stalled).

    What it reads of the executive `ex` (a fake for tests needs exactly these):
    - in the cycle: ``ex.events`` (list; new entries are forwarded as events) and whatever the fill
      reads (default: `make_executive_fill`);
    - from the publisher thread, for status/stats: ``ex.phase`` (Phase), ``ex.k_motion``,
      ``ex.stats`` (CycleStats: n, overruns, compute_ns, lateness_ns, period_ns, split_ns["telemetry"]),
      ``ex.faults`` (list), ``ex.master.state`` (sequence of State402), the axes' node ids and names
      (``ex.master.node_ids`` / ``.axis_names``, else ``ex.master.axes[i].node_id`` / ``.name``),
      optional ``ex.master.counters`` (dict) and the error code per axis (``ex.master.error_code``,
      else ``ex.master.last_emcy[i].error_code``, else the code of the node's last fault, else 0).
    Those reads happen while the cycle runs; they are snapshots that may be a cycle apart.

    `fields` is the run record's FieldSpec list; `fill(cols, slot, ex)` writes one sample into
    ``cols[name][slot]`` (RecordWriter's columnar convention); `cycle` and `time_s` columns, when
    present, are written from on_cycle's arguments before `fill`. A fill that raises drops the sample
    (counted in fill_errors). With `record` (the RecordWriter of a hook that runs before this one, in the
    same layout) each sample is instead a byte copy of the row it committed last.

    The constructor opens the session from `config` unless `session` is given (then close() leaves
    it open), declares the publishers and queryables and starts the thread. Raises ConfigError (bad
    fields, rig name, endpoint), TransportError (Zenoh refused the endpoint, e.g. port in use).
    """

    def __init__(self, config: TelemetrySection, rig_name: str, fields: list[FieldSpec],
                 fill: Fill | None = None, *, session: zenoh.Session | None = None, config_digest: str = "",
                 meta: dict[str, Any] | None = None, status_period_s: float = 0.1, idle_status_s: float = 1.0,
                 event_capacity: int = 1024, poll_s: float = 0.002, close_timeout_s: float = 2.0,
                 block_timeout_s: float = 1.0, record: RecordWriter | None = None) -> None:
        import zenoh

        self._z = zenoh
        self.keys = keys_for(rig_name)
        self.rig = rig_name
        self.layout = SampleLayout.from_fields(fields)
        self.decimation = int(config.decimation)
        self.batch = int(config.batch)
        if self.decimation < 1 or self.batch < 1:
            raise ConfigError(f"telemetry decimation (={self.decimation}) and batch (={self.batch}) "
                              "must be >= 1")
        self.ring = SampleRing(self.layout, int(config.queue))
        self._cols = self.ring.cols
        self._has_cycle = "cycle" in self.layout.names
        self._has_time = "time_s" in self.layout.names
        self._fill: Fill = fill if fill is not None else make_executive_fill(self.layout.names)
        if record is not None:
            # the sample is the row the run record's hook has just committed (it runs first), in the same
            # layout: one copy of its bytes instead of a second fill (checked: byte for byte the same layout)
            if record.dtype != self.layout.dtype:
                raise ConfigError(f"telemetry: the run record's layout {record.dtype} differs from the samples' "
                                  f"{self.layout.dtype}")
            ring_bytes = self.ring.rows.view(np.uint8).reshape(self.ring.capacity, self.layout.dtype.itemsize)
            last_row = record.last_row

            def copy_row(cols: dict[str, np.ndarray], slot: int, ex: Executive) -> None:
                ring_bytes[slot] = last_row()

            self._has_cycle = self._has_time = False  # the source row carries them (the same cycle's)
            self._fill = copy_row
        self.config_digest = config_digest
        self.status_period_s = status_period_s
        self.idle_status_s = idle_status_s
        self.poll_s = poll_s
        self.close_timeout_s = close_timeout_s
        self._event_capacity = event_capacity
        self._events: collections.deque[Any] = collections.deque()
        # counters (each written by one thread)
        self.samples_accepted = 0
        self.samples_dropped = 0
        self.fill_errors = 0
        self.events_queued = 0
        self.events_dropped = 0
        self.samples_published = 0
        self.batches_published = 0
        self.events_published = 0
        self.publish_errors = 0
        self.close_timed_out = False
        # cycle-side state
        self._ex: Executive | None = None
        self._k = -1
        self._now_s = 0.0
        self._ex_events_seen = 0
        self._last_fault: Fault | None = None
        self._node_codes: dict[int, int] = {}
        # publisher-thread state
        self._batch_seq = 0
        self._last_sent = False
        self._event_seq = 0
        self._status_seq = 0
        self._events_dropped_reported = 0
        self._last_status_now = -1e300
        self._last_status_wall = -1e300
        self._stats_from_n = 0
        self._last_quantiles: dict[str, Any] = {"compute_us": {}, "lateness_us": {}}
        self._last_window_cycles = 0
        self._status_snapshot: dict[str, Any] = {}
        self._layout_json = _dumps(self.layout.descriptor(
            rig_name, decimation=self.decimation, batch=self.batch, config_digest=config_digest,
            meta=dict(meta or {})))

        self._own_session = session is None
        self.session = session if session is not None else open_session(config,
                                                                         block_timeout_s=block_timeout_s)
        s = self.session
        Z = zenoh
        try:
            self._pub_samples = s.declare_publisher(self.keys.samples,
                                                    encoding=Z.Encoding.APPLICATION_OCTET_STREAM,
                                                    congestion_control=Z.CongestionControl.BLOCK,
                                                    reliability=Z.Reliability.RELIABLE,
                                                    priority=Z.Priority.DATA)
            self._pub_events = s.declare_publisher(self.keys.events, encoding=Z.Encoding.APPLICATION_JSON,
                                                   congestion_control=Z.CongestionControl.BLOCK,
                                                   reliability=Z.Reliability.RELIABLE,
                                                   priority=Z.Priority.INTERACTIVE_HIGH)
            self._pub_layout = s.declare_publisher(self.keys.layout, encoding=Z.Encoding.APPLICATION_JSON,
                                                   congestion_control=Z.CongestionControl.BLOCK,
                                                   reliability=Z.Reliability.RELIABLE)
            self._pub_status = s.declare_publisher(self.keys.status, encoding=Z.Encoding.APPLICATION_JSON,
                                                   congestion_control=Z.CongestionControl.DROP,
                                                   priority=Z.Priority.DATA_HIGH)
            self._pub_stats = s.declare_publisher(self.keys.stats, encoding=Z.Encoding.APPLICATION_JSON,
                                                  congestion_control=Z.CongestionControl.DROP,
                                                  priority=Z.Priority.DATA_HIGH)
            self._q_status = s.declare_queryable(self.keys.query_status, self._answer_status)
            self._q_layout = s.declare_queryable(self.keys.query_layout, self._answer_layout)
        except Z.ZError:
            if self._own_session:
                s.close()
            raise
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"telemetry-{rig_name}", daemon=True)
        self._thread.start()

    # -- Hooks protocol (inside the cycle: no Zenoh call, no lock, never raises) -----------------------------
    def attach(self, ex: Executive) -> None:
        """Let status and queries describe `ex` before its first cycle (optional; on_cycle attaches too)."""
        self._ex = ex

    split_name = "telemetry"  # the executive times this hook on its own (stats split_us["telemetry"])

    def on_cycle(self, k: int, now_s: float, ex: Executive) -> None:
        """Copy cycle k's sample into the ring (every `decimation`-th cycle); forward new executive events."""
        self._ex = ex
        self._k = k
        self._now_s = now_s
        evs = ex.events
        if len(evs) != self._ex_events_seen:
            self._take_executive_events(evs)
        if k % self.decimation:
            return
        ring = self.ring
        slot = ring.reserve()
        if slot < 0:
            self.samples_dropped += 1
            return
        cols = self._cols
        try:
            if self._has_cycle:
                cols["cycle"][slot] = k
            if self._has_time:
                cols["time_s"][slot] = now_s
            self._fill(cols, slot, ex)
        except Exception:  # the hot path never raises: a broken fill drops its sample, counted
            self.fill_errors += 1
            return
        ring.commit(k)
        self.samples_accepted += 1

    def on_fault(self, fault: Fault) -> None:
        """Queue a fault event (never blocks; a full event queue counts the loss)."""
        self._last_fault = fault
        if fault.node is not None and fault.code is not None:
            self._node_codes[fault.node] = fault.code
        self._queue_event(fault)

    def event(self, payload: dict[str, Any]) -> None:
        """Queue any other event (JSON-serialisable dict; "type" defaults to "event"). Never blocks."""
        self._queue_event(payload)

    def _queue_event(self, item: Any) -> None:
        q = self._events
        if len(q) >= self._event_capacity:
            self.events_dropped += 1
            return
        q.append(item)
        self.events_queued += 1

    def _take_executive_events(self, evs: list[dict[str, Any]]) -> None:
        n = len(evs)
        for i in range(self._ex_events_seen, n):
            self._queue_event(("executive", evs[i]))
        self._ex_events_seen = n

    # -- status ----------------------------------------------------------------------------------------------
    def counters(self) -> dict[str, int]:
        return {"samples_accepted": self.samples_accepted, "samples_dropped": self.samples_dropped,
                "samples_published": self.samples_published, "batches_published": self.batches_published,
                "fill_errors": self.fill_errors, "events_queued": self.events_queued,
                "events_dropped": self.events_dropped, "events_published": self.events_published,
                "publish_errors": self.publish_errors, "ring_pending": self.ring.pending()}

    def has_sample_subscribers(self) -> bool:
        """Whether a subscriber matches hilgate/<rig>/samples (Zenoh's matching status)."""
        return self.has_subscribers("samples")

    def has_subscribers(self, kind: str) -> bool:
        """Whether a subscriber matches hilgate/<rig>/<kind>; kind: samples, events, status, stats, layout."""
        pub = {"samples": self._pub_samples, "events": self._pub_events, "status": self._pub_status,
               "stats": self._pub_stats, "layout": self._pub_layout}[kind]
        ms: Any = pub.matching_status  # a MatchingStatus object in zenoh 1.x (the stub says bool)
        return bool(getattr(ms, "matching", ms))

    def _drives(self, ex: Executive | None) -> list[dict[str, Any]]:
        if ex is None:
            return []
        m = ex.master
        states = list(getattr(m, "state", ()))
        specs = list(getattr(m, "axes", ()))  # AxisSpec: name, node_id
        nodes = list(getattr(m, "node_ids", None) or [getattr(a, "node_id", 0) for a in specs])
        names = list(getattr(m, "axis_names", None) or [getattr(a, "name", "") for a in specs])
        codes = getattr(m, "error_code", None)
        emcys = list(getattr(m, "last_emcy", ()))
        out = []
        for i, st in enumerate(states):
            node = int(nodes[i]) if i < len(nodes) else i + 1
            if codes is not None and i < len(codes):
                code = int(codes[i])
            elif i < len(emcys) and emcys[i] is not None:
                code = int(getattr(emcys[i], "error_code", 0))
            else:
                code = self._node_codes.get(node, 0)
            out.append({"name": str(names[i]) if i < len(names) else f"axis {i + 1}", "node": node,
                        "state": getattr(st, "name", str(st)), "error_code": code})
        return out

    def _status_and_stats(self) -> tuple[dict[str, Any], dict[str, Any]]:
        ex = self._ex
        k = self._k
        now = self._now_s
        tel = self.counters()
        lf = self._last_fault
        base = {"v": PAYLOAD_VERSION, "rig": self.rig, "cycle": k, "time_s": now}
        status: dict[str, Any] = {**base, "type": "status", "seq": self._status_seq,
                                  "phase": ex.phase.value if ex is not None else None,
                                  "k_motion": getattr(ex, "k_motion", None), "drives": self._drives(ex),
                                  "telemetry": tel, "faults": len(getattr(ex, "faults", ())),
                                  "last_fault": lf.as_dict() if lf is not None else None,
                                  "config_digest": self.config_digest}
        stats: dict[str, Any] = {**base, "type": "stats", "seq": self._status_seq, "telemetry": tel}
        if ex is not None:
            st = ex.stats
            n = min(st.n, st.capacity)
            a = min(self._stats_from_n, n)
            self._stats_from_n = n
            comp = st.compute_ns[a:n]
            late = st.lateness_ns[a:n]
            window: dict[str, Any] = {"cycles": n - a, "from_cycle": k - (n - a) + 1 if n > a else None,
                                      "to_cycle": k if n > a else None, "compute_us": _pct(comp),
                                      "lateness_us": _pct(late), "period_us": _pct(st.period_ns[max(a, 1):n])}
            tsplit = st.split_ns.get("telemetry")
            if tsplit is not None:
                window["telemetry_us"] = _pct(tsplit[a:max(a, n - 1)])
            stats["window"] = window
            stats["total"] = {"cycles": st.n, "overruns": st.overruns}
            if n > a:  # an empty window (no cycle since the last status) repeats the last quantiles
                self._last_quantiles = {key: {q: window[key][q] for q in ("median", "p99", "max")}
                                        for key in ("compute_us", "lateness_us")}
                self._last_window_cycles = n - a
            status["cycle_stats"] = {"cycles": st.n, "overruns": st.overruns,
                                     "window_cycles": self._last_window_cycles, **self._last_quantiles}
            counters = getattr(ex.master, "counters", None)
            if isinstance(counters, dict):
                status["master"] = {str(c): int(v) for c, v in counters.items()}
        self._status_seq += 1
        self._status_snapshot = status
        return status, stats

    def _query_status_payload(self) -> dict[str, Any]:
        snap = self._status_snapshot
        ex = self._ex
        lf = self._last_fault
        return {"v": PAYLOAD_VERSION, "type": "query-status", "rig": self.rig,
                "phase": ex.phase.value if ex is not None else None, "cycle": self._k,
                "drives": self._drives(ex) if ex is not None else snap.get("drives", []),
                "last_fault": lf.as_dict() if lf is not None else None,
                "faults": len(getattr(ex, "faults", ())), "config_digest": self.config_digest,
                "layout_hash": self.layout.hash_hex, "telemetry": self.counters()}

    def _answer_status(self, query: Any) -> None:  # a Zenoh thread
        try:
            query.reply(self.keys.query_status, _dumps(self._query_status_payload()),
                        encoding=self._z.Encoding.APPLICATION_JSON)
        except Exception as err:  # a failed reply must not kill Zenoh's thread
            self.publish_errors += 1
            log.warning("telemetry: query/status reply failed: %s", err)

    def _answer_layout(self, query: Any) -> None:  # a Zenoh thread
        try:
            query.reply(self.keys.query_layout, self._layout_json, encoding=self._z.Encoding.APPLICATION_JSON)
        except Exception as err:
            self.publish_errors += 1
            log.warning("telemetry: query/layout reply failed: %s", err)

    # -- publisher thread ------------------------------------------------------------------------------------
    def _put(self, pub: Any, payload: bytes) -> bool:
        try:
            pub.put(payload)
            return True
        except Exception as err:  # session closed, link error: counted, the thread carries on
            self.publish_errors += 1
            if self.publish_errors <= 3:
                log.warning("telemetry: put on %s failed: %s", pub.key_expr, err)
            return False

    def _event_payload(self, item: Any) -> dict[str, Any]:
        if isinstance(item, Fault):
            d: dict[str, Any] = {"type": "fault", **item.as_dict()}
        elif isinstance(item, tuple) and item[0] == "executive":
            ev = dict(item[1])
            d = {"type": str(ev.pop("event", "event")), **ev}
        else:
            d = dict(item)
            d.setdefault("type", "event")
        d["v"] = PAYLOAD_VERSION
        d["rig"] = self.rig
        d["seq"] = self._event_seq
        self._event_seq += 1
        return d

    def _send_events(self) -> bool:
        did = False
        q = self._events
        while q:
            item = q.popleft()
            did = True
            if self._put(self._pub_events, _dumps(self._event_payload(item))):
                self.events_published += 1
        dropped = self.events_dropped
        if dropped != self._events_dropped_reported:
            self._events_dropped_reported = dropped
            payload = self._event_payload({"type": "events-dropped", "count": dropped})
            self._put(self._pub_events, _dumps(payload))
            did = True
        return did

    def _send_batches(self, final: bool) -> bool:
        did = False
        ring = self.ring
        while ring.pending() >= self.batch or (final and ring.pending() > 0):
            got = ring.take(self.batch, self.decimation)
            if got is None:
                break
            first, n, data = got
            last = final and ring.pending() == 0
            payload = encode_batch(self.layout, data, first_cycle=first, count=n, stride=self.decimation,
                                   seq=self._batch_seq, dropped=self.samples_dropped, last=last)
            self._batch_seq += 1
            if self._put(self._pub_samples, payload):
                self.samples_published += n
                self.batches_published += 1
            did = True
        if final and not self._last_sent:
            self._last_sent = True
            if not did:  # nothing was left: an empty batch marks the end of the stream
                payload = encode_batch(self.layout, b"", first_cycle=max(self._k, 0), count=0,
                                       stride=self.decimation, seq=self._batch_seq,
                                       dropped=self.samples_dropped, last=True)
                self._batch_seq += 1
                if self._put(self._pub_samples, payload):
                    self.batches_published += 1
        return did

    def _send_status(self, force: bool) -> None:
        wall = time.monotonic()
        due = (self._now_s - self._last_status_now >= self.status_period_s
               or wall - self._last_status_wall >= self.idle_status_s)
        if not (due or force):
            return
        self._last_status_now = self._now_s
        self._last_status_wall = wall
        try:
            status, stats = self._status_and_stats()
        except Exception as err:  # a strange master must not stop telemetry
            self.publish_errors += 1
            log.warning("telemetry: building status failed: %s", err)
            return
        self._put(self._pub_status, _dumps(status))
        self._put(self._pub_stats, _dumps(stats))
        if status["seq"] % 10 == 0:
            self._put(self._pub_layout, self._layout_json)

    def _pump(self, final: bool) -> bool:
        did = self._send_events()
        did = self._send_batches(final) or did
        self._send_status(force=final)
        return did

    def _run(self) -> None:
        self._put(self._pub_layout, self._layout_json)
        try:
            while not self._stop.is_set():
                if not self._pump(final=False):
                    self._stop.wait(self.poll_s)
            self._pump(final=True)
        except Exception:  # pragma: no cover - a bug here must be loud, and must not hang close()
            log.exception("telemetry publisher thread failed")

    # -- shutdown --------------------------------------------------------------------------------------------
    def close(self) -> None:
        """Flush the last partial batch and the events, send a final status, close the session.

        Bounded: waits `close_timeout_s` for the publisher thread; if a stalled peer still blocks it,
        closing the session releases it within the session's block timeout. Safe to call twice.
        """
        if self._closed:
            return
        self._closed = True
        ex = self._ex
        if ex is not None and len(ex.events) != self._ex_events_seen:
            self._take_executive_events(ex.events)
        self._stop.set()
        self._thread.join(self.close_timeout_s)
        if self._thread.is_alive():
            self.close_timed_out = True
            log.warning("telemetry: publisher thread still blocked after %.1f s (stalled peer); closing the "
                        "session", self.close_timeout_s)
        for ent in (self._q_status, self._q_layout, self._pub_samples, self._pub_events, self._pub_layout,
                    self._pub_status, self._pub_stats):
            with contextlib.suppress(Exception):  # in use by a blocked put, or gone with the session
                ent.undeclare()
        if self._own_session:
            try:
                self.session.close()
            except Exception as err:
                log.warning("telemetry: closing the Zenoh session failed: %s", err)
        self._thread.join(self.close_timeout_s)

    def __enter__(self) -> TelemetryPublisher:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def publisher_from_rig(rig: Rig, fields: list[FieldSpec], fill: Fill | None = None,
                       **kwargs: Any) -> TelemetryPublisher | None:
    """The rig's publisher (None when [telemetry] enabled = false), with its name and config digest."""
    if not rig.telemetry.enabled:
        return None
    # the publisher thread wakes a few times per batch, not every few cycles: each wake takes the GIL from
    # the cycle (a forced switch when the cycle never sleeps, in lockstep)
    batch_s = rig.telemetry.batch * rig.telemetry.decimation / rig.executive.rate_hz
    kwargs.setdefault("poll_s", min(max(batch_s / 4.0, 0.002), 0.025))
    kwargs.setdefault("config_digest", rig.digest())
    kwargs.setdefault("meta", {"rate_hz": rig.executive.rate_hz, "platform": rig.rig.platform})
    return TelemetryPublisher(rig.telemetry, rig.rig.name, fields, fill, **kwargs)


__all__ = ["BATCH_HEADER", "BatchHeader", "Keys", "PHASE_CODES", "SampleBatch", "SampleLayout", "SampleRing",
           "TelemetryPublisher", "decode_batch", "decode_header", "encode_batch", "executive_fields",
           "keys_for", "make_executive_fill", "open_endpoint", "open_session", "publisher_from_rig",
           "zenoh_config"]
