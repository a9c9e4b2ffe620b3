"""rmp_can: the Segway RMP (RMP 50/100/200/400) wire protocol and driver.

Layers (each importable without the ones above it):

- :mod:`rmp_can.units`    model profiles and the project's conventions (pure)
- :mod:`rmp_can.messages` frozen dataclasses with SI field names and the wire-layout table (pure)
- :mod:`rmp_can.codec`    encode/decode between messages and 8-byte CAN payloads, generated
  from the layout table (pure); :mod:`rmp_can.columnar` the same for numpy columns;
  :mod:`rmp_can.dbcgen` the DBC file
- :mod:`rmp_can.usbframe` the RMP's 18-byte USB framing and a resynchronising deframer (pure)
- :mod:`rmp_can.candump`  candump text-line parsing (pure)
- :mod:`rmp_can.clock`    injected clocks (monotonic and fake)
- :mod:`rmp_can.link`     a light in-process python-can bus pair for lockstep simulation
"""

from rmp_can.errors import (  # noqa: F401
    CodecError,
    CommandRangeError,
    FrameLengthError,
    RMPError,
    UnknownMessageError,
)
from rmp_can.units import DEFAULT_PROFILE, ModelProfile, get_profile  # noqa: F401

__version__ = "0.1.0"
