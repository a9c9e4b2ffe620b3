"""The teleop action source: a person with a pad (or the keyboard) drives the robot.

:class:`TeleopSource` implements the control loop's
:class:`~aopi_hw.control.loop.ActionSource`. Each :meth:`~TeleopSource.act` drains the device
(never blocks), folds the events into the pad state, and answers

    command = mapping(axes)   only while the deadman is *enabled*, else (0, 0)

The rules, each checked at every tick (30 Hz), so each takes effect on the very tick it is
seen:

1. **Nothing moves until the deadman is pressed after start.** ``start`` drains whatever
   the device reported before (the js INIT events, presses before the run); only a press
   seen during the run arms the deadman. A deadman already held at open must be released
   and pressed again. A press reported by an INIT event (on open, or the kernel's resync
   after a buffer overrun) never arms.
2. **Zero on deadman release**, on the next tick; the release disarms, so only a new press
   enables again.
3. **Zero when the newest input is older than** ``input_timeout_s`` (default 0.25 s). The
   newest input is the newer of the newest event and the device's
   :attr:`~aopi_hw.teleop.devices.InputDevice.last_alive_s` — the last time it confirmed it
   is still there. That distinction matters: a js/evdev pad sends events only on change,
   so a healthy stick held still (or a held deadman) is silent, and it must not stop; but
   those backends confirm liveness at every poll (a non-blocking read on a present device
   would block; an unplugged one answers ``ENODEV``). The keyboard streams (key repeat)
   and turns a key whose repeats stop into a release itself (:mod:`.keyboard`). So the
   timeout fires when the input path itself is stuck: a device that stops confirming,
   reads interrupted over and over, a backend that only confirms by events. Going stale
   disarms: once input is fresh again the deadman must be pressed again.
   ``event_timeout_s`` (off by default) adds a stricter rule for pads known to stream: no
   *event* at all for that long is also stale. Use it for a wireless pad whose receiver
   keeps the device when the pad goes out of range, if that pad sends events continuously
   (most do not: a stick held still is silent).
4. **Zero when the device disappears** (:class:`~aopi_hw.teleop.devices.DeviceLost`): that
   tick answers zero; the next one answers zero with ``done="device_lost"``, so the loop
   has sent a zero before it ends the run (and then sends its own final stop).

Episode control (rising edges of non-INIT presses during the run): ``start`` arms recording
(``extra["recording"]`` is true from that tick on); ``save`` -> ``done="save"`` (only while
recording; before that it is ignored and logged); ``discard`` -> ``done="discard"``;
``abort`` -> ``done="abort"``. Pressed in one tick, abort beats discard beats save. A tick
that ends the run answers zero.

``extra`` (recorded beside each tick for audit): ``axes`` (raw, normalised device values),
``buttons`` (0/1), ``deadman`` (raw button state), ``enabled``, ``turbo``, ``recording``,
``stale``, ``input_age_s``, ``device_lost``, ``zero_reason`` (why the command is forced to
zero: ``not_armed``, ``deadman_released``, ``stale_input``, ``device_lost``, or the episode
request; ``None`` while it follows the stick).

The answer is the *source's* command. The loop's :class:`~aopi_hw.control.safety.SafetyLayer`
then limits it like any other source's: a zero from this source is ramped down at the
safety layer's deceleration limit (1.5 m/s^2 by default: 0.33 s from 0.5 m/s), unlike
the layer's own stops (stale robot state, E-stop, stop requests), which are immediate.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping

from aopi_hw.control.loop import SourceAction, TickInput
from aopi_hw.teleop.devices import DeviceLost, InputDevice, InputEvent
from aopi_hw.teleop.mapping import PadMapping
from rmp_can.clock import Clock

log = logging.getLogger(__name__)

__all__ = ["TeleopSource", "DEFAULT_INPUT_TIMEOUT_S"]

DEFAULT_INPUT_TIMEOUT_S = 0.25
_PRIORITY = ("abort", "discard", "save")


class TeleopSource:
    """A human teacher's pad as an action source (see the module docstring).

    ``device``: an :class:`~aopi_hw.teleop.devices.InputDevice`; ``mapping``: a
    :class:`~aopi_hw.teleop.mapping.PadMapping` (checked against the device's axis and
    button counts when it knows them); ``clock``: the loop's clock; ``input_timeout_s`` >
    0; ``event_timeout_s``: ``None`` (off) or > 0. The source owns the device:
    :meth:`close` closes it.
    """

    name = "teleop"
    kind = "demonstration"

    def __init__(self, device: InputDevice, mapping: PadMapping, *, clock: Clock,
                 input_timeout_s: float = DEFAULT_INPUT_TIMEOUT_S,
                 event_timeout_s: float | None = None) -> None:
        if not (math.isfinite(input_timeout_s) and input_timeout_s > 0):
            raise ValueError(f"input_timeout_s must be > 0, got {input_timeout_s!r}")
        if event_timeout_s is not None and not (math.isfinite(event_timeout_s)
                                                and event_timeout_s > 0):
            raise ValueError(f"event_timeout_s must be None or > 0, got {event_timeout_s!r}")
        mapping.check_device(getattr(device, "num_axes", None),
                             getattr(device, "num_buttons", None), device.name)
        self.device, self.mapping, self.clock = device, mapping, clock
        self.input_timeout_s = float(input_timeout_s)
        self.event_timeout_s = event_timeout_s
        self._roles = {b: r for r, b in mapping.buttons().items() if b is not None}
        self._axes: dict[int, float] = {}
        self._buttons: dict[int, bool] = {}
        self._last_event_s = -math.inf
        self._reset_run()

    def _reset_run(self) -> None:
        self.armed = False          # a real deadman press seen since the last release/stale
        self.recording = False
        self.stale = False
        self._lost: DeviceLost | None = None
        self._lost_zero_sent = False
        self._done: str | None = None

    # --- ActionSource ----------------------------------------------------------------------

    def start(self, goal: tuple[float, float, float], t_s: float) -> None:
        """Begin a run: forget arming and episode state, absorb what the device reported
        before now (INIT events, earlier presses) without letting any of it arm or act."""
        self._reset_run()
        try:
            self._apply(self.device.poll(), live=False)
        except DeviceLost as exc:
            self._lost = exc
        log.info("teleop: run started with %s (%s); press the deadman (button %d) to drive",
                 self.device.name, self.mapping.name or "custom mapping",
                 self.mapping.deadman_button)

    def act(self, tick: TickInput) -> SourceAction:
        """Drain the device and answer this tick's command (module docstring, rules 1-4)."""
        now = self.clock.now()
        if self._done is not None:
            return self._answer(0.0, 0.0, now, done=self._done)
        requests: set[str] = set()
        if self._lost is None:
            try:
                requests = self._apply(self.device.poll(), live=True)
            except DeviceLost as exc:
                self._lost = exc
                log.error("teleop: input device lost (%s): commanding zero", exc)
        if self._lost is not None:
            self.armed = False
            if self._lost_zero_sent:
                self._done = "device_lost"
                return self._answer(0.0, 0.0, now, done="device_lost")
            self._lost_zero_sent = True
            return self._answer(0.0, 0.0, now)
        self._check_fresh(now)
        done = next((r for r in _PRIORITY if r in requests), None)
        if done is not None:
            self._done = done
            log.info("teleop: %s requested from the pad", done)
            return self._answer(0.0, 0.0, now, done=done)
        if self.enabled:
            lin, yaw = self.mapping.command(self._axes, turbo=self.turbo)
        else:
            lin, yaw = 0.0, 0.0
        return self._answer(lin, yaw, now)

    def close(self) -> None:
        """Close the device (idempotent)."""
        self.device.close()

    def __enter__(self) -> TeleopSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- state -----------------------------------------------------------------------------

    def _held(self, button: int | None) -> bool:
        return button is not None and self._buttons.get(button, False)

    @property
    def deadman(self) -> bool:
        """The deadman button's raw state (held or not), whatever the arming."""
        return self._held(self.mapping.deadman_button)

    @property
    def turbo(self) -> bool:
        return self._held(self.mapping.turbo_button)

    @property
    def enabled(self) -> bool:
        """Commands pass: armed, deadman held, input fresh, device present."""
        return self.armed and self.deadman and not self.stale and self._lost is None

    def input_age_s(self, now_s: float) -> float:
        """Seconds since the newest input (event or liveness confirmation)."""
        alive = getattr(self.device, "last_alive_s", None)
        newest = max(self._last_event_s, -math.inf if alive is None else alive)
        return now_s - newest

    def _check_fresh(self, now: float) -> None:
        stale = self.input_age_s(now) > self.input_timeout_s
        if self.event_timeout_s is not None and now - self._last_event_s > self.event_timeout_s:
            stale = True
        if stale and not self.stale:
            log.warning("teleop: input is stale (newest input %.0f ms ago): commanding zero; "
                        "press the deadman again once it is back",
                        1e3 * min(self.input_age_s(now), now - self._last_event_s))
        if stale:
            self.armed = False
        self.stale = stale

    def _apply(self, events: list[InputEvent], *, live: bool) -> set[str]:
        """Fold events into the state; return the episode requests (rising edges)."""
        requests: set[str] = set()
        deadman = self.mapping.deadman_button
        for ev in events:
            self._last_event_s = max(self._last_event_s, ev.t_s)
            if ev.kind == "axis":
                self._axes[ev.number] = float(ev.value)
                continue
            pressed = ev.value >= 0.5
            prev = self._buttons.get(ev.number, False)
            self._buttons[ev.number] = pressed
            if ev.number == deadman and not pressed:
                if self.armed:
                    log.info("teleop: deadman released: commanding zero")
                self.armed = False
            edge = live and not ev.init and pressed and not prev
            if not edge:
                continue
            if ev.number == deadman:
                self.armed = True
                log.info("teleop: deadman pressed: driving")
            role = self._roles.get(ev.number)
            if role == "start" and not self.recording:
                self.recording = True
                log.info("teleop: recording started")
            elif role == "save" and not self.recording:
                log.info("teleop: save pressed before start: ignored (press start first)")
            elif role in _PRIORITY:
                requests.add(role)
        return requests

    def _dense(self, d: Mapping[int, float], n: int | None) -> list[float]:
        size = max([n or 0] + [k + 1 for k in d])
        return [d.get(i, 0) for i in range(size)]

    def _zero_reason(self, done: str | None) -> str | None:
        """Why the command is forced to zero this tick (``None``: it follows the stick)."""
        if self._lost is not None:
            return "device_lost"
        if done is not None:
            return done
        if self.stale:
            return "stale_input"
        if not self.deadman:
            return "deadman_released"
        if not self.armed:
            return "not_armed"
        return None

    def _answer(self, lin: float, yaw: float, now: float,
                done: str | None = None) -> SourceAction:
        zero_reason = self._zero_reason(done)
        num_axes = getattr(self.device, "num_axes", None)
        num_buttons = getattr(self.device, "num_buttons", None)
        extra: dict[str, object] = {
            "axes": [float(v) for v in self._dense(self._axes, num_axes)],
            "buttons": [int(bool(v)) for v in self._dense(self._buttons, num_buttons)],
            "deadman": self.deadman,
            "enabled": self.enabled and done is None,
            "turbo": self.turbo,
            "recording": self.recording,
            "stale": self.stale,
            "input_age_s": round(self.input_age_s(now), 4)
            if math.isfinite(self.input_age_s(now)) else None,
            "device_lost": self._lost is not None,
            "zero_reason": zero_reason,
        }
        # every forced zero is an immediate stop, never a ramp (a released deadman means stop)
        return SourceAction(float(lin), float(yaw), done=done, extra=extra,
                            stop_reason=zero_reason if zero_reason not in (None, "not_armed")
                            else None)
