"""The error tree of :mod:`aopi_hw`, named for what the caller can do.

::

    AopiError
     +-- InvalidGoalError (also ValueError)   fix the goal text / values
     +-- OperatorError (also ValueError)      fix the operator, its parameter or segment
     +-- PolicyError (also ValueError)        fix the policy's data or bandwidths
     +-- OutOfSupportError                    query far from the data (only if asked to raise)
     +-- TuningError                          cross-validation impossible with this data
     +-- DatasetError                         the store refused an operation
          +-- ForeignDatabaseError            the file is not an aopi_hw dataset: use another path
          +-- SchemaVersionError              the file is newer than this software: upgrade
          +-- DamagedDatasetError             SQLite found damage: salvage it into a new file
          +-- ReadOnlyDatasetError            opened read-only: open it for writing
          +-- DuplicateAdviceError            the same advice is already in force
"""

from __future__ import annotations


class AopiError(Exception):
    """Base class of every error raised on purpose by :mod:`aopi_hw`."""


class InvalidGoalError(AopiError, ValueError):
    """A goal (x_m, y_m, theta_rad) is malformed or not finite."""


class OperatorError(AopiError, ValueError):
    """An advice-operator, its parameter or the segment it is applied to is invalid."""


class PolicyError(AopiError, ValueError):
    """Training data, a query or the bandwidths given to a policy are invalid."""


class OutOfSupportError(AopiError):
    """A query lies farther from every data point than the policy's support radius."""


class TuningError(AopiError):
    """Cross-validation cannot be computed for the given data (e.g. a single execution)."""


class DatasetError(AopiError):
    """The dataset store refused an operation (bad state, bad record, missing id)."""


class ForeignDatabaseError(DatasetError):
    """The file exists but is not an aopi_hw dataset; it was left untouched."""


class SchemaVersionError(DatasetError):
    """The dataset was written by a newer schema than this software knows; left untouched."""


class DamagedDatasetError(DatasetError):
    """SQLite's check found the file damaged; nothing was written (the message says how to
    save what is readable)."""


class ReadOnlyDatasetError(DatasetError):
    """A write was asked of a dataset opened read-only."""


class DuplicateAdviceError(DatasetError):
    """The same operator, parameter and segment on the same run is already in force."""


# --- teleoperation: the input devices (aopi_hw.teleop) and the loop that consults them
class TeleopError(AopiError):
    """Base class of the teleoperation errors."""


class DeviceError(TeleopError):
    """An input device could not be opened or used (permissions, wrong kind of file)."""


class DeviceLost(DeviceError):
    """The input device disappeared (unplugged, ``ENODEV``, end of stream, I/O error)."""


class NoDeviceError(DeviceError, LookupError):
    """No input device matches the request; the message lists what was found."""
