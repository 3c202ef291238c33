"""The arm as data: the seed's DH table, joint limits and named poses.

The arm is the seed's (Table "DH Convention"): four revolute joints, j1 a base yaw about the
base z axis, j2..j4 pitch joints about parallel horizontal axes,

    frame   theta   d   a    alpha
    0 -> 1  q1      0   L1   pi/2
    1 -> 2  q2      0   L2   0
    2 -> 3  q3      0   L3   0
    3 -> 4  q4      0   L4   0

Base frame (DH frame 0): origin on the j1 axis at the height of the j2 axis, z up, x the
direction of the arm at q1 = 0. Tool frame (DH frame 4): origin at the suction cup's face,
x along the last link (the approach direction, out of the cup), z parallel to the pitch axes.
Tool pitch phi = q2 + q3 + q4; phi = -pi/2 points the cup straight down.

An `ArmModel` is a frozen value; `twin.description.load_model()` builds it from `urdf/`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Annotated, NamedTuple

import numpy as np

from ..errors import InvalidInput, JointLimitError

N_JOINTS = 4
#: a joint this close (rad) outside a limit is round-off: a solution there is clamped onto it
LIMIT_ROUNDING = 1e-9
#: the largest tool point coordinate (m) any function takes: its squares must stay finite
MAX_ABS_M = 1e6
#: the largest joint value (rad) any function takes, limits checked or not: sums of angles
#: must stay finite (1e308 + 1e308 is infinity, and cos(inf) is an error)
MAX_ABS_RAD = 1e6


def _frozen(values: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    array = np.array(values, dtype=float)
    if array.shape != (N_JOINTS,):
        raise InvalidInput(f"{name} must have {N_JOINTS} values, got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvalidInput(f"{name} must be finite, got {array.tolist()}")
    array.setflags(write=False)
    return array


class DHRow(NamedTuple):
    """One DH row: theta = q + theta_offset (rad), d (m), a (m), alpha (rad)."""

    joint: Annotated[str, "the joint's name in the URDF"]
    theta_offset: Annotated[float, "rad (theta = q + offset)"]
    d: Annotated[float, "m"]
    a: Annotated[float, "m"]
    alpha: Annotated[float, "rad"]


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, in joint order j1..j4.

    lower/upper in rad, velocity in rad/s, acceleration in rad/s^2, jerk in rad/s^3,
    effort in N m. Velocity, acceleration and jerk limits are symmetric magnitudes.
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray
    effort: np.ndarray
    #: lower, upper, velocity and acceleration as tuples of Python floats, for the scalar
    #: fast paths
    lower_floats: tuple[float, ...] = field(init=False, repr=False)
    upper_floats: tuple[float, ...] = field(init=False, repr=False)
    velocity_floats: tuple[float, ...] = field(init=False, repr=False)
    acceleration_floats: tuple[float, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("lower", "upper", "velocity", "acceleration", "jerk", "effort"):
            object.__setattr__(self, name, _frozen(getattr(self, name), name))
        object.__setattr__(self, "lower_floats", tuple(self.lower.tolist()))
        object.__setattr__(self, "upper_floats", tuple(self.upper.tolist()))
        object.__setattr__(self, "velocity_floats", tuple(self.velocity.tolist()))
        object.__setattr__(self, "acceleration_floats", tuple(self.acceleration.tolist()))
        if np.any(self.lower >= self.upper):
            raise InvalidInput(f"lower limits {self.lower} must be below upper {self.upper}")
        for name in ("velocity", "acceleration", "jerk", "effort"):
            if np.any(getattr(self, name) <= 0):
                raise InvalidInput(f"{name} limits must be positive")


@dataclass(frozen=True)
class ArmModel:
    """The seed's 4-joint arm: DH link lengths (m), joint names and limits, named poses (rad)."""

    name: str
    lengths: tuple[float, float, float, float]
    limits: JointLimits
    joint_names: tuple[str, str, str, str] = ("j1", "j2", "j3", "j4")
    named_poses: Mapping[str, tuple[float, ...]] = field(default_factory=dict)

    def scaled(self, speed: float) -> ArmModel:
        """The same arm with its motion limits scaled to run every move `speed` (0, 1] times
        as fast: velocity x speed, acceleration x speed^2, jerk x speed^3, so a minimum-time
        plan takes exactly 1 / speed as long (headroom for the drives to track it)."""
        if not 0.0 < speed <= 1.0:
            raise InvalidInput(f"speed must be in (0, 1], got {speed}")
        lim = self.limits
        limits = JointLimits(lim.lower, lim.upper, lim.velocity * speed,
                             lim.acceleration * speed**2, lim.jerk * speed**3, lim.effort)
        return replace(self, limits=limits)

    def __post_init__(self) -> None:
        lengths = tuple(float(v) for v in self.lengths)
        if len(lengths) != N_JOINTS or not all(math.isfinite(v) and v > 0 for v in lengths):
            raise InvalidInput(f"link lengths must be 4 positive numbers, got {self.lengths}")
        object.__setattr__(self, "lengths", lengths)
        poses = {name: tuple(float(v) for v in self.check_joints(q, what=f"pose {name!r}"))
                 for name, q in self.named_poses.items()}
        object.__setattr__(self, "named_poses", poses)

    @property
    def L1(self) -> float:
        return self.lengths[0]

    @property
    def L2(self) -> float:
        return self.lengths[1]

    @property
    def L3(self) -> float:
        return self.lengths[2]

    @property
    def L4(self) -> float:
        return self.lengths[3]

    @property
    def reach(self) -> float:
        """Largest distance of the tool point from the base z axis, in m."""
        return sum(self.lengths)

    def dh_table(self) -> tuple[DHRow, ...]:
        """The seed's DH rows for frames i-1 -> i, i = 1..4."""
        alphas = (math.pi / 2, 0.0, 0.0, 0.0)
        return tuple(DHRow(name, 0.0, 0.0, a, alpha)
                     for name, a, alpha in zip(self.joint_names, self.lengths, alphas, strict=True))

    def pose(self, name: str) -> np.ndarray:
        """A named pose's joint values in rad; an unknown name is an InvalidInput."""
        try:
            return np.array(self.named_poses[name])
        except KeyError:
            known = ", ".join(sorted(self.named_poses)) or "none"
            raise InvalidInput(f"unknown pose {name!r}; known poses: {known}") from None

    def check_joints(
        self, q: Sequence[float] | np.ndarray, *, within_limits: bool = True, what: str = "joints"
    ) -> np.ndarray:
        """`q` as a new float array of shape (4,), after checking it is finite and in limits.

        Raises InvalidInput for a wrong shape or a non-finite value, JointLimitError for a
        value outside [lower, upper] (when within_limits).
        """
        try:
            array = np.array(q, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidInput(f"{what} must be {N_JOINTS} numbers: {exc}") from None
        if array.shape != (N_JOINTS,):
            raise InvalidInput(f"{what} must have {N_JOINTS} values, got shape {array.shape}")
        values = array.tolist()  # four Python floats: cheaper to judge than numpy calls
        if not all(map(math.isfinite, values)):
            raise InvalidInput(f"{what} must be finite, got {values}")
        if max(map(abs, values)) > MAX_ABS_RAD:
            raise InvalidInput(f"{what} must be within +-{MAX_ABS_RAD:g} rad, got {values}")
        if within_limits:
            self.check_limits(values, what=what)
        return array

    def check_limits(self, q: np.ndarray | Sequence[float], *, what: str = "joints") -> None:
        """Raise JointLimitError naming the first joint of `q` (rad) outside its limits."""
        lo, hi = self.limits.lower_floats, self.limits.upper_floats
        for i, value in enumerate(q.tolist() if isinstance(q, np.ndarray) else q):
            if value < lo[i] or value > hi[i]:
                bound = lo[i] if value < lo[i] else hi[i]
                raise JointLimitError(
                    f"{what}: {self.joint_names[i]} = {value:.6g} rad is outside its limits "
                    f"[{lo[i]:.6g}, {hi[i]:.6g}]",
                    joint=self.joint_names[i], value=float(value), limit=float(bound),
                )

    def within_limits(self, Q: np.ndarray, tolerance: float = 0.0) -> np.ndarray:
        """Mask over the last axis of Q (..., 4): every joint within limits +- tolerance (rad)."""
        lo = self.limits.lower - tolerance
        hi = self.limits.upper + tolerance
        return np.all((Q >= lo) & (Q <= hi), axis=-1)
