"""The exception tree of armtwin's core.

    ArmtwinError
     ├── InvalidInput (also a ValueError): NaN, infinity, wrong shape, unknown name or option
     │    └── JointLimitError: a joint value outside its position, velocity or acceleration limit
     ├── Unreachable: a target outside the workspace; says how far outside, in metres
     ├── DescriptionError: a robot description (URDF) that is not the seed's kind of arm
     ├── TrajectoryRefused: a plan that cannot be executed; names the sample and the reason
     ├── Conflict: a command the twin's state does not allow now (not enabled, e-stop latched)
     ├── LinkDown: the serial device is absent or vanished (the link reconnects by itself)
     ├── LinkTimeout: the controller did not answer in time
     ├── StorageError: the record (SQLite) could not be written: a full disk, an I/O error
     └── ProtocolError (twin.link.protocol): a frame that does not decode to its type

The server maps each class to one problem type; nothing here knows about HTTP.
"""

from __future__ import annotations


class ArmtwinError(Exception):
    """Base of every error armtwin raises on purpose. Picklable with its attributes, so an
    error raised in the control loop's process arrives whole in the server's."""

    def __reduce__(self) -> tuple[object, ...]:
        return (_restore, (type(self), str(self), dict(self.__dict__)))


def _restore(cls: type[ArmtwinError], message: str, state: dict[str, object]) -> ArmtwinError:
    error = cls.__new__(cls)
    Exception.__init__(error, message)
    error.__dict__.update(state)
    return error


class InvalidInput(ArmtwinError, ValueError):
    """An argument that is not a finite number of the right shape, or an unknown option."""


class JointLimitError(InvalidInput):
    """A joint value outside its limit.

    Attributes: joint (name), value and the violated bound, in rad, rad/s or rad/s^2.
    """

    def __init__(self, message: str, *, joint: str, value: float, limit: float) -> None:
        super().__init__(message)
        self.joint = joint
        self.value = value
        self.limit = limit


class Unreachable(ArmtwinError):
    """A target the arm cannot reach with any configuration.

    `distance` is how far the target lies outside the workspace, in metres (> 0).
    """

    def __init__(self, message: str, *, distance: float) -> None:
        super().__init__(message)
        self.distance = distance


class DescriptionError(ArmtwinError):
    """A URDF or limits file that does not describe the seed's 4-joint arm."""


class TrajectoryRefused(ArmtwinError):
    """A trajectory that leaves the workspace, the joint limits or crosses a singularity.

    `sample` is the index of the first offending sample (None when the whole plan is
    refused, e.g. an impossible duration), `time` its time in s, `reason` a short code:
    "unreachable", "joint_limit", "velocity_limit", "acceleration_limit", "singularity",
    "branch_change".
    """

    def __init__(
        self, message: str, *, reason: str, sample: int | None = None, time: float | None = None
    ) -> None:
        super().__init__(message)
        self.reason = reason
        self.sample = sample
        self.time = time


class LinkDown(ArmtwinError):
    """The serial port is not open: never opened yet, unplugged, or vanished. The link keeps
    trying to reconnect with backoff; `reason` says what the last attempt saw."""

    def __init__(self, message: str, *, reason: str = "") -> None:
        super().__init__(message)
        self.reason = reason


class LinkTimeout(ArmtwinError):
    """No answer (acknowledgement or state) from the controller within the time allowed."""


class Conflict(ArmtwinError):
    """A valid command that the twin's current state does not allow (not enabled, a motion
    running, e-stop latched, faults not acknowledged); `state` names that state."""

    def __init__(self, message: str, *, state: str) -> None:
        super().__init__(message)
        self.state = state


class StorageError(ArmtwinError):
    """A database write failed (disk full, read-only, I/O error): what was committed before
    is kept; `reason` says what SQLite said."""

    def __init__(self, message: str, *, reason: str = "") -> None:
        super().__init__(message)
        self.reason = reason
