"""The emulated RMP firmware: modes, command semantics, watchdog, configuration, battery and
the status cycle, as tables where the behaviour is data (docs/protocol.md §4, §5, §7, §9, §13;
source keys such as ACFR-LOG in comments are those of its source table).

It sits between the bus and :class:`virtual_rmp.dynamics.Dynamics`: :meth:`Firmware.handle`
takes received frames (decoded with ``rmp_can.codec``), :meth:`Firmware.tick` turns the
current command into motor targets every 10 ms, and :meth:`Firmware.status_frames` builds
one cycle of payloads with ``rmp_can.codec``'s packers, in ``rmp_can.ids.STATUS_CYCLE_ORDER``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

from rmp_can import codec, ids
from rmp_can.errors import CodecError, ConfigurationError
from rmp_can.messages import (
    CONFIG_COMMANDS,
    MODES,
    MOTOR_TORQUE_WORDS,
    Command,
    StatusWord1,
    StatusWord2,
    both_sides,
)
from rmp_can.units import ModelProfile
from virtual_rmp.dynamics import Dynamics
from virtual_rmp.params import RMPParams

log = logging.getLogger(__name__)

# --- tables ---------------------------------------------------------------------------------

#: Operational-mode transitions: (mode, event) -> (new mode, guard or None). Events are the
#: config-16 values by name ("tractor", "balance", "power_down") and "shutdown" (0x412).
#: A pair not in the table is ignored (e.g. anything once powered down).
MODE_TRANSITIONS: dict[tuple[str, str], tuple[str, str | None]] = {
    ("disabled", "tractor"): ("tractor", None),
    ("disabled", "balance"): ("balance", "balance_allowed"),
    ("disabled", "power_down"): ("power_down", None),
    ("disabled", "shutdown"): ("power_down", None),
    ("tractor", "balance"): ("balance", "balance_allowed"),
    ("tractor", "power_down"): ("power_down", None),
    ("tractor", "shutdown"): ("power_down", None),
    ("balance", "tractor"): ("tractor", None),
    ("balance", "power_down"): ("power_down", None),
    ("balance", "shutdown"): ("power_down", None),
}
#: Config command 16 parameter -> event.
MODE_EVENTS: dict[int, str] = {1: "tractor", 2: "balance", 3: "power_down"}
#: What the motors do in each operational mode.
DYNAMICS_FOR_MODE: dict[str, str] = {"disabled": "off", "tractor": "tractor",
                                     "balance": "balance", "power_down": "off"}
#: Modes in which the motors are powered (unless the E-stop is open).
MOTOR_MODES = frozenset({"tractor", "balance"})

#: 0x680 status word bits the emulator drives (docs/protocol.md §4, ACFR-DEFS; their one
#: definition: rmp_can.messages;
#: plain ints here because IntFlag arithmetic is slow for a 100 Hz status cycle)
_SW1_MOTORS_ENABLED = int(StatusWord1.MOTORS_ENABLED)
_SW1_BALANCE_MODE = int(StatusWord1.BALANCE_MODE)
_SW1_EMPTY_BATTERY = int(StatusWord1.EMPTY_BATTERY_HAZARD)
_SW1_LOW_BATTERY = int(StatusWord1.LOW_BATTERY_HAZARD)
_SW2_ESTOP = both_sides(StatusWord2.ESTOP_OPEN)               # switch open, sides A and B
_SW2_LOW_BUS_VOLTAGE = both_sides(StatusWord2.LOW_BUS_VOLTAGE)

#: 0x400 contents: firmware build id of the capture and its undocumented slots, the last of
#: which counts up by 2 per frame (ACFR-LOG).
BUILD_ID = 0x07F0
HEADER_WORDS = (0x0504, 0x0D35)
HEADER_COUNTER_START = 0x0423

_I31 = 1 << 31

#: The command watchdog (FORUM, ACFR-DEFS RMP_COMMAND_TIMEOUT).
COMMAND_TIMEOUT_S = 0.4
#: How often the battery voltage reading is recomputed (s).
BATTERY_UPDATE_S = 0.1
#: Full scale of the 0..16 scale factors and of the current-limit factor.
SCALE_FULL = 16
CURRENT_LIMIT_FULL = 256


@dataclass
class FirmwareSettings:
    """Configuration-command state (docs/protocol.md §5). Power-on defaults: every scale at full
    (LIB reports the velocity scale starting at 3/4 on some units; set it if you need that)."""

    velocity_scale: int = SCALE_FULL
    acceleration_scale: int = SCALE_FULL
    turn_scale: int = SCALE_FULL
    gain_schedule: str = "light"
    current_limit_scale: int = CURRENT_LIMIT_FULL
    balance_lockout: bool = False


@dataclass
class SensorFaults:
    """What the status frames report instead of the plant (the node sets these from its
    :class:`~virtual_rmp.faults.FaultConfig` every cycle): ``frozen`` holds the integrators
    and wheel speeds at their values when it was set; ``pitch_rad``, ``battery_v`` and
    ``wheel_speed_mps`` replace the readings; ``integrator_jump_m`` is added to the wheel and
    fore/aft integrators."""

    frozen: bool = False
    pitch_rad: float | None = None
    battery_v: float | None = None
    wheel_speed_mps: float | None = None
    integrator_jump_m: float = 0.0
    #: (left, right, fore_aft, yaw counts, left, right wheel m/s) when the freeze began
    latch: tuple[int, int, int, int, float, float] | None = None

    @property
    def active(self) -> bool:
        return (self.frozen or self.pitch_rad is not None or self.battery_v is not None
                or self.wheel_speed_mps is not None or bool(self.integrator_jump_m))


class Firmware:
    """Modes, command handling, watchdog, battery and status payloads of one emulated RMP."""

    def __init__(self, dynamics: Dynamics, profile: ModelProfile, params: RMPParams, *,
                 mode: str = "balance", ui_heartbeat: bool = True) -> None:
        if mode not in MODES.values():
            raise ConfigurationError(f"unknown mode {mode!r}; choose one of "
                                     + ", ".join(MODES.values()))
        self.dyn = dynamics
        self.profile = profile
        self.params = params
        self.settings = FirmwareSettings()
        self.ui_heartbeat = ui_heartbeat
        if mode == "balance" and not profile.balancing:
            log.warning("%s does not balance; starting in tractor mode", profile.name)
            mode = "tractor"
        self.mode = mode
        # faults the node sets every cycle
        self.estop = False
        self.motors_off = False
        self.low_battery_fault = False
        self.sensor_faults = SensorFaults()
        # command state
        self.last_command: Command = Command(0, 0)
        self.last_command_s: float | None = None
        self.commands_received = 0
        self.bad_frames = 0
        self.watchdog_tripped = True      # nothing commanded yet
        # counters
        self.servo_frames = 0
        self._header_counter = HEADER_COUNTER_START
        # battery
        self.energy_used_wh = 0.0
        self.base_battery_v = params.battery_full_v
        self.ui_battery_v = params.ui_battery_v
        self._uptime_s = 0.0
        self._tick_key: tuple[object, ...] | None = None
        self._battery_due_s = 0.0
        self._apply_mode()
        self._bind_packers()

    # --- modes -----------------------------------------------------------------------------

    def _guard(self, name: str | None) -> bool:
        if name is None:
            return True
        if name == "balance_allowed":
            return self.profile.balancing and not self.settings.balance_lockout
        raise KeyError(name)

    def event(self, event: str) -> bool:
        """Apply a mode event through :data:`MODE_TRANSITIONS`; True if the mode changed."""
        entry = MODE_TRANSITIONS.get((self.mode, event))
        if entry is None:
            log.debug("mode event %r ignored in %s", event, self.mode)
            return False
        new, guard = entry
        if not self._guard(guard):
            log.info("mode event %r refused in %s (%s fails)", event, self.mode, guard)
            return False
        log.info("mode %s -> %s (%s)", self.mode, new, event)
        self.mode = new
        self._tick_key = None
        self._apply_mode()
        return True

    def _apply_mode(self) -> None:
        self.dyn.mode = DYNAMICS_FOR_MODE[self.mode] if self.motors_enabled else "off"

    @property
    def motors_enabled(self) -> bool:
        return self.mode in MOTOR_MODES and not self.estop and not self.motors_off

    # --- frames in -------------------------------------------------------------------------

    def handle(self, can_id: int, data: bytes, t_s: float) -> None:
        """One frame from the host: 0x413 command, 0x412 shutdown; others ignored."""
        if can_id == ids.COMMAND:
            try:
                cmd = codec.decode(can_id, data, self.profile, strict=False)
            except CodecError as exc:
                self.bad_frames += 1
                log.debug("bad command frame: %s", exc)
                return
            self.command(cmd, t_s)  # type: ignore[arg-type]
        elif can_id == ids.SHUTDOWN:
            try:
                codec.decode(can_id, data, self.profile)
            except CodecError:
                self.bad_frames += 1
                return
            self.event("shutdown")

    def command(self, cmd: Command, t_s: float) -> None:
        """Accept a 0x413: the motion fields always, the configuration command if any."""
        self.last_command = cmd
        self.last_command_s = t_s
        self.commands_received += 1
        self.watchdog_tripped = False
        if cmd.config_id:
            self.configure(cmd.config_id, cmd.config_param)

    def configure(self, config_id: int, param: int) -> None:
        """Apply one configuration command (docs/protocol.md §5 table)."""
        entry = CONFIG_COMMANDS.get(config_id)
        if entry is None:
            log.info("unknown configuration command %d ignored", config_id)
            return
        name, lo, hi = entry
        if name in ("velocity_scale", "acceleration_scale", "turn_scale") and param > hi:
            hi_b, lo_b = param >> 8, param & 0xFF       # Player writes the byte twice
            if hi_b == lo_b:
                param = lo_b
        if not lo <= param <= hi:
            log.info("configuration %s parameter %d outside [%d, %d] ignored", name, param,
                     lo, hi)
            return
        s = self.settings
        self._tick_key = None
        if name in ("velocity_scale", "acceleration_scale", "turn_scale"):
            setattr(s, name, param)
        elif name == "gain_schedule":
            s.gain_schedule = ("light", "tall", "heavy")[param]
        elif name == "current_limit_scale":
            s.current_limit_scale = param
            self.dyn.torque_limit_nm = self.params.max_wheel_torque_nm * param / CURRENT_LIMIT_FULL
        elif name == "balance_lockout":
            s.balance_lockout = bool(param)
        elif name == "operational_mode":
            self.event(MODE_EVENTS[param])
        elif name == "reset_integrators":
            self.dyn.reset_integrators(param)
        log.debug("config %s = %d", name, param)

    # --- every 10 ms -------------------------------------------------------------------------

    def tick(self, t_s: float) -> None:
        """Watchdog and motor targets at time ``t_s`` (s)."""
        last = self.last_command_s
        if last is None or t_s - last > COMMAND_TIMEOUT_S:
            if not self.watchdog_tripped:
                log.info("command watchdog: no 0x413 for %.1f s, ramping to zero",
                         COMMAND_TIMEOUT_S)
            self.watchdog_tripped = True
        cmd = self.last_command
        # what the targets depend on (plain values: a repeated command is a new, equal object)
        key = (cmd.velocity_counts, cmd.turn_counts, self.watchdog_tripped, self.estop,
               self.motors_off, self.mode)
        if key == self._tick_key:       # nothing changed since the last tick: same targets
            return
        self._tick_key = key
        p, prof, s = self.params, self.profile, self.settings
        self._apply_mode()
        accel = p.max_accel_mps2 * max(s.acceleration_scale, 1) / SCALE_FULL
        if self.watchdog_tripped or not self.motors_enabled:
            self.dyn.set_targets(0.0, 0.0, accel)
            return
        mv, mt = prof.max_velocity_counts, prof.max_turn_counts
        vc = cmd.velocity_counts
        vc = mv if vc > mv else (-mv if vc < -mv else vc)
        tc = cmd.turn_counts
        tc = mt if tc > mt else (-mt if tc < -mt else tc)
        v = vc * s.velocity_scale / SCALE_FULL / prof.velocity_cmd_counts_per_mps
        w = tc * s.turn_scale / SCALE_FULL / prof.turn_cmd_counts_per_radps
        self.dyn.set_targets(v, w, accel)

    def account(self, dt_s: float) -> None:
        """Battery use over ``dt_s`` (s): idle draw plus motor power; voltage sags with the
        charge used and with the load through the internal resistance."""
        p = self.params
        power = p.idle_power_w
        if self.dyn._mode != "off":
            power += self.dyn.wheel_power_w / p.motor_efficiency
        self.energy_used_wh += power * dt_s / 3600.0
        self._uptime_s += dt_s
        self._battery_due_s -= dt_s
        if self._battery_due_s > 0.0 and not self.low_battery_fault:
            return
        self._battery_due_s = BATTERY_UPDATE_S     # the voltage reading updates at 10 Hz
        frac = min(self.energy_used_wh / p.battery_capacity_wh, 1.0)
        v_oc = p.battery_full_v - (p.battery_full_v - p.battery_empty_v) * frac
        v = v_oc - p.battery_resistance_ohm * power / v_oc
        if self.low_battery_fault:
            v = min(v, p.battery_low_v - 1.0)
        self.base_battery_v = max(v, 0.0)
        # the 12 V-class UI battery: 0.1 V per hour of uptime (assumption)
        self.ui_battery_v = max(p.ui_battery_v - 0.1 * self._uptime_s / 3600.0, 1.4)

    # --- status out --------------------------------------------------------------------------

    def _bind_packers(self) -> None:
        order = ids.STATUS_CYCLE_ORDER if self.ui_heartbeat else \
            tuple(i for i in ids.STATUS_CYCLE_ORDER if i != ids.UI_HEARTBEAT)
        self._pack_cycle = codec.cycle_packer(order, self.profile)
        self._k_disp = self.profile.displacement_counts_per_m
        self._k_yaw = self.profile.yaw_counts_per_rad
        self._ui_counts_of: float | None = None
        self._ui_counts = 0

    def status_words(self) -> tuple[int, int, int]:
        """(0x680 mode word, status word 1, status word 2) for the current state."""
        p = self.params
        sw1 = _SW1_MOTORS_ENABLED if self.motors_enabled else 0
        if self.mode == "balance":
            sw1 |= _SW1_BALANCE_MODE
        sw2 = _SW2_ESTOP if self.estop else 0
        if self.base_battery_v < p.battery_low_v:
            sw1 |= _SW1_LOW_BATTERY
            sw2 |= _SW2_LOW_BUS_VOLTAGE
        if self.base_battery_v <= p.battery_empty_v:
            sw1 |= _SW1_EMPTY_BATTERY
        return 0x0004 | _HW_MODE[self.mode], sw1, sw2

    def status_frames(self) -> list[tuple[int, bytes]]:
        """One status cycle ``[(can_id, payload), ...]`` in the captured order; advances the
        servo-frame counter (uint16) first. 0x688 only when ``ui_heartbeat`` (CAN)."""
        self.servo_frames = sf = (self.servo_frames + 1) & 0xFFFF
        self._header_counter = hc = (self._header_counter + 2) & 0xFFFF
        prof = self.profile
        d = self.dyn
        kd = self._k_disp
        cl, cr, cf, cy = d.encoder_counts()   # exact ints: counts / k * k survives float64
        mode_word, sw1, sw2 = self.status_words()
        ui_v = self.ui_battery_v
        cmd = self.last_command
        th, om = d.th, d.om
        lw, rw = d.left_wheel_mps, d.right_wheel_mps
        wz = d.wz if d.realism is None else d.gyro_yaw_rate_radps     # the body's gyro
        base_v = self.base_battery_v
        sens = self.sensor_faults
        if sens.active:
            if sens.frozen:
                if sens.latch is None:
                    sens.latch = (cl, cr, cf, cy, lw, rw)
                cl, cr, cf, cy, lw, rw = sens.latch
            else:
                sens.latch = None
            jump = sens.integrator_jump_m
            if jump:
                j = round(jump * kd)
                cl, cr, cf = (((c + j + _I31) & 0xFFFFFFFF) - _I31 for c in (cl, cr, cf))
            if sens.pitch_rad is not None:
                th = sens.pitch_rad
            if sens.wheel_speed_mps is not None:
                lw = rw = sens.wheel_speed_mps
            if sens.battery_v is not None:
                base_v = sens.battery_v
        elif sens.latch is not None:
            sens.latch = None
        # clipped to what the int16 fields hold (73 rad, 98 m/s): a saturated reading
        head: tuple[int | float, ...] = (BUILD_ID, HEADER_WORDS[0], HEADER_WORDS[1], hc,
                73.0 if th > 73.0 else (-73.0 if th < -73.0 else th),
                73.0 if om > 73.0 else (-73.0 if om < -73.0 else om), 0.0, 0.0)
        if self.ui_heartbeat:
            if ui_v != self._ui_counts_of:           # the reading changes at 10 Hz at most
                self._ui_counts_of = ui_v
                self._ui_counts = round((ui_v - prof.ui_battery_offset_v)
                                        / prof.ui_battery_v_per_count)
            head += (0, 0, self._ui_counts, 0)
        return self._pack_cycle(
            *head, mode_word, sw1, sw2, 0,
            98.0 if lw > 98.0 else (-98.0 if lw < -98.0 else lw),
            98.0 if rw > 98.0 else (-98.0 if rw < -98.0 else rw),
            73.0 if wz > 73.0 else (-73.0 if wz < -73.0 else wz), sf,
            cl / kd, cr / kd, cf / kd, cy / self._k_yaw,
            d.left_torque_nm, d.right_torque_nm, *MOTOR_TORQUE_WORDS,
            self.mode, self.settings.gain_schedule, ui_v, base_v,
            cmd.velocity_counts, cmd.turn_counts, 0, 0)


#: 0x680 mode word low bits per mode (IRI: the "hardware" mode; capture 0x0005 = tractor).
_HW_MODE = {"disabled": 0, "tractor": 1, "balance": 2, "power_down": 3}

