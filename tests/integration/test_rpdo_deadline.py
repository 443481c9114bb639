"""RPDO deadline monitoring end to end: `drive_defaults.rpdo_timeout_ms` sets each drive's RPDO event timer at
configuration; when the gateway's RPDOs stop while its SYNC goes on, every drive signals EMCY 0x8250 and
reacts per 0x6007 (quick stop here), and the gateway records the fault."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from drives import DriveState
from hilgate.rig.sim import SimOptions, build_sim

CONFIG = Path(__file__).resolve().parents[2] / "config" / "hybrid-pa1.toml"


def test_rpdos_stopped_with_sync_going_on_time_out_on_every_drive(tmp_path: Path) -> None:
    sim = build_sim(SimOptions(config=CONFIG, clock="lockstep", duration_s=0.5, out_dir=tmp_path, progress=False,
                               plots=False, frame_log=False,
                               extra_overrides={"drive_defaults": {"rpdo_timeout_ms": 5,
                                                                   "abort_connection_option": 3}}))
    stopped_at: list[float] = []

    def stop_rpdos(s: Any, k: int, now_s: float) -> bool:
        if k == 400 and not stopped_at:  # in motion: the RPDOs stop, SYNC and the heartbeat go on
            s.master.send_rpdos = lambda now: True
            stopped_at.append(now_s)
        return True

    try:
        sim.configure()
        assert [d.od.get(0x1400, 5) for d in sim.drives] == [5] * len(sim.drives)
        sim.arm()
        sim.post_cycle_hooks.append(stop_rpdos)
        sim.run(max_cycles=600)
        assert stopped_at
        for d in sim.drives:
            assert 0x8250 in d.emcy.active_errors, d.node_id
            assert d.state in (DriveState.QUICK_STOP_ACTIVE, DriveState.SWITCH_ON_DISABLED), (d.node_id, d.state)
        sim.shutdown()
        sim.close(release=False)
        faults = sim.summary(write=False)["faults"]
        timeouts = [f for f in faults if f.get("source") == "emcy" and f.get("code") == 0x8250]
        # the last RPDO went out in cycle 400: 5 ms = 10 cycles later every drive has timed out
        assert sorted(f["node"] for f in timeouts) == sorted(d.node_id for d in sim.drives), faults
        assert {f["cycle"] for f in timeouts} == {410}, timeouts
    finally:
        sim.close(release=False)
        sim.release()
