"""The campaign's scenarios: each fault, the rig it runs on, and its designed outcome.

Every scenario names its :class:`~tests.faultlab.records.Outcome` and, for a safety stop, the
:class:`aopi_hw.control.safety.SafetyFault` that must latch and the window (robot's side of the
wire, from the fault's onset) within which the robot must receive its first zero command.
The windows follow from the design, not from measurements:

- *stale data* (status silent, bus-off, a required message lost): a message older than the
  driver's 100 ms limit, seen at the next 30 Hz tick (<= 33 ms), after the last cycle
  (<= 10 ms): 100 + 33 + 10 ms, rounded up to 160 ms in lockstep; 250 ms in real time
  (issue 14's bound, with room for the scheduler on a loaded 2-core machine);
- *implausible or undecodable data, E-stop, motors off*: the next cycle (<= 10 ms) at the
  next tick (<= 33 ms): 60 ms in lockstep, 250 ms in real time;
- *frozen encoders* (stall): the 300 ms stall window (:class:`rmp_can.status.Plausibility`)
  + the same 43 ms: 400 ms in both rigs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from tests.faultlab.records import ONSET_S, PTY_ONSET_S, Outcome

STALE_WINDOW_S = 0.16
NEXT_CYCLE_WINDOW_S = 0.06
STALL_WINDOW_S = 0.4
PTY_WINDOW_S = 0.25

SAFETY_STOP = Outcome.SAFETY_STOP


@dataclass(frozen=True)
class LockstepSpec:
    """One lockstep scenario (times on the emulator's clock, s)."""

    name: str
    fault: str
    faults: dict[str, Any] = field(default_factory=dict)      # emulator FaultConfig
    live: dict[str, Any] = field(default_factory=dict)        # ... changed at onset_s
    #: onset; None for faults present during the whole run
    onset_s: float | None = ONSET_S
    extra_delay_s: float = 0.0
    expect: Outcome = Outcome.GOAL
    #: for a safety stop: the SafetyFault value, a word its detail must hold, the window
    stop_fault: str | None = None
    stop_detail: str | None = None
    zero_within_s: float | None = None
    tamper: str | None = None                          # tests.faultlab.tamper kind, at onset_s
    tamper_s: float = math.inf                         # ... for this long
    teleop: bool = False
    stall: tuple[float, float] | None = None           # (at_s, seconds): one pause
    hog: tuple[float, float, float] | None = None       # (from_s, to_s, work_s per tick)
    estop: tuple[float, float] | None = None            # (pressed_s, released_s)
    seed: int = 7


def _stop(name: str, fault: str, stop_fault: str, window: float | None,
          detail: str | None = None,
          **kw: Any) -> LockstepSpec:
    return LockstepSpec(name, fault, expect=SAFETY_STOP, stop_fault=stop_fault,
                        stop_detail=detail, zero_within_s=window, **kw)


def lockstep_specs() -> list[LockstepSpec]:
    from virtual_rmp.faults import burst
    on = ONSET_S
    stale, nxt = STALE_WINDOW_S, NEXT_CYCLE_WINDOW_S
    return [
        # --- harmless: the driver absorbs them, the run reaches its goal
        LockstepSpec("drop_10pct", "10% of status frames dropped", {"drop_fraction": 0.1},
                     onset_s=None),
        LockstepSpec("delay_50ms", "frames delayed 50 ms for 2 s",
                     {"delay_s": 0.05, "delay_bursts": [burst(on, 2.0)]}, extra_delay_s=0.05),
        LockstepSpec("duplicate", "30% of frames duplicated", {"duplicate_fraction": 0.3},
                     onset_s=None),
        LockstepSpec("reorder", "20% of frames reordered", {"reorder_fraction": 0.2},
                     onset_s=None),
        LockstepSpec("stall_200ms", "control process paused 200 ms", stall=(on, 0.2)),
        LockstepSpec("stall_1s_watchdog", "control process paused 1 s (robot's watchdog)",
                     stall=(on, 1.0)),
        # --- stale data: latched
        # (the first run of ~10 lost frames comes at a random moment after the onset:
        # no window from the onset; the latency from the data going stale is reported)
        _stop("drop_50pct", "50% of status frames dropped from 3 s on", "stale_state", None,
              live={"drop_fraction": 0.5}),
        _stop("silent_300ms", "3 bursts of 300 ms with no status", "stale_state", stale,
              "no complete status cycle",
              faults={"silent_bursts": [burst(on, 0.3), burst(on + 2.0, 0.3),
                                        burst(on + 4.0, 0.3)]}),
        _stop("status_lost", "status lost for good (cable cut, RX side)", "stale_state", stale,
              "no complete status cycle", faults={"silent_bursts": [burst(on, 1e6)]}),
        _stop("bus_off", "bus-off for 0.5 s (error frames), then recovery", "stale_state",
              stale, "no complete status cycle", faults={"bus_off_bursts": [burst(on, 0.5)]}),
        _stop("partial_ids", "only 0x402 + 0x407 arrive (0x401, 0x403, 0x404 ... lost)",
              "stale_state", stale, "no ", tamper="partial_ids"),
        _stop("cu_status_lost", "0x680 (motors / E-stop) stops arriving", "stale_state", stale,
              "cu_status (0x680)", tamper="cu_status_lost"),
        # --- the robot's own stop: latched, and it stays latched after the release
        _stop("estop", "E-stop opened for 1 s, then released", "estop", nxt,
              estop=(on, on + 1.0)),
        _stop("motors_off", "motors reported off for 1 s, then on again", "motors_disabled",
              nxt, tamper="motors_off", tamper_s=1.0),
        # --- sensor faults: latched
        _stop("corrupt_can", "20% of frames corrupted (truncated payloads) from 3 s on",
              "sensor_fault", nxt, "undecodable", live={"corrupt_fraction": 0.2}),
        _stop("frozen_encoders", "servo counter counting, wheel speeds and integrators frozen",
              "sensor_fault", STALL_WINDOW_S, "stalled", tamper="frozen_encoders"),
        _stop("pitch_1p5", "pitch reads 1.5 rad (the base has fallen)", "sensor_fault", nxt,
              "pitch 1.50 rad", tamper="pitch_1p5"),
        _stop("battery_0v", "powerbase battery reads 0 V", "sensor_fault", nxt,
              "powerbase battery 0.0 V", tamper="battery_0v"),
        _stop("battery_900v", "powerbase battery reads 900 V", "sensor_fault", nxt,
              "powerbase battery 900.0 V", tamper="battery_900v"),
        _stop("wheel_speed_98", "wheel speeds read 98 m/s", "sensor_fault", nxt,
              "wheel speed 98.00 m/s", tamper="wheel_speed_98"),
        _stop("integrator_jump_50m", "wheel and fore/aft integrators jump 50 m",
              "sensor_fault", nxt, "integrator jumped 50.", tamper="integrator_jump_50m"),
        _stop("undecodable_0x406", "0x406 of the wrong length (6 bytes)", "sensor_fault", nxt,
              "undecodable: power (0x406)", tamper="undecodable_0x406"),
        # --- the run cannot go on: aborted
        LockstepSpec("cpu_hog", "CPU hog: every tick's work takes 50 ms (> 33 ms period)",
                     hog=(on, on + 5.0, 0.05), expect=Outcome.ABORT),
        LockstepSpec("joystick_lost", "joystick unplugged mid-teleop", teleop=True,
                     expect=Outcome.ABORT),
    ]


@dataclass(frozen=True)
class PtySpec:
    """One real-time scenario: ``actions`` are ``(t_s after the run's start, action, arg)``
    with actions ``faults`` (a JSON change for the emulator), ``garbage`` (bytes on the
    line), ``kill`` / ``restart`` (the emulator process), ``unplug`` / ``plug`` (the
    adapter), ``tamper`` (a :mod:`tests.faultlab.tamper` kind, ``arg`` = (kind, duration_s))."""

    name: str
    fault: str
    actions: tuple[tuple[float, str, Any], ...] = ()
    expect: Outcome = Outcome.GOAL
    stop_fault: str | None = None
    stop_detail: str | None = None
    zero_within_s: float | None = None
    stall_s: float | None = None
    #: the fault silences the robot's own status stream (void checks stop at the onset)
    silences: bool = False


def _pty_stop(name: str, fault: str, stop_fault: str, detail: str | None,
              actions: tuple[tuple[float, str, Any], ...],
              window: float = PTY_WINDOW_S, silences: bool = False) -> PtySpec:
    return PtySpec(name, fault, actions, SAFETY_STOP, stop_fault, detail, window,
                   silences=silences)


def pty_specs() -> list[PtySpec]:
    on = PTY_ONSET_S

    def tamper(kind: str, duration_s: float = math.inf) -> tuple[tuple[float, str, Any], ...]:
        return ((on, "tamper", (kind, duration_s)),)

    return [
        PtySpec("pty_corrupt_checksum", "30% of USB packets with a bad checksum for 2 s",
                ((on, "faults", {"corrupt_fraction": 0.3}),
                 (on + 2.0, "faults", {"corrupt_fraction": 0.0}))),
        PtySpec("pty_garbage", "garbage bytes on the serial line for 2 s",
                tuple((on + 0.1 * k, "garbage", 64) for k in range(20))),
        # 110 ms: what queues meanwhile (11 cycles, 3.6 KB with the B copies) fits the tty's
        # 4 KB buffer, so the next poll reads it whatever the kernel's load; a longer pause
        # needs the kernel to refill that buffer while the host reads (rmp_usb waits for it,
        # briefly): on a heavily loaded machine it may not, and the host then stops on data
        # it judges stale (safe; docs/reliability.md). The lockstep rig pauses 200 ms and 1 s.
        PtySpec("pty_stall_110ms", "control process paused 110 ms (real sleep)", stall_s=0.11),
        _pty_stop("pty_silent_300ms", "300 ms with no status", "stale_state",
                  "no complete status cycle",
                  ((on, "faults", {"silent": True}), (on + 0.3, "faults", {"silent": False})),
                  silences=True),
        _pty_stop("pty_emulator_killed", "emulator process SIGKILLed, restarted after 1 s",
                  "stale_state", "no complete status cycle",
                  ((on, "kill", None), (on + 1.0, "restart", None)), silences=True),
        _pty_stop("pty_estop", "E-stop opened for 1 s, then released", "estop", None,
                  ((on, "faults", {"estop": True}), (on + 1.0, "faults", {"estop": False}))),
        _pty_stop("pty_frozen_encoders", "servo counter counting, speeds and integrators "
                  "frozen", "sensor_fault", "stalled", tamper("frozen_encoders"),
                  STALL_WINDOW_S),
        _pty_stop("pty_partial_ids", "only 0x402 + 0x407 arrive", "stale_state", "no ",
                  tamper("partial_ids")),
        _pty_stop("pty_cu_status_lost", "0x680 stops arriving", "stale_state",
                  "cu_status (0x680)", tamper("cu_status_lost")),
        _pty_stop("pty_pitch_1p5", "pitch reads 1.5 rad", "sensor_fault", "pitch",
                  tamper("pitch_1p5")),
        _pty_stop("pty_battery_0v", "powerbase battery reads 0 V", "sensor_fault",
                  "powerbase battery", tamper("battery_0v")),
        _pty_stop("pty_battery_900v", "powerbase battery reads 900 V", "sensor_fault",
                  "powerbase battery", tamper("battery_900v")),
        _pty_stop("pty_wheel_speed_98", "wheel speeds read 98 m/s", "sensor_fault",
                  "wheel speed", tamper("wheel_speed_98")),
        _pty_stop("pty_integrator_jump_50m", "integrators jump 50 m", "sensor_fault",
                  "integrator jumped", tamper("integrator_jump_50m")),
        _pty_stop("pty_undecodable_0x406", "0x406 undecodable (mode 9: USB packets always "
                  "carry 8 bytes)", "sensor_fault", "undecodable: power (0x406)",
                  tamper("undecodable_0x406")),
        _pty_stop("pty_motors_off", "motors reported off for 1 s, then on again",
                  "motors_disabled", None, tamper("motors_off", 1.0)),
        PtySpec("pty_unplugged", "adapter unplugged (pty closed) for 1 s, then replugged",
                ((on, "unplug", None), (on + 1.0, "plug", None)), expect=Outcome.RERUN),
    ]
