"""Drive side, benchmark (on demand: `python -m drives.bench`): emulator cost per drive per SYNC cycle.

It reads the wall clock only to report figures; nothing here is a test and nothing asserts a time. Two
layouts: `rig` (the default, as `config/hybrid-pa1.toml` wires it in `hilgate sim`: three CAN FD buses of
three drives, one 12-byte TPDO per drive, frames stamped by a hub clock and copied to a frame-log endpoint,
heartbeat producer and consumer running) and `classic` (one classic-CAN bus of nine drives with the EDS's
default mapping: two TPDOs per drive). The time `on_cycle` spends stepping the loads (the plant's share) is
measured apart and left out of the drive figures. The drives have every bench effect on (the defaults of
`DriveParameters`), or none with `--ideal` (`IDEAL_DRIVE`); `--no-bank` measures the per-node path of the SYNC
(`DriveParameters.sync_bank` off) instead of the bank (`drives.bank`).
"""

from __future__ import annotations

import argparse
import gc
import statistics
import time
from collections.abc import Callable

from drives.drive import IDEAL_DRIVE, DriveParameters, EmulatedDrive
from drives.emulator import DriveEmulator
from drives.load import InertiaLoad
from drives.templates import load_template
from drives.testing import rpdo1
from hilgate.transport import LoopbackBus, drain, make_message

_PERIOD_S = 0.0005
_MASTER_NODE = 0x7F
_HEARTBEAT_MS = 20
_FD_TPDO1 = (0x60410010, 0x60640020, 0x606C0020, 0x60770010)  # statusword, position, velocity, torque actual


def _download(d: EmulatedDrive, index: int, sub: int, value: int) -> None:
    """Configure a drive directly through its dictionary (setup, outside the timed windows)."""
    size = d.od.entry(index, sub).size
    code = d.od.download(index, sub, value.to_bytes(size, "little"), 0.0)
    if code:
        raise RuntimeError(f"node {d.node_id}: 0x{index:04X}:{sub} = 0x{value:X}: abort 0x{code:08X}")


def _configure_rig_drive(d: EmulatedDrive) -> None:
    """What the gateway's configuration stage writes for hybrid-pa1 (heartbeats, cycle period, FD TPDO1)."""
    _download(d, 0x1006, 0, int(_PERIOD_S * 1e6))
    _download(d, 0x1016, 1, (_MASTER_NODE << 16) | 3 * _HEARTBEAT_MS)
    _download(d, 0x1017, 0, _HEARTBEAT_MS)
    _download(d, 0x6060, 0, 10)
    tpdo1 = int(d.od.get(0x1800, 1))
    _download(d, 0x1800, 1, tpdo1 | 0x8000_0000)
    _download(d, 0x1A00, 0, 0)
    for sub, entry in enumerate(_FD_TPDO1, start=1):
        _download(d, 0x1A00, sub, entry)
    _download(d, 0x1A00, 0, len(_FD_TPDO1))
    _download(d, 0x1800, 1, tpdo1)
    _download(d, 0x1801, 1, int(d.od.get(0x1801, 1)) | 0x8000_0000)


def measure(n_drives: int = 9, cycles: int = 20000, repeats: int = 5, layout: str = "rig",
            batch: int = 100, ideal: bool = False, bank: bool = True) -> dict[str, float]:
    """Microseconds per drive per cycle for: the SYNC poll (sample, TPDOs, latched RPDO, torque; the load
    steps excluded), the RPDO poll (latch), both (`cycle_us`), and what on_cycle spent stepping the loads
    (`loads_us`). `repeats` runs of `cycles` lockstep cycles, timed in batches of `batch` cycles: the figures
    are medians over the batches (so that a burst of other work on the machine moves them little),
    `cycle_best_us` the fastest batch. `ideal`: every bench effect of the drives off; `bank` False: the SYNC
    bank off."""
    if layout not in ("rig", "classic"):
        raise ValueError(f"layout (={layout!r}) must be 'rig' or 'classic'")
    stamp = time.monotonic_ns()
    n_buses = 3 if layout == "rig" else 1
    fd = layout == "rig"
    channels = [f"drives-bench-{stamp}-{b}" for b in range(n_buses)]
    gateways = [LoopbackBus(ch) for ch in channels]
    drive_buses = [LoopbackBus(ch, fd=fd) for ch in channels]
    listeners = [LoopbackBus(ch) for ch in channels] if layout == "rig" else []  # the frame log's endpoints
    now = [0.0]
    if layout == "rig":
        for g in gateways:
            g.set_clock(lambda: now[0])
    try:
        loads = [InertiaLoad(0.01) for _ in range(n_drives)]
        template = load_template()
        params = DriveParameters(**IDEAL_DRIVE, sync_bank=bank) if ideal else DriveParameters(sync_bank=bank)
        drives = [EmulatedDrive(n + 1, template, loads[n], drive_buses[n % n_buses].send, fd=fd, params=params)
                  for n in range(n_drives)]
        by_bus = {f"bus{b}": [d for n, d in enumerate(drives) if n % n_buses == b] for b in range(n_buses)}
        load_ns = [0]

        def on_cycle() -> None:
            t0 = time.perf_counter_ns()
            for load in loads:
                load.step(_PERIOD_S)
            load_ns[0] += time.perf_counter_ns() - t0

        emulator = DriveEmulator({f"bus{b}": drive_buses[b] for b in range(n_buses)}, by_bus, on_cycle)
        emulator.poll(now[0])
        if layout == "rig":
            for d in drives:
                _configure_rig_drive(d)
        else:
            for d in drives:
                gateways[(d.node_id - 1) % n_buses].send(
                    make_message(0x600 + d.node_id, bytes.fromhex("2f 60 60 00 0a 00 00 00")))
        for g in gateways:
            g.send(make_message(0x000, b"\x01\x00"))
        emulator.poll(now[0])
        sync = make_message(0x080, b"")
        heartbeat = make_message(0x700 + _MASTER_NODE, b"\x05")
        rpdos = {cw: [[make_message(0x200 + d.node_id, rpdo1(cw, 100)) for d in by_bus[f"bus{b}"]]
                      for b in range(n_buses)] for cw in (6, 7, 15)}
        heartbeat_every = round(_HEARTBEAT_MS * 1e-3 / _PERIOD_S)
        k = [0]

        def send_sync() -> None:
            if k[0] % heartbeat_every == 0:
                for g in gateways:
                    g.send(heartbeat)
            for g in gateways:
                g.send(sync)

        def send_rpdos(cw: int) -> None:
            for g, msgs in zip(gateways, rpdos[cw], strict=True):
                for m in msgs:
                    g.send(m)

        def discard() -> None:
            for bus in gateways + listeners:
                for _ in drain(bus):
                    pass

        for cw in (6, 7, 15, 15):
            send_sync()
            emulator.poll(now[0])
            send_rpdos(cw)
            emulator.poll(now[0])
            now[0] += _PERIOD_S
            k[0] += 1
        discard()
        if any(d.state.name != "OPERATION_ENABLED" for d in drives):
            raise RuntimeError("bench setup: a drive is not in OPERATION ENABLED")
        batch = max(1, min(batch, cycles))
        gc_was_enabled = gc.isenabled()
        gc.disable()  # as `hilgate sim` runs its cycles
        try:  # per batch: SYNC polls (no load steps), RPDO polls, load steps
            timings = _timed_batches(repeats * (cycles // batch), batch, send_sync, send_rpdos, discard,
                                     emulator, now, k, load_ns)
        finally:
            if gc_was_enabled:
                gc.enable()
        if any(d.state.name != "OPERATION_ENABLED" for d in drives) or emulator.counters.handler_errors:
            raise RuntimeError("bench run: a drive left OPERATION ENABLED or a handler failed")
        per = 1e6 / (batch * n_drives)
        both = [(t[0] + t[1]) * per for t in timings]
        return {"sync_poll_us": statistics.median(t[0] * per for t in timings),
                "rpdo_poll_us": statistics.median(t[1] * per for t in timings),
                "cycle_us": statistics.median(both), "cycle_best_us": min(both),
                "loads_us": statistics.median(t[2] * per for t in timings)}
    finally:
        for bus in gateways + drive_buses + listeners:
            bus.shutdown()


def _timed_batches(n: int, batch: int, send_sync: Callable[[], None], send_rpdos: Callable[[int], None],
                   discard: Callable[[], None], emulator: DriveEmulator, now: list[float], k: list[int],
                   load_ns: list[int]) -> list[tuple[float, float, float]]:
    """n batches of `batch` cycles: (SYNC polls without the load steps, RPDO polls, load steps) in seconds."""
    perf = time.perf_counter
    out: list[tuple[float, float, float]] = []
    for _ in range(n):
        t_sync = t_rpdo = 0.0
        load_ns[0] = 0
        for _ in range(batch):
            send_sync()
            t0 = perf()
            emulator.poll(now[0])
            t1 = perf()
            discard()  # the TPDOs (outside the timed windows)
            send_rpdos(15)
            t2 = perf()
            emulator.poll(now[0])
            t3 = perf()
            t_sync += t1 - t0
            t_rpdo += t3 - t2
            now[0] += _PERIOD_S
            k[0] += 1
        out.append((t_sync - load_ns[0] * 1e-9, t_rpdo, load_ns[0] * 1e-9))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--drives", type=int, default=9)
    parser.add_argument("--cycles", type=int, default=20000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--layout", choices=("rig", "classic"), default="rig")
    parser.add_argument("--ideal", action="store_true", help="every bench effect of the drives off")
    parser.add_argument("--no-bank", action="store_true", help="the per-node path of the SYNC (no drives.bank)")
    args = parser.parse_args()
    r = measure(args.drives, args.cycles, args.repeats, args.layout, ideal=args.ideal, bank=not args.no_bank)
    what = ("3 CAN FD buses, one 12-byte TPDO per drive" if args.layout == "rig"
            else "one classic bus, two TPDOs per drive")
    effects = ("ideal drives" if args.ideal else "every bench effect on") + (", no bank" if args.no_bank else "")
    print(f"{args.drives} drives ({effects}), lockstep, {what}; {args.repeats} x {args.cycles} cycles, medians "
          "of batches of 100, per drive:")
    print(f"  SYNC poll (sample, TPDOs, latched RPDO, torque; no load steps): {r['sync_poll_us']:6.2f} us")
    print(f"  RPDO poll (receive and latch):                                  {r['rpdo_poll_us']:6.2f} us")
    print(f"  whole cycle (fastest batch {r['cycle_best_us']:5.2f} us):                    "
          f"{r['cycle_us']:6.2f} us")
    print(f"  load steps in on_cycle (not the drives'):                       {r['loads_us']:6.2f} us")


if __name__ == "__main__":
    main()
