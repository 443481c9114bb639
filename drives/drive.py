"""Drive side, the CiA-402 servo drive profile (an emulated Elmo drive, cyclic synchronous torque) on the slave core.

It owns the drive's objects - controlword/statusword 0x6040/0x6041, modes 0x6060/0x6061, target and actual torque
0x6071/0x6077 with max torque 0x6072 and rated torque 0x6076, position/velocity actual 0x6064/0x606C, abort
connection option 0x6007, the interpolation time period 0x60C2 (the set points' period) - and ties the three parts
of the profile to the slave core's hooks: the power state machine with its ramps and the holding brake
(`drives.device_control.DeviceControl`), the numerics of a cycle (`drives.axis.ServoAxis`), and the reactions to
lost communication and to a failing sensor. Every CiA-301 service (NMT, SYNC, PDO, SDO, heartbeat, EMCY) is
`drives.slave.SlaveNode`'s: this module handles no frame itself. Written from CiA-402, never from
`hilgate.fieldbus`; it reads no clock (time comes in as `now_s`), does not log, and never raises out of
`on_frame`/`tick` for bad input.
"""

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar, overload

import can

from drives.axis import ServoAxis
from drives.axis_effects import EffectsServoAxis
from drives.cia402 import Command, DriveState
from drives.device_control import MODE_CST, DeviceControl
from drives.load import AxisLoad
from drives.od import INTEGER16, UNSIGNED16, ObjectDictionary, OdEntry, Writer
from drives.pdo_engine import Apply, ProcessBinding
from drives.protocol import EmcyCode, FrameData, SdoAbortCode
from drives.schedule import EPS_S
from drives.slave import SlaveCounters, SlaveNode
from hilgate.configio import param
from hilgate.errors import ConfigError

# Choices where the specifications leave room (documented once here):
# - Motor holding brake (`DriveParameters.holding_brake`, the load's optional `set_holding_brake`): released
#   exactly while the power stage drives the motor - OPERATION ENABLED, and QUICK STOP ACTIVE / FAULT REACTION
#   ACTIVE while their braking ramp (or the quick stop hold) runs - engaged in every other state, at power-on
#   and reset node. Not to be confused with the braking ramps below (the servo decelerating the motor).
# - Braking for a torque drive. Every "slow down" of 0x605A/0x605B/0x605C/0x605D/0x605E is a velocity-damping
#   braking torque  tau = -D * (omega + w_i * integral of omega since the ramp began)  (D =
#   `DriveParameters.braking_damping_nms`, w_i = `braking_integral_per_s`: a PI velocity loop toward standstill,
#   whose integral holds a constant load such as a carriage under gravity), clipped to the torque limit
#   (min of 0x6072 and the motor peak) for the ramp options (slow down ramp / quick stop ramp) and to the motor
#   peak for the current/voltage-limit options. It ends at standstill (|omega| <= standstill_velocity_rad_s) or
#   after brake_timeout_s, whichever comes first. Option 0 ("disable drive function") is torque off at once.
# - 0x6007 abort connection option acts on loss of SYNC (EMCY 0x8100), loss of the master's heartbeat (EMCY
#   0x8130), an RPDO timeout (EMCY 0x8250), NMT stop and NMT reset communication, when the drive is in
#   OPERATION ENABLED (where a lost command would leave torque on the motor). The loss EMCY is sent in every
#   state. 1 = fault (transition 13),
#   2 = disable voltage command (transition 9), 3 = quick stop command (transition 11).
# - Controlword: evaluated on every write (SDO, or an RPDO applied on SYNC) - level-triggered, except fault
#   reset (rising edge of bit 7). An RPDO is applied on a SYNC only if a new one came since the last SYNC.
# - Statusword bit 10 (target reached): in CST, the demanded torque is applied unclipped; while braking (halt,
#   quick stop) it means standstill. Bit 11: the torque was clipped. Bit 12: the drive follows the target.
# - Torque actual 0x6077 reports the torque applied over the last period (the TPDO is sampled before the new
#   torque is applied), as the drive sees it: its current times the nominal torque constant. Velocity actual
#   0x606C is the drive's own estimate from its quantised positions (`velocity_from_positions`; else the
#   load's velocity quantised to counts/s). The bench effects (encoder, velocity estimate, current loop, motor
#   torque, SYNC jitter) are the `DriveParameters` fields after `holding_brake`, modelled in
#   `drives.axis_effects`; `IDEAL_DRIVE` switches them all off.
# - SYNC counter: the project's EDS has no 0x1019, so a SYNC carries no data; one with a counter byte is not
#   processed and is signalled (EMCY 0x8240, `drives.sync`). An EDS with 0x1019 = 2..240 makes the counter
#   byte required and its value is ignored. SYNC start value 0x1800.6 is checked (0..240, fixed while the TPDO
#   exists) and has no effect. SYNC window 0x1007 is only stored (the drive always answers at once).
# - RPDO deadline monitoring: an RPDO with an event timer (0x1400+n sub-index 5, ms) that is not received for
#   that time after its first reception has timed out (`drives.pdo_engine`): EMCY 0x8250 and the 0x6007
#   reaction, as for a lost SYNC.

_SUPPORTED_MODES = (0, MODE_CST)
_OPERATION_ENABLED = DriveState.OPERATION_ENABLED
_MAP_CONTROLWORD = 0x6040_00_10  # mapping entries (index, sub-index, bits) of the default RPDO
_MAP_TARGET_TORQUE = 0x6071_00_10
_CONTROLWORD_AND_TORQUE = struct.Struct("<Hh")
_T = TypeVar("_T")


@dataclass(frozen=True)
class DriveParameters:
    """Behaviour of the emulated drive that no CANopen object sets (the emulation's own choices)."""

    sync_timeout_periods: float = param(
        3.0, doc="SYNC is lost when none came for this many communication cycle periods (0x1006)",
        unit="periods", range=(1.0, 1000.0))
    braking_damping_nms: float = param(
        0.5, doc="D of the braking torque -D*omega for quick stop / fault reaction / halt; D*T/J < 2 keeps "
        "the discrete brake stable (0.5 with T = 0.5 ms suits rotor+link inertias above 1.3e-4 kg m^2)",
        unit="N*m*s/rad", range=(0.0, 1000.0))
    braking_integral_per_s: float = param(
        20.0, doc="w_i of the braking velocity loop -D*(omega + w_i*integral omega): with it a ramp reaches "
        "standstill against a constant load (damping alone lets a load of tau sink at tau/D); 0 = damping only. "
        "Overdamped with D = 0.5 for inertias up to D/(4 w_i) = 6e-3 kg m^2, slower beyond",
        unit="1/s", range=(0.0, 1000.0))
    standstill_velocity_rad_s: float = param(
        0.02, doc="below this speed a braking ramp is complete", unit="rad/s", range=(0.0, 100.0))
    brake_timeout_s: float = param(
        2.0, doc="a braking ramp that has not reached standstill ends (torque off) after this time",
        unit="s", range=(0.0, 3600.0))
    sdo_timeout_s: float = param(
        1.0, doc="segmented SDO transfer aborted (0x05040000) when the client is silent this long",
        unit="s", range=(0.001, 3600.0))
    initialisation_time_s: float = param(
        0.0, doc="time the drive stays in NOT READY TO SWITCH ON after power-on / reset node (transition 1)",
        unit="s", range=(0.0, 60.0))
    sync_bank: bool = param(
        True, doc="the emulator handles the SYNC of a bus whose drives are all in the plain cyclic configuration "
        "in one loop (drives.bank); frames, counters and the plant's trajectory are the same either way. False = "
        "the per-node path only (for comparisons); a bus is banked only when every drive on it has it on")
    holding_brake: bool = param(
        True, doc="motor holding brake: engaged whenever the power stage is off (released in OPERATION "
        "ENABLED and while a quick stop / fault reaction ramp or the quick stop hold drives the motor); "
        "acts on loads that have set_holding_brake; False = a motor without a brake (never called)")

    # -- the bench effects (drives.axis_effects): each on by default at a realistic value, each off exactly at
    #    the value IDEAL_DRIVE gives it; their sources are stated in each doc ----------------------------------
    effects_seed: int = param(
        0, doc="seed of each drive's own draws (torque-constant factor, ripple / cogging / encoder phases, "
        "encoder noise, SYNC jitter), mixed with the node id: same seed and node, same drive; one stream per "
        "effect, so that changing one effect does not reshuffle the others", range=(0, 2**63 - 1))
    velocity_from_positions: bool = param(
        False, doc="velocity actual 0x606C (and the braking loop's velocity) estimated as a servo drive does, "
        "from the drive's own quantised encoder positions: the difference of consecutive positions over the "
        "sampling period, through a first-order low-pass (velocity_filter_hz). The drive samples at each "
        "SYNC, the instants where the plant has a state (it steps one period at a time): at 2 kHz one count "
        "per period is 0.77 rad/s (a drive's own 10 kHz velocity loop differences over 0.1 ms, 3.8 rad/s a "
        "count, and filters harder). False = the plant's true velocity rounded to counts/s (an ideal "
        "tachometer). Off by default, its realistic value in DRIVE_EFFECTS_OFF_BY_DEFAULT: the seed's C3 gains do "
        "not survive it (PA1 seed 1, the whole trajectory: torque at its limit in 21 % of the samples, torque "
        "s.d. at rest 0.74-0.96 N m, 2.16 mm position RMSE against 0.42 mm, and with Stribeck friction the "
        "platform guard faults at 6.6 s; C1 is unaffected). hilgate effects runs it as an effect")
    velocity_filter_hz: float = param(
        200.0, doc="cut-off of the first-order low-pass on the position difference (exact discretisation, "
        "alpha = 1 - exp(-2 pi f T)). Stated assumption: a tenth of the 2 kHz SYNC rate. Servo drives filter "
        "their velocity feedback so (a first-order low-pass of settable cut-off: e.g. Synapticon's object "
        "0x2021; Moog DS2110's default is a quarter of its 2.5 kHz velocity sampling rate, 625 Hz); it lags "
        "0.8 ms, passes 47 % of a one-count step "
        "per period, and leaves 0.12 rad/s rms of quantisation noise at 16384 counts/turn (alpha sigma / T "
        "sqrt(2 / (2 - alpha)), sigma = 0.29 count; a drive sampling faster gives about the same, 2 pi f "
        "sigma = 0.14 rad/s: below the sampling rate the noise depends on f only). Controllers with a high "
        "derivative gain are sensitive to it",
        unit="Hz", range=(1.0, 1.0e5))
    encoder_noise_counts: float = param(
        0.05, doc="standard deviation of a Gaussian noise on the encoder angle before quantisation (edge "
        "jitter of the quadrature signals: near an edge the count flickers by one); stated assumption; 0 = "
        "none", unit="counts", range=(0.0, 10.0))
    encoder_cyclic_error_counts: float = param(
        0.1, doc="amplitude of the encoder's cyclic (interpolation) error, sinusoidal with the period of one "
        "quadrature signal cycle (4 counts: 16384 counts/turn in quadrature mode are 4096 lines, seed 001), "
        "phase drawn per drive: the edges of a quadrature encoder are not evenly spaced (phase and duty-cycle "
        "tolerances of its two channels); stated assumption; 0 = none", unit="counts", range=(0.0, 2.0))
    current_loop_bandwidth_hz: float = param(
        2000.0, doc="closed-loop bandwidth of the drive's current (torque) loop, modelled as a first-order lag "
        "(time constant 1/(2 pi f) = 80 us at 2 kHz) behind current_loop_delay_s; the torque over each period "
        "is the exact mean of that response (see drives.axis_effects). Stated assumption: a digital current "
        "loop sampled at 20 kHz (the Elmo Gold current-loop sampling time of 50 us) on a low-inductance flat "
        "motor is tuned to 2-4 kHz; 0 = ideal (the current follows its reference at once)",
        unit="Hz", range=(0.0, 1.0e5))
    current_loop_delay_s: float = param(
        75.0e-6, doc="transport delay between the drive applying the RPDO's target torque (at SYNC) and the "
        "current loop acting on it: 1.5 current-loop samples at 20 kHz (one sample of computation, half a PWM "
        "update period: the usual delay of a digital current loop), stated assumption; 0 = none; with "
        "sync_jitter_s it must stay below the control period (checked when a rig file is loaded)",
        unit="s", range=(0.0, 1.0e-3))
    torque_constant_nm_a: float = param(
        0.1, doc="the motor's nominal torque constant Kt, with which the drive turns the target torque into a "
        "current command and reports torque actual 0x6077 from its current; stated assumption of the order of "
        "the Maxon EC 90 flat windings (about 0.07-0.2 N*m/A over their 24-48 V variants): only its product "
        "with peak_current_a acts on the motor", unit="N*m/A", range=(1.0e-4, 100.0))
    peak_current_a: float = param(
        15.0, doc="the drive's peak current limit: the torque command is clipped to peak current x Kt as well "
        "as to 0x6072 (15 A x 0.1 N*m/A = 1.5 N*m nominal: the seed's limit, set in the drive as its current "
        "limit); 0 = no current limit of its own (0x6072 and the motor peak only)", unit="A",
        range=(0.0, 1000.0))
    torque_constant_tolerance_rel: float = param(
        0.05, doc="each motor's true torque constant is Kt x (1 + u x this), u uniform in [-1, 1] drawn per "
        "drive: the drive commands current with the nominal Kt, the motor gives the true one. Stated "
        "assumption: +-5 %, the order of catalogue motor-constant tolerances; 0 = every motor exactly "
        "nominal. (The true torque never exceeds the motor's peak torque, the plant's bound.)",
        unit="1", range=(0.0, 0.3))
    motor_pole_pairs: int = param(
        12, doc="pole pairs of the motor (Maxon EC 90 flat datasheet: 12); sets the torque ripple's order "
        "(6 per electrical period: 72 per turn) and, with motor_slots, the cogging order", range=(1, 200))
    motor_slots: int = param(
        18, doc="stator slots of the motor: cogging has lcm(2 x pole pairs, slots) periods per turn (72 with "
        "12 pole pairs); stated assumption (the datasheet gives no slot count: 18 slots is a usual "
        "concentrated winding for 24 poles)", range=(1, 1000))
    torque_ripple_rel: float = param(
        0.01, doc="relative amplitude of the motor's torque ripple under sinusoidal commutation, at 6 x the "
        "electrical frequency, phase drawn per drive: tau x (1 + r sin(6 p theta + phi)); stated assumption "
        "(about 1 % for a sine-commutated slotted PM motor); 0 = none", unit="1", range=(0.0, 0.5))
    cogging_torque_nm: float = param(
        0.01, doc="amplitude of the motor's cogging (detent) torque, a function of the rotor angle only, "
        "applied while the power stage is on (with it off, torque is 0 and the holding brake holds the "
        "motor), phase drawn per drive; stated assumption: about 1 % of the EC 90 flat's continuous torque "
        "(the datasheet gives none); 0 = none", unit="N*m", range=(0.0, 1.0))
    sync_jitter_s: float = param(
        20.0e-6, doc="the drive's sampling instant lags the SYNC grid by an offset drawn uniformly in [0, "
        "this) each SYNC: position actual 0x6064 is latched then (the rotor moved on by its velocity x the "
        "offset) and the new torque reaches the current loop that much later. Stated assumption: a real-time "
        "master's SYNC send latency plus a frame in progress on the bus, tens of us; 0 = none",
        unit="s", range=(0.0, 1.0e-3))

    def has_effects(self) -> bool:
        """Whether any bench effect is on (else the drive is the ideal one: `IDEAL_DRIVE`)."""
        ideal = IDEAL_DRIVE
        return any(getattr(self, name) != value for name, value in ideal.items())

    def check_period(self, period_s: float) -> None:
        """Raise ConfigError (naming the key) if the current-loop delay and the SYNC jitter do not fit in one
        control period `period_s` (the torque of a period must change within it)."""
        if self.current_loop_delay_s + self.sync_jitter_s >= period_s:
            raise ConfigError(
                f"[emulated_drive] current_loop_delay_s (={self.current_loop_delay_s:g}) + sync_jitter_s "
                f"(={self.sync_jitter_s:g}) must be < the control period ({period_s:g} s)")


# The bench effects that are off by default, at their realistic values, by effect (the effects study turns each on
# with these; see each field's doc for why it is off by default).
DRIVE_EFFECTS_OFF_BY_DEFAULT: dict[str, dict[str, Any]] = {
    "velocity_estimate": {"velocity_from_positions": True},
}

# Every bench effect of DriveParameters off: the `[emulated_drive]` overrides of the ideal drive (the plant's
# true velocity rounded to counts/s, the target torque applied exactly, sampling on the SYNC grid). The one
# documented way to switch all drive effects off: `DriveParameters(**IDEAL_DRIVE)`, or in a rig file / on the
# command line each as `--set emulated_drive.KEY=VALUE` (tests/integration/test_golden.py, the effects study).
IDEAL_DRIVE: dict[str, Any] = {
    "velocity_from_positions": False,
    "encoder_noise_counts": 0.0,
    "encoder_cyclic_error_counts": 0.0,
    "current_loop_bandwidth_hz": 0.0,
    "current_loop_delay_s": 0.0,
    "peak_current_a": 0.0,
    "torque_constant_tolerance_rel": 0.0,
    "torque_ripple_rel": 0.0,
    "cogging_torque_nm": 0.0,
    "sync_jitter_s": 0.0,
}


@dataclass(slots=True)
class DriveCounters(SlaveCounters):
    """Frames and events of one drive: the slave core's, and the drive's own."""

    load_errors: int = 0  # the load returned a non-finite state (sensor fault) or one of its calls raised
    holding_brake_engagements: int = 0  # the holding brake engaged after being released


class _Delegated(Generic[_T]):
    """A read-only attribute of the drive that one of its parts holds (`axis` or `control`)."""

    def __init__(self, part: str, name: str) -> None:
        self._part, self._name = part, name

    @overload
    def __get__(self, drive: None, owner: type) -> _Delegated[_T]: ...

    @overload
    def __get__(self, drive: object, owner: type) -> _T: ...

    def __get__(self, drive: object | None, owner: type) -> Any:
        if drive is None:
            return self
        return getattr(getattr(drive, self._part), self._name)


class EmulatedDrive(SlaveNode):
    """One emulated Elmo drive (CiA-402 servo drive, cyclic synchronous torque) on one CAN bus.

    Inputs: those of `SlaveNode` (`on_frame` / `handlers()`, `tick`, inside the cycle). Outputs: frames through
    `send(msg)`, torque on `load.apply_torque()`, the holding brake on `load.set_holding_brake()` (if the load
    has it) and in `holding_brake_engaged` (the brake output; always False without `params.holding_brake`);
    `state` and `transition_history`, and the process values (`statusword`, `position_actual`, `torque_nm`,
    ...; read-only here, held by `axis`). Test hooks: `inject_fault(code)`, `set_silent(flag)`.

    Constructor arguments: `node_id` 1..127; `od` a template `ObjectDictionary` (copied for this node), a
    `canopen.ObjectDictionary` or an EDS path; `load` the motor's `AxisLoad`; `send` e.g. `bus.send`;
    `counts_per_turn` the encoder resolution; `peak_torque_nm` the motor's peak torque; `fd` send PDOs as
    CAN FD frames (and allow PDOs up to 64 bytes); `params` the emulation's own `DriveParameters`.
    Raises ConfigError for an invalid node id or resolution.
    """

    counters: DriveCounters

    __slots__ = ("axis", "control", "load", "params", "counts_per_turn", "peak_torque_nm", "_sync_period_s")

    # the process values (held by the axis) and the CiA-402 state (held by device control), read-only
    controlword: _Delegated[int] = _Delegated("axis", "controlword")
    statusword: _Delegated[int] = _Delegated("axis", "statusword")
    target_torque: _Delegated[int] = _Delegated("axis", "target_torque")
    torque_actual: _Delegated[int] = _Delegated("axis", "torque_actual")
    position_actual: _Delegated[int] = _Delegated("axis", "position_actual")
    velocity_actual: _Delegated[int] = _Delegated("axis", "velocity_actual")
    torque_nm: _Delegated[float] = _Delegated("axis", "torque_nm")
    mode_of_operation: _Delegated[int] = _Delegated("axis", "mode_of_operation")
    mode_display: _Delegated[int] = _Delegated("axis", "mode_display")
    state: _Delegated[DriveState] = _Delegated("control", "state")
    transition_history: _Delegated[deque[tuple[int, float]]] = _Delegated("control", "transition_history")
    holding_brake_engaged: _Delegated[bool] = _Delegated("control", "holding_brake_engaged")

    def __init__(
        self,
        node_id: int,
        od: ObjectDictionary | str | Path | Any,
        load: AxisLoad,
        send: Callable[[can.Message], None],
        *,
        counts_per_turn: int = 16384,
        peak_torque_nm: float = 1.5,
        fd: bool = False,
        params: DriveParameters | None = None,
    ) -> None:
        params = params or DriveParameters()
        counters = DriveCounters()
        axis_args: dict[str, Any] = dict(
            counts_per_turn=counts_per_turn, peak_torque_nm=float(peak_torque_nm),
            braking_damping_nms=params.braking_damping_nms, standstill_velocity_rad_s=params.standstill_velocity_rad_s,
            braking_integral_per_s=params.braking_integral_per_s, clock=self)
        # the bench drive when any effect is on; with every effect off, the ideal axis (exactly the same numbers)
        self._sync_period_s = 0.0  # 0x1006 (s; 0 = not set), as the SYNC consumer last told it
        self.axis = axis = (EffectsServoAxis(load, counters, node_id=node_id, params=params, **axis_args)
                            if params.has_effects() else ServoAxis(load, counters, **axis_args))
        super().__init__(
            node_id, od, send, fd=fd, counters=counters,
            process=ProcessBinding(owner=axis, writer_of=self._pdo_writer_of, fused_apply=self._fused_rpdo),
            sync_timeout_periods=params.sync_timeout_periods, sdo_timeout_s=params.sdo_timeout_s)
        if counts_per_turn <= 0:
            raise ConfigError(f"counts_per_turn (={counts_per_turn}) must be > 0")
        if not peak_torque_nm > 0.0:
            raise ConfigError(f"peak_torque_nm (={peak_torque_nm}) must be > 0")
        self.load = load
        self.params = params
        self.counts_per_turn = counts_per_turn
        self.peak_torque_nm = float(peak_torque_nm)
        # the load's holding brake is looked up once (a load without set_holding_brake has none)
        self.control = DeviceControl(
            self, axis, peak_torque_nm=self.peak_torque_nm, brake_timeout_s=params.brake_timeout_s,
            holding_brake=params.holding_brake, set_holding_brake=getattr(load, "set_holding_brake", None))
        self._inputs = axis.sample
        self._outputs = self.control.apply_torque
        self._install_drive_hooks()

    def inject_fault(self, error_code: int, now_s: float | None = None) -> None:
        """Test hook: internal error `error_code` -> EMCY, 0x603F/0x1001/0x1003, fault reaction, FAULT."""
        t = self.latest_time_s if now_s is None else now_s
        self.emcy.signal(int(error_code) & 0xFFFF)
        self.control.fault(int(error_code) & 0xFFFF, t)

    # ======================================================================================================
    # the slave core's hooks, and what device control sets of it
    # ======================================================================================================
    def _powering_on(self, now_s: float) -> None:
        self.control.set_holding_brake(True, tell_load=True)  # the one call without a change: the load's state

    def _reset_application(self, now_s: float) -> None:
        axis = self.axis
        axis.reset_effects()
        axis.target_torque = 0
        axis.mode_of_operation = axis.mode_display = int(self.od.entry(0x6060, 0).default)
        self._refresh_torque_scale()
        self._refresh_setpoint_period()  # (0x60C2 back at its default)
        self.control.reset(now_s)
        init_s = self.params.initialisation_time_s
        if init_s > 0.0:
            self._application_deadline_s = now_s + init_s - EPS_S
        else:
            self._application_deadline_s = float("inf")
            self.control.enter(DriveState.SWITCH_ON_DISABLED, (1,), now_s)

    def _application_timer(self, now_s: float) -> None:
        if self.control.state is DriveState.NOT_READY_TO_SWITCH_ON:  # not if a fault came first
            self.control.enter(DriveState.SWITCH_ON_DISABLED, (1,), now_s)

    def _profile_tick(self, now_s: float) -> None:
        self.control.brake_step(now_s)

    def _cycle_period_changed(self, period_s: float) -> None:
        self._sync_period_s = period_s
        self._refresh_setpoint_period()

    def _refresh_setpoint_period(self) -> None:
        self.axis.set_cycle_period(self.setpoint_period_s)

    @property
    def setpoint_period_s(self) -> float:
        """The period of the torque set points, which the axis's numerics use (s): the interpolation time period
        0x60C2 (sub 1 value x 10^(sub 2 index) s) when its value is not 0, else the communication cycle period
        0x1006; 0 when neither is set (the axis then measures the time between SYNCs)."""
        od = self.od
        if (0x60C2, 1) in od and (0x60C2, 2) in od:
            value = int(od.get(0x60C2, 1))
            if value:
                return value * 10.0 ** int(od.get(0x60C2, 2))
        return self._sync_period_s

    def _input_failed(self) -> None:
        """The load returned a non-finite state or failed: a sensor fault."""
        self.counters.load_errors += 1
        if not self.control.faulted:
            self.inject_fault(EmcyCode.SENSOR, self.now_s)

    def _react_to_connection_loss(self, code: int, now_s: float, *, signalled: bool) -> None:
        """The 0x6007 reaction, in OPERATION ENABLED only."""
        control = self.control
        if control.state is not _OPERATION_ENABLED:
            return
        option = int(self.od.get(0x6007, 0))
        if option == 1:
            if not signalled:
                self.emcy.signal(code)
            control.fault(code, now_s)
        elif option == 2:
            control.command(Command.DISABLE_VOLTAGE, now_s)
        elif option == 3:
            control.command(Command.QUICK_STOP, now_s)

    def _keeps_communication_errors(self) -> bool:
        return self.control.faulted

    def _errors_changed(self) -> None:
        self.control.update_statusword()

    def _set_busy(self, busy: bool) -> None:
        """Device control: a braking ramp runs (stepped on every tick) or not."""
        self._busy = busy
        self._refresh_due()

    def _set_outputs(self, outputs: Callable[[], None]) -> None:
        """Device control: what a SYNC applies after its RPDOs (the CST step while the torque follows)."""
        self._outputs = outputs

    def _refresh_torque_scale(self) -> None:
        self.axis.set_torque_scale(int(self.od.get(0x6076, 0)), int(self.od.get(0x6072, 0)))

    # ======================================================================================================
    # object dictionary hooks and PDO writers of the profile
    # ======================================================================================================
    def _install_drive_hooks(self) -> None:
        hook = self.hook
        axis = self.axis
        hook(0x6040, 0, reader=lambda: axis.controlword, writer=self._sdo_controlword, attr="controlword")
        hook(0x6041, 0, reader=lambda: axis.statusword, attr="statusword")
        hook(0x6060, 0, reader=lambda: axis.mode_of_operation, writer=self._write_mode, attr="mode_of_operation")
        hook(0x6061, 0, reader=lambda: axis.mode_display, attr="mode_display")
        hook(0x6064, 0, reader=self._fresh_position, attr="position_actual")
        hook(0x606C, 0, reader=self._fresh_velocity, attr="velocity_actual")
        hook(0x6071, 0, reader=lambda: axis.target_torque, writer=self._sdo_target_torque, attr="target_torque")
        hook(0x6072, 0, writer=self._setting_writer(0x6072, 0, self._torque_setting_changed))
        hook(0x6076, 0, writer=self._setting_writer(0x6076, 0, self._torque_setting_changed))
        hook(0x6077, 0, reader=lambda: axis.torque_actual, attr="torque_actual")
        hook(0x60C2, 1, writer=self._setting_writer(0x60C2, 1, self._refresh_setpoint_period))
        hook(0x60C2, 2, writer=self._setting_writer(0x60C2, 2, self._refresh_setpoint_period))

    def _pdo_writer_of(self, e: OdEntry) -> Callable[[Any], None] | None:
        if e.index == 0x6040 and e.subindex == 0:
            return self._controlword_from_pdo
        if e.index == 0x6071 and e.subindex == 0:
            return self._target_torque_from_pdo
        return None

    def _controlword_from_pdo(self, value: int) -> None:
        control = self.control
        if value != control.evaluated_controlword:  # (the usual case: the same command again)
            control.write_controlword(value, self.now_s)

    def _target_torque_from_pdo(self, value: int) -> None:
        self.axis.target_torque = value

    def _fused_rpdo(self, entries: list[int]) -> Apply | None:
        """The default RPDO (controlword, target torque) in one call: what `_controlword_from_pdo` and
        `_target_torque_from_pdo` do with the two values."""
        types = (self.od.entry(0x6040, 0).data_type, self.od.entry(0x6071, 0).data_type)
        if entries != [_MAP_CONTROLWORD, _MAP_TARGET_TORQUE] or types != (UNSIGNED16, INTEGER16):
            return None
        unpack = _CONTROLWORD_AND_TORQUE.unpack_from
        axis = self.axis
        control = self.control
        write_controlword = control.write_controlword

        def apply(data: FrameData) -> None:
            controlword, torque = unpack(data)
            if controlword != control.evaluated_controlword:
                write_controlword(controlword, self.now_s)
            axis.target_torque = torque

        return apply

    # -- writers: each returns 0 (accepted; the dictionary then stores the value) or an abort code ---------
    def _sdo_controlword(self, value: int, now_s: float) -> int:
        self.control.write_controlword(value, now_s)
        return 0

    def _sdo_target_torque(self, value: int, now_s: float) -> int:
        self.axis.target_torque = value
        self.control.apply_torque()
        return 0

    def _write_mode(self, value: int, now_s: float) -> int:
        if value not in _SUPPORTED_MODES:
            return SdoAbortCode.INVALID_VALUE  # 0x6502: cyclic synchronous torque only
        self.axis.mode_of_operation = self.axis.mode_display = value
        self.control.refresh_cst()
        self.control.apply_torque()
        return 0

    def _setting_writer(self, index: int, sub: int, changed: Callable[[], None]) -> Writer:
        """A writer that stores the value first (its range is the EDS's, checked before), then calls `changed`,
        which reads it from the dictionary."""
        def write(value: int, now_s: float) -> int:
            self.od.set(index, sub, value)
            changed()
            return 0

        return write

    def _torque_setting_changed(self) -> None:
        """0x6072 or 0x6076 written: the new scale and limit, on the torque applied now."""
        self._refresh_torque_scale()
        self.control.apply_torque()

    def _fresh_position(self) -> int:
        if not self.axis.refresh():
            self._input_failed()
        return self.axis.position_actual

    def _fresh_velocity(self) -> int:
        if not self.axis.refresh():
            self._input_failed()
        return self.axis.velocity_actual
