"""CAN arbitration IDs of the first-generation Segway RMP (docs/protocol.md §2).

Source keys in comments (ACFR-LOG, LIB-T, ...) are those of docs/protocol.md's source table.
"""

from __future__ import annotations

HEADER = 0x400            # status msg 1: build id, frame start
ATTITUDE = 0x401          # pitch, pitch rate, roll, roll rate
WHEEL_SPEEDS = 0x402      # left/right wheel velocity, yaw rate, servo frames
WHEEL_DISPLACEMENT = 0x403
BODY_DISPLACEMENT = 0x404  # fore/aft and yaw integrators
MOTOR_TORQUE = 0x405
POWER = 0x406             # mode, gain schedule, batteries
COMMAND_ECHO = 0x407      # last command as received; closes a status cycle
SHUTDOWN = 0x412
COMMAND = 0x413
CU_STATUS = 0x680
UI_HEARTBEAT = 0x688

#: IDs the RMP sends every 10 ms, in the captured order (ACFR-LOG; 0x688 only on CAN).
STATUS_CYCLE_ORDER: tuple[int, ...] = (
    HEADER, ATTITUDE, UI_HEARTBEAT, CU_STATUS, WHEEL_SPEEDS, WHEEL_DISPLACEMENT,
    BODY_DISPLACEMENT, MOTOR_TORQUE, POWER, COMMAND_ECHO,
)
#: The eight status messages that make a complete cycle for a driver.
STATUS_IDS: frozenset[int] = frozenset(range(HEADER, COMMAND_ECHO + 1))
#: Host -> RMP messages.
HOST_IDS: frozenset[int] = frozenset({SHUTDOWN, COMMAND})

