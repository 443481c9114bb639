"""Configuration layer, rig part: the common sections of a rig file, typed, and the checks across them.

A rig file (config/*.toml) names the machine, the buses, the drives and other nodes, the executive, the
telemetry and the record (the common sections, here), and the machine's own [controller], [trajectory] and
[plant] (typed by the machine's plug-in: `hilgate.rig.load.load_rig` is the loader to call, it finishes
what `parse_rig` starts). A file may extend a base file (`extends = "base.toml"`, hilgate.configio).
`parse_rig` refuses anything unknown or out of range and every inconsistency between the common sections
(COB-ID collisions, heartbeat times, a real bus over its load limit), before any bus traffic. Nothing here
opens a bus or reads a clock.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from hilgate.configio import from_table, load_toml_extending, merge_tables, param
from hilgate.errors import ConfigError

# CiA-402 objects a PDO may map, by the name used in rig files: (index, subindex, bits).
PDO_OBJECTS: dict[str, tuple[int, int, int]] = {
    "controlword": (0x6040, 0, 16),
    "target_torque": (0x6071, 0, 16),
    "statusword": (0x6041, 0, 16),
    "position_actual": (0x6064, 0, 32),
    "velocity_actual": (0x606C, 0, 32),
    "torque_actual": (0x6077, 0, 16),
    "modes_of_operation_display": (0x6061, 0, 8),
    "error_code": (0x603F, 0, 16),
}
RPDO_REQUIRED = ("controlword", "target_torque")
TPDO_REQUIRED = ("statusword", "position_actual", "velocity_actual")

VIRTUAL_INTERFACES = ("loopback", "virtual", "unix")

# lockstep across processes: wall seconds a cycle's TPDOs may take before the link counts as lost. Generous:
# a drives process on a loaded machine (MuJoCo step, six encoder nodes) can stall for tenths of a second, and
# a timeout ends the cycle-for-cycle equality with `hilgate sim` (the late TPDOs are taken as the next cycle's)
LOCKSTEP_TIMEOUT_S = 2.0


@dataclass(frozen=True, kw_only=True)
class RigSection:
    name: str = param(doc="rig name; telemetry keys are hilgate/<name>/...")
    kind: str = param("hybrid", doc="which machine the rig drives: the first seed's hybrid robot, or the second "
                      "seed's linear Delta with its Gough measuring platform", choices=("hybrid", "delta-gough"))
    robot: str = param(doc="robot description file, relative to the rig file")
    platform: str = param("pa1", doc="articulated platform type of the first seed", choices=("pa1", "pa2", "pa3"))
    eds: str = param("elmo-cst.eds", doc="EDS of the drives, relative to the rig file (emulated drives load it)")


@dataclass(frozen=True, kw_only=True)
class ExecutiveSection:
    rate_hz: int = param(2000, doc="control rate; the seed's robot ran at 2 kHz", unit="Hz", range=(50, 8000))
    clock: str = param("lockstep", doc="lockstep: deterministic, as fast as possible; realtime: absolute "
                       "monotonic deadlines", choices=("lockstep", "realtime"))
    duration_s: float = param(0.0, doc="run length; 0 = the whole trajectory", unit="s", range=(0.0, 3600.0))
    missing_tpdo_cycles: int = param(3, doc="an axis without a TPDO for this many cycles is a fault (at the "
                                     "N-th missing cycle)", unit="cycles", range=(1, 1000))
    max_consecutive_overruns: int = param(20, doc="the N-th consecutive late cycle is a fault (quick stop)",
                                          unit="cycles", range=(1, 100000))
    tpdo_loss_window_cycles: int = param(1000, doc="window of the frame-loss tolerance", unit="cycles",
                                         range=(1, 1_000_000))
    tpdo_loss_max: int = param(50, doc="more missing TPDOs of one axis than this within the window is a fault "
                               "(5 % of 1000 tolerates sporadic loss; 3 in a row is caught by missing_tpdo_cycles)",
                               range=(0, 1_000_000))
    limit_reaction_s: float = param(0.004, doc="time assumed before a quick stop acts, for the joint-limit guard "
                                    "(stopping point x + v (t_r + |v| / 2 a))", unit="s", range=(0.0, 1.0))
    limit_deceleration_rad_s2: float = param(50.0, doc="deceleration assumed for the joint-limit guard's "
                                             "stopping point", unit="rad/s^2", range=(0.1, 1e5))
    boot_timeout_s: float = param(2.0, doc="wait for every boot-up message after NMT reset", unit="s",
                                  range=(0.01, 60.0))
    sdo_timeout_s: float = param(0.1, doc="SDO response timeout (CiA-301 leaves it to the application)",
                                 unit="s", range=(0.001, 10.0))
    enable_timeout_s: float = param(0.5, doc="time for every axis to reach OPERATION ENABLED", unit="s",
                                    range=(0.001, 60.0))
    stop_timeout_s: float = param(0.5, doc="time allowed for quick stop and disable at the end", unit="s",
                                  range=(0.001, 60.0))
    fk_failures_max: int = param(3, doc="consecutive forward-kinematics failures before a fault",
                                 unit="cycles", range=(1, 100))
    realtime_priority: int = param(80, doc="SCHED_FIFO priority in realtime (0 = do not ask)", range=(0, 99))
    cpu_affinity: tuple[int, ...] = param((), doc="CPUs the executive runs on in realtime (empty = all)",
                                          range=(0, 1023))
    lock_memory: bool = param(True, doc="mlockall in realtime, so no page fault stalls a cycle")
    gc_off_in_cycle: bool = param(True, doc="no garbage collection inside the cycle (collected between runs)")

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def validate(self) -> None:
        if 1_000_000_000 % self.rate_hz:
            raise ValueError(f"rate_hz (={self.rate_hz}) must divide 1 s into a whole number of ns")


@dataclass(frozen=True, kw_only=True)
class BusSection:
    name: str = param(doc="bus name, referred to by axes")
    interface: str = param("socketcan", doc="python-can interface; 'loopback' is hilgate's in-process bus, "
                           "'unix' its bus between processes of one host (no SocketCAN needed)")
    channel: str = param(doc="interface channel, e.g. can0 or vcan0")
    bitrate: int = param(1_000_000, doc="nominal (arbitration) bit rate", unit="bit/s", range=(10_000, 1_000_000))
    fd: bool = param(False, doc="CAN FD frames")
    data_bitrate: int = param(5_000_000, doc="CAN FD data-phase bit rate (with bit-rate switch)", unit="bit/s",
                              range=(1_000_000, 12_000_000))
    bitrate_switch: bool = param(True, doc="CAN FD bit-rate switch for the data phase")
    load_limit_percent: float = param(70.0, doc="largest worst-case load per cycle accepted on a real bus",
                                      unit="%", range=(1.0, 100.0))

    @property
    def is_virtual(self) -> bool:
        """No bit timing: in-process or vcan. The budget is reported, not enforced."""
        return self.interface in VIRTUAL_INTERFACES or self.channel.startswith("vcan")


@dataclass(frozen=True, kw_only=True)
class PdoSection:
    rpdo: tuple[tuple[str, ...], ...] = param((("controlword", "target_torque"),),
                                              doc="RPDO1..n mappings (objects by name)")
    tpdo: tuple[tuple[str, ...], ...] = param(
        (("statusword", "position_actual"), ("velocity_actual", "torque_actual")),
        doc="TPDO1..n mappings (objects by name)")

    def validate(self) -> None:
        for kind, maps, required in (("rpdo", self.rpdo, RPDO_REQUIRED), ("tpdo", self.tpdo, TPDO_REQUIRED)):
            if not 1 <= len(maps) <= 4:
                raise ValueError(f"{kind} must list 1 to 4 PDOs, got {len(maps)}")
            flat = [n for m in maps for n in m]
            for n in flat:
                if n not in PDO_OBJECTS:
                    raise ValueError(f"{kind}: unknown object '{n}' (known: {', '.join(PDO_OBJECTS)})")
            for n in required:
                if n not in flat:
                    raise ValueError(f"{kind} must map '{n}'")
            if len(set(flat)) != len(flat):
                raise ValueError(f"{kind} maps an object twice: {flat}")
            for m in maps:
                if sum(PDO_OBJECTS[n][2] for n in m) > 64 * 8:
                    raise ValueError(f"{kind} {list(m)} is longer than 64 bytes")

    def payload_bytes(self, kind: str) -> list[int]:
        maps = self.rpdo if kind == "rpdo" else self.tpdo
        return [sum(PDO_OBJECTS[n][2] for n in m) // 8 for m in maps]


@dataclass(frozen=True, kw_only=True)
class DriveDefaults:
    rated_torque_mnm: int = param(500, doc="expected motor rated torque 0x6076, read back from each drive",
                                  unit="mN·m", range=(1, 100_000))
    max_torque_permille: int = param(3000, doc="0x6072 in per mille of rated torque; 3000 x 0.5 N·m = the "
                                     "1.5 N·m peak of the seed's motors", unit="‰", range=(0, 32767))
    counts_per_turn: int = param(16384, doc="encoder position units per revolution (seed: 16384)",
                                 range=(4, 1 << 30))
    heartbeat_producer_ms: int = param(20, doc="each drive's heartbeat period 0x1017", unit="ms",
                                       range=(1, 65535))
    heartbeat_timeout_ms: int = param(60, doc="master declares a drive lost after this (3 heartbeats)",
                                      unit="ms", range=(1, 65535))
    drive_watches_master_ms: int = param(60, doc="0x1016 consumer time: a drive reacts (0x6007) when the "
                                         "master's heartbeat is older than this", unit="ms", range=(1, 65535))
    quick_stop_option: int = param(2, doc="0x605A: 2 = quick-stop ramp then switch-on disabled", range=(0, 8))
    fault_reaction_option: int = param(0, doc="0x605E: 0 = torque off (coast), as a torque drive does",
                                       range=(0, 4))
    abort_connection_option: int = param(3, doc="0x6007 on SYNC or heartbeat loss, or an RPDO timeout: 3 = "
                                         "quick stop", range=(0, 3))
    rpdo_timeout_ms: int = param(0, doc="event timer of each drive's RPDOs (0x1400+n sub-index 5), their deadline "
                                 "monitoring: a drive that receives no RPDO for this long signals EMCY 0x8250 "
                                 "(RPDO timeout) and reacts per 0x6007; 0 = off (the drives still watch SYNC and "
                                 "the master's heartbeat)", unit="ms", range=(0, 65535))


@dataclass(frozen=True, kw_only=True)
class AxisSection:
    name: str = param(doc="axis name, e.g. 'motor 1-1' (joint 1 of leg 1)")
    node_id: int = param(doc="CANopen node id", range=(1, 127))
    bus: str = param(doc="name of the bus the drive is on")
    rated_torque_mnm: int | None = param(None, doc="overrides drive_defaults", unit="mN·m", range=(1, 100_000))
    max_torque_permille: int | None = param(None, doc="overrides drive_defaults", unit="‰", range=(0, 32767))


@dataclass(frozen=True, kw_only=True)
class EncoderSection:
    """A position-measuring node (CiA-406-like linear encoder: position value in a TPDO on SYNC)."""

    name: str = param(doc="encoder name, e.g. 'leg 1'")
    node_id: int = param(doc="CANopen node id", range=(1, 127))
    bus: str = param(doc="name of the bus the encoder is on")
    resolution_um: float = param(1.0, doc="measuring step of the position value (seed 002: 1 µm encoders)",
                                 unit="µm", range=(0.001, 1000.0))


@dataclass(frozen=True, kw_only=True)
class MasterSection:
    node_id: int = param(0x7F, doc="node id of the master's heartbeat (0x700 + id)", range=(1, 127))
    heartbeat_ms: int = param(20, doc="master heartbeat period, watched by every drive through 0x1016",
                              unit="ms", range=(1, 65535))


@dataclass(frozen=True, kw_only=True)
class TelemetrySection:
    """[telemetry]: the gateway's Zenoh session (hilgate.telemetry). Loopback only unless `allow_remote`; a
    gateway reachable beyond loopback should listen on a tls/ endpoint (certificates below) and name who may
    do what in `acl` rules (Zenoh access control). Everything here is off by default; a half-configured
    TLS or access control is refused when the rig is loaded (certificate files are checked when the
    session is opened, relative to the rig file)."""

    @dataclass(frozen=True, kw_only=True)
    class AclRule:
        """One [[telemetry.acl]] rule: what `permission` applies to the `messages` on `key_exprs` in the
        `flows`, for the peers its subjects name (a peer matches when it matches every subject list given:
        one of the `interfaces` and one of the `cert_common_names` and one of the `usernames`)."""

        MESSAGES = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")

        permission: str = param(doc="allow or deny what the rule matches", choices=("allow", "deny"))
        key_exprs: tuple[str, ...] = param(doc="key expressions the rule covers, e.g. hilgate/<rig>/**")
        messages: tuple[str, ...] = param(MESSAGES, doc="Zenoh messages the rule covers (default: all)",
                                          choices=MESSAGES)
        flows: tuple[str, ...] = param(("ingress", "egress"), doc="directions the rule covers",
                                       choices=("ingress", "egress"))
        interfaces: tuple[str, ...] = param((), doc="subject: network interfaces of the peer's link, e.g. lo")
        cert_common_names: tuple[str, ...] = param((), doc="subject: common names of the peer's TLS "
                                                   "certificate (needs tls_enable_mtls)")
        usernames: tuple[str, ...] = param((), doc="subject: Zenoh user names (usrpwd authentication)")

        def validate(self) -> None:
            if not self.key_exprs:
                raise ValueError("key_exprs must name at least one key expression (e.g. hilgate/<rig>/**)")
            if not self.messages or not self.flows:
                raise ValueError("messages and flows must not be empty")
            if not (self.interfaces or self.cert_common_names or self.usernames):
                raise ValueError("a rule without subjects applies to nobody: give interfaces, "
                                 "cert_common_names or usernames")

    enabled: bool = param(False, doc="publish on Zenoh")
    endpoint: str = param("tcp/127.0.0.1:7447", doc="Zenoh endpoint (loopback unless allow_remote; multicast "
                          "scouting and gossip are always off)")
    mode: str = param("peer", doc="Zenoh session mode", choices=("peer", "client"))
    listen: bool = param(True, doc="listen on the endpoint (else connect to it)")
    decimation: int = param(1, doc="publish every n-th cycle sample", range=(1, 10000))
    batch: int = param(100, doc="samples per Zenoh message", range=(1, 10000))
    queue: int = param(8192, doc="bounded queue between the cycle and the publisher", range=(16, 1 << 20))
    flush_timeout_s: float = param(2.0, doc="at close, the longest wait for acknowledging clients to confirm "
                                   "the last samples and events; what is not confirmed by then is counted and "
                                   "reported (a few batches of a slow client take well under a second)",
                                   unit="s", range=(0.0, 60.0))
    allow_remote: bool = param(False, doc="allow an endpoint that is not a loopback address (listening on "
                               "0.0.0.0 or a LAN address, or connecting to another host)")
    tls_root_ca_certificate: str = param("", doc="tls/ endpoints: CA certificate (PEM) that verifies the peer "
                                         "(the gateway when connecting; the clients with tls_enable_mtls)")
    tls_listen_certificate: str = param("", doc="tls/ listener: the gateway's certificate (PEM)")
    tls_listen_private_key: str = param("", doc="tls/ listener: the gateway's private key (PEM)")
    tls_connect_certificate: str = param("", doc="tls/ connect with mutual TLS: the gateway's client "
                                         "certificate (PEM)")
    tls_connect_private_key: str = param("", doc="tls/ connect with mutual TLS: its private key (PEM)")
    tls_enable_mtls: bool = param(False, doc="mutual TLS: every peer must present a certificate signed by "
                                  "tls_root_ca_certificate (needed for cert_common_names subjects)")
    acl_enabled: bool = param(False, doc="Zenoh access control on the gateway's session")
    acl_default_permission: str = param("deny", doc="what access control does with messages no rule matches",
                                        choices=("allow", "deny"))
    acl: tuple[AclRule, ...] = param((), doc="access-control rules ([[telemetry.acl]] tables)")

    @staticmethod
    def endpoint_is_loopback(endpoint: str) -> bool:
        """Whether a Zenoh endpoint stays on this host: a loopback address, 'localhost' or a unix socket."""
        import ipaddress
        import re

        proto, _, rest = endpoint.partition("/")
        address = re.split(r"[?#]", rest, maxsplit=1)[0]
        if proto in ("unixsock-stream", "unixpipe"):
            return True
        if address.startswith("["):
            host = address[1:address.find("]")] if "]" in address else address[1:]
        else:
            host = address.rsplit(":", 1)[0] if ":" in address else address
        if host == "localhost":
            return True
        try:
            return ipaddress.ip_address(host).is_loopback
        except ValueError:
            return False

    def validate(self) -> None:
        ep = self.endpoint
        if not self.allow_remote and not self.endpoint_is_loopback(ep):
            raise ValueError(f"telemetry.endpoint = {ep!r} is not a loopback address: set "
                             "telemetry.allow_remote = true to reach beyond this host (and use a tls/ endpoint "
                             "and access control)")
        tls = ep.startswith("tls/")
        given = [k for k in ("tls_root_ca_certificate", "tls_listen_certificate", "tls_listen_private_key",
                             "tls_connect_certificate", "tls_connect_private_key") if getattr(self, k)]
        if not tls and (given or self.tls_enable_mtls):
            what = given[0] if given else "tls_enable_mtls"
            raise ValueError(f"telemetry.{what} is set but telemetry.endpoint = {ep!r} is not a tls/ endpoint")
        if tls and self.listen:
            for k in ("tls_listen_certificate", "tls_listen_private_key"):
                if not getattr(self, k):
                    raise ValueError(f"telemetry.endpoint = {ep!r} listens with TLS: set telemetry.{k}")
        if tls and not self.listen and not self.tls_root_ca_certificate:
            raise ValueError(f"telemetry.endpoint = {ep!r} connects with TLS: set "
                             "telemetry.tls_root_ca_certificate (the CA that signed the peer's certificate)")
        if self.tls_enable_mtls:
            if not self.tls_root_ca_certificate:
                raise ValueError("telemetry.tls_enable_mtls needs telemetry.tls_root_ca_certificate (the CA "
                                 "that signs the peers' certificates)")
            if not self.listen:
                for k in ("tls_connect_certificate", "tls_connect_private_key"):
                    if not getattr(self, k):
                        raise ValueError(f"telemetry.tls_enable_mtls when connecting: set telemetry.{k}")
        if bool(self.tls_connect_certificate) != bool(self.tls_connect_private_key):
            missing = "tls_connect_private_key" if self.tls_connect_certificate else "tls_connect_certificate"
            raise ValueError(f"telemetry.{missing} is missing: the client certificate and its key go together")
        if self.acl and not self.acl_enabled:
            raise ValueError("telemetry.acl rules are given but telemetry.acl_enabled = false: enable access "
                             "control or remove the rules")
        for i, rule in enumerate(self.acl):
            if rule.cert_common_names and not self.tls_enable_mtls:
                raise ValueError(f"telemetry.acl[{i}].cert_common_names needs mutual TLS: a tls/ endpoint and "
                                 "telemetry.tls_enable_mtls = true (without it no peer presents a certificate)")

    def zenoh_access_control(self) -> dict[str, Any]:
        """Zenoh's `access_control` object for the `acl` rules (rule i, subject i, policy i)."""
        rules, subjects, policies = [], [], []
        for i, r in enumerate(self.acl):
            rules.append({"id": f"rule{i}", "permission": r.permission, "flows": list(r.flows),
                          "messages": list(r.messages), "key_exprs": list(r.key_exprs)})
            subject: dict[str, Any] = {"id": f"subject{i}"}
            for k in ("interfaces", "cert_common_names", "usernames"):
                if getattr(r, k):
                    subject[k] = list(getattr(r, k))
            subjects.append(subject)
            policies.append({"id": f"policy{i}", "rules": [f"rule{i}"], "subjects": [f"subject{i}"]})
        return {"enabled": self.acl_enabled, "default_permission": self.acl_default_permission, "rules": rules,
                "subjects": subjects, "policies": policies}


@dataclass(frozen=True, kw_only=True)
class RecordSection:
    frame_log: bool = param(True, doc="write every CAN frame in candump format")


@dataclass(frozen=True, kw_only=True)
class Rig:
    """A whole rig file, checked."""

    path: Path
    rig: RigSection
    executive: ExecutiveSection
    buses: tuple[BusSection, ...]
    pdo: PdoSection
    drive_defaults: DriveDefaults
    axes: tuple[AxisSection, ...]
    encoders: tuple[EncoderSection, ...]
    master: MasterSection
    telemetry: TelemetrySection
    record: RecordSection
    # the machine's own sections ([controller], [trajectory], [plant]): the raw tables after parse_rig, the
    # machine plug-in's typed object after hilgate.rig.load.load_rig
    machine: Any
    # [emulated_drive]: how the emulated drives behave where no CANopen object says (drives.drive.
    # DriveParameters; ignored by real drives): the raw table after parse_rig, typed by load_rig
    emulated_drive: Any = None

    def resolve(self, relative: str) -> Path:
        return (self.path.parent / relative).resolve()

    def bus(self, name: str) -> BusSection:
        for b in self.buses:
            if b.name == name:
                return b
        raise KeyError(name)

    def axis_value(self, axis: AxisSection, key: str) -> Any:
        v = getattr(axis, key, None)
        return getattr(self.drive_defaults, key) if v is None else v

    def digest(self) -> str:
        """Short hash of the checked configuration (reported in status and records)."""
        blob = json.dumps(_plain(self), sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def _plain(rig: Rig) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k in Rig.__dataclass_fields__:
        v = getattr(rig, k)
        if k == "path":
            continue
        if isinstance(v, tuple):
            out[k] = [asdict(x) for x in v]
        elif hasattr(v, "__dataclass_fields__"):
            out[k] = asdict(v)
        elif isinstance(v, dict):
            out[k] = {name: asdict(x) if hasattr(x, "__dataclass_fields__") else x for name, x in v.items()}
        else:
            out[k] = v
    return out


_SECTIONS = {"rig", "executive", "bus", "pdo", "drive_defaults", "axis", "encoder", "master", "telemetry", "record",
             "controller", "trajectory", "plant", "emulated_drive"}


MACHINE_SECTIONS = ("controller", "trajectory", "plant")
_PATH_KEYS = (("rig", "robot"), ("rig", "eds"))  # file names relative to the rig file that states them


def parse_rig(path: str | Path, *, overrides: dict[str, Any] | None = None, enforce_budget: bool = True) -> Rig:
    """Read and check the common sections of a rig file (the machine's own stay raw tables in `machine`).
    `overrides` replaces top-level section keys, e.g. {"executive": {"clock": "realtime"}} (merged into the
    file's tables before checking, sub-tables key by key: {"plant": {"perturbation": {"payload_mass_kg": 0.1}}}
    keeps the file's other perturbation keys); for the arrays of tables [[bus]] and [[axis]] into each of them, e.g.
    {"bus": {"interface": "unix"}}. `enforce_budget=False` reports a real bus over its load limit instead of
    refusing it (`hilgate bus-budget`).

    Raises ConfigError naming the file, the key, the value and the allowed range or the conflict.
    """
    p = Path(path).resolve()
    src = str(path)
    data = load_toml_extending(p, path_keys=_PATH_KEYS)
    for table, key in _PATH_KEYS:  # relative to this file again (a base file elsewhere states its own paths)
        section = data.get(table)
        if isinstance(section, dict) and isinstance(section.get(key), str):
            section[key] = os.path.relpath(section[key], p.parent)
    for section, values in (overrides or {}).items():
        if section in ("bus", "axis") and isinstance(data.get(section), list):
            for table in data[section]:  # an override of an array of tables applies to each of them
                if isinstance(table, dict):
                    table.update(values)
            continue
        table = data.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{src}: [{section}] must be a table")
        data[section] = merge_tables(table, values)  # a sub-table (e.g. plant.perturbation) merges key by key
    unknown = sorted(set(data) - _SECTIONS)
    if unknown:
        raise ConfigError(f"{src}: unknown section '{unknown[0]}' (allowed: {', '.join(sorted(_SECTIONS))})")
    if "rig" not in data:
        raise ConfigError(f"{src}: missing section [rig]")
    buses_raw = data.get("bus", [])
    axes_raw = data.get("axis", [])
    if not isinstance(buses_raw, list) or not buses_raw:
        raise ConfigError(f"{src}: needs at least one [[bus]]")
    if not isinstance(axes_raw, list) or not axes_raw:
        raise ConfigError(f"{src}: needs at least one [[axis]]")
    rig = Rig(
        path=p,
        rig=from_table(RigSection, data["rig"], source=src, key="rig"),
        executive=from_table(ExecutiveSection, data.get("executive", {}), source=src, key="executive"),
        buses=tuple(from_table(BusSection, b, source=src, key=f"bus[{i}]") for i, b in enumerate(buses_raw)),
        pdo=from_table(PdoSection, data.get("pdo", {}), source=src, key="pdo"),
        drive_defaults=from_table(DriveDefaults, data.get("drive_defaults", {}), source=src,
                                  key="drive_defaults"),
        axes=tuple(from_table(AxisSection, a, source=src, key=f"axis[{i}]") for i, a in enumerate(axes_raw)),
        encoders=tuple(from_table(EncoderSection, e, source=src, key=f"encoder[{i}]")
                       for i, e in enumerate(_array(data, "encoder", src))),
        master=from_table(MasterSection, data.get("master", {}), source=src, key="master"),
        telemetry=from_table(TelemetrySection, data.get("telemetry", {}), source=src, key="telemetry"),
        record=from_table(RecordSection, data.get("record", {}), source=src, key="record"),
        machine={name: _table(data, name, src) for name in MACHINE_SECTIONS},
        emulated_drive=_table(data, "emulated_drive", src),
    )
    _check_cross(rig, src, enforce_budget=enforce_budget)
    return rig


def _array(data: dict[str, Any], name: str, src: str) -> list[Any]:
    v = data.get(name, [])
    if not isinstance(v, list):
        raise ConfigError(f"{src}: [[{name}]] must be an array of tables")
    return v


def _table(data: dict[str, Any], name: str, src: str) -> dict[str, Any]:
    v = data.get(name, {})
    if not isinstance(v, dict):
        raise ConfigError(f"{src}: [{name}] must be a table")
    return v


def cob_ids(rig: Rig, axis: AxisSection) -> dict[int, str]:
    """Every COB-ID the axis uses (CiA-301 pre-defined connection set), with what it is."""
    n = axis.node_id
    ids = {0x080 + n: "EMCY", 0x580 + n: "SDO tx", 0x600 + n: "SDO rx", 0x700 + n: "heartbeat"}
    for k in range(len(rig.pdo.rpdo)):
        ids[0x200 + 0x100 * k + n] = f"RPDO{k + 1}"
    for k in range(len(rig.pdo.tpdo)):
        ids[0x180 + 0x100 * k + n] = f"TPDO{k + 1}"
    return ids


def _check_cross(rig: Rig, src: str, *, enforce_budget: bool) -> None:
    names = [b.name for b in rig.buses]
    if len(set(names)) != len(names):
        raise ConfigError(f"{src}: two [[bus]] tables share a name: {names}")
    channels = [(b.interface, b.channel) for b in rig.buses]
    if len(set(channels)) != len(channels):
        raise ConfigError(f"{src}: two [[bus]] tables use the same interface and channel: {channels}")
    seen_nodes: dict[int, str] = {}
    for a in rig.axes:
        if a.bus not in names:
            raise ConfigError(f"{src}: axis '{a.name}' is on bus '{a.bus}', which is not defined "
                              f"(buses: {', '.join(names)})")
        if a.node_id in seen_nodes:
            raise ConfigError(f"{src}: node_id {a.node_id} is used by '{seen_nodes[a.node_id]}' and '{a.name}'")
        if a.node_id == rig.master.node_id:
            raise ConfigError(f"{src}: axis '{a.name}' node_id {a.node_id} equals master.node_id")
        seen_nodes[a.node_id] = a.name
    for e in rig.encoders:
        if e.bus not in names:
            raise ConfigError(f"{src}: encoder '{e.name}' is on bus '{e.bus}', which is not defined "
                              f"(buses: {', '.join(names)})")
        if e.node_id in seen_nodes:
            raise ConfigError(f"{src}: node_id {e.node_id} is used by '{seen_nodes[e.node_id]}' and '{e.name}'")
        if e.node_id == rig.master.node_id:
            raise ConfigError(f"{src}: encoder '{e.name}' node_id {e.node_id} equals master.node_id")
        seen_nodes[e.node_id] = e.name
    for bus in names:
        used: dict[int, str] = {0x080: "SYNC", 0x000: "NMT", 0x700 + rig.master.node_id: "master heartbeat"}
        for e in rig.encoders:
            if e.bus != bus:
                continue
            n = e.node_id
            for cob, what in {0x080 + n: "EMCY", 0x180 + n: "TPDO1", 0x580 + n: "SDO tx", 0x600 + n: "SDO rx",
                              0x700 + n: "heartbeat"}.items():
                if cob in used:
                    raise ConfigError(f"{src}: COB-ID 0x{cob:03X} collision on bus '{bus}': {used[cob]} and "
                                      f"{what} of '{e.name}' (node {n})")
                used[cob] = f"{what} of '{e.name}'"
        for a in rig.axes:
            if a.bus != bus:
                continue
            for cob, what in cob_ids(rig, a).items():
                if cob in used:
                    raise ConfigError(f"{src}: COB-ID 0x{cob:03X} collision on bus '{bus}': {used[cob]} and "
                                      f"{what} of '{a.name}' (node {a.node_id})")
                used[cob] = f"{what} of '{a.name}'"
    d = rig.drive_defaults
    if d.heartbeat_timeout_ms <= d.heartbeat_producer_ms:
        raise ConfigError(f"{src}: drive_defaults.heartbeat_timeout_ms (={d.heartbeat_timeout_ms}) must be longer "
                          f"than heartbeat_producer_ms (={d.heartbeat_producer_ms}), or every drive looks lost")
    if d.drive_watches_master_ms <= rig.master.heartbeat_ms:
        raise ConfigError(f"{src}: drive_defaults.drive_watches_master_ms (={d.drive_watches_master_ms}) must be "
                          f"longer than master.heartbeat_ms (={rig.master.heartbeat_ms}), the producer's period")
    if d.rpdo_timeout_ms and d.rpdo_timeout_ms * 1e-3 <= rig.executive.period_s:
        raise ConfigError(f"{src}: drive_defaults.rpdo_timeout_ms (={d.rpdo_timeout_ms}) must be 0 (off) or longer "
                          f"than the cycle period ({rig.executive.period_s * 1e3:g} ms), or every drive times out")
    fd_needed = max(rig.pdo.payload_bytes("rpdo") + rig.pdo.payload_bytes("tpdo")) > 8
    for b in rig.buses:
        if fd_needed and not b.fd:
            raise ConfigError(f"{src}: bus '{b.name}' is classic CAN but a PDO is longer than 8 bytes "
                              f"(pdo sizes rpdo {rig.pdo.payload_bytes('rpdo')}, tpdo {rig.pdo.payload_bytes('tpdo')})")
    if enforce_budget:
        check_bus_budget(rig, src)


def check_bus_budget(rig: Rig, src: str) -> None:
    """Refuse a real bus whose worst-case load per cycle is above its limit (virtual buses: reported only)."""
    from hilgate.fieldbus.budget import check_load

    for b in rig.buses:
        if b.is_virtual:
            continue
        load = bus_load_for(rig, b)
        try:
            check_load(b.name, load, b.load_limit_percent)
        except ConfigError as err:
            raise ConfigError(f"{src}: {err}") from err


def bus_load_for(rig: Rig, bus: BusSection) -> Any:
    """The budget module's BusLoad for one bus of the rig."""
    from hilgate.fieldbus import budget

    nodes = sorted(a.node_id for a in rig.axes if a.bus == bus.name)
    frames: list[Any] = []
    # rig_frames numbers nodes consecutively: feed it each consecutive run of node ids on this bus
    runs: list[list[int]] = []
    for n in nodes:
        if runs and runs[-1][-1] == n - 1:
            runs[-1].append(n)
        else:
            runs.append([n])
    for i, run in enumerate(runs or [[1]]):
        part = budget.rig_frames(
            axes=len(run) if nodes else 0,
            first_node_id=run[0],
            rpdo_payloads=rig.pdo.payload_bytes("rpdo"),
            tpdo_payloads=rig.pdo.payload_bytes("tpdo"),
            period_s=rig.executive.period_s,
            heartbeat_period_s=rig.drive_defaults.heartbeat_producer_ms / 1000.0,
            master_heartbeat_period_s=rig.master.heartbeat_ms / 1000.0,
            master_node_id=rig.master.node_id,
        )
        # SYNC and the master's heartbeat once per bus, not once per run of node ids
        frames.extend(f for f in part if i == 0 or f.name not in ("SYNC", "heartbeat master"))
    hb_per_cycle = rig.executive.period_s / (rig.drive_defaults.heartbeat_producer_ms / 1000.0)
    for e in rig.encoders:
        if e.bus == bus.name:  # a position value (4 bytes) in TPDO1 on every SYNC, and a heartbeat
            frames.append(budget.BusFrame(f"TPDO1 encoder {e.node_id}", 0x180 + e.node_id, 4))
            frames.append(budget.BusFrame(f"heartbeat encoder {e.node_id}", 0x700 + e.node_id, 1, hb_per_cycle,
                                          False))
    return budget.bus_load(frames, period_s=rig.executive.period_s, fd=bus.fd, brs=bus.fd and bus.bitrate_switch,
                           bitrate=bus.bitrate, data_bitrate=bus.data_bitrate if bus.fd else bus.bitrate)
