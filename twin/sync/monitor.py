"""Execution monitoring, like ros2's joint_trajectory_controller: path tolerance while
moving, goal tolerance and goal time at the end, a stopped-velocity tolerance to call the
goal reached. A violation names the joint, the error and the limit."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from ..arm.trajectory import JointTrajectory


def _full(value: float) -> np.ndarray:
    return np.full(4, value)


@dataclass(frozen=True)
class Tolerances:
    """path: per joint |q - q_planned| while moving (rad); goal: per joint at the end (rad);
    goal_time: how long after the planned end the goal may be reached (s); stopped_velocity:
    |qd| under which the arm counts as stopped (rad/s)."""

    path: np.ndarray = field(default_factory=lambda: _full(0.05))
    goal: np.ndarray = field(default_factory=lambda: _full(0.002))
    goal_time: float = 0.5
    stopped_velocity: float = 0.01


class Outcome(StrEnum):
    """How a motion stands or ended (its JSON is the value)."""

    RUNNING = "running"
    BRAKING = "braking"  # ended, the arm still decelerating
    SUCCEEDED = "succeeded"
    TOUCHED = "touched"  # a guarded move met its force
    ABORTED = "aborted"  # a fault stopped it
    PREEMPTED = "preempted"  # a newer motion took over
    CANCELLED = "cancelled"  # the operator stopped it


@dataclass(frozen=True)
class Verdict:
    """status: running, succeeded or aborted; for an abort, the fault code and its details
    (joint, error, limit)."""

    status: Outcome
    fault: str = ""
    details: dict[str, float | str] = field(default_factory=dict)


class MotionMonitor:
    """Watches one motion against its plan."""

    def __init__(self, trajectory: JointTrajectory, tolerances: Tolerances,
                 joint_names: tuple[str, ...]) -> None:
        self.trajectory = trajectory
        self.tolerances = tolerances
        self.names = joint_names
        self.worst = np.zeros(4)  # the largest path error seen per joint, rad

    def check(self, elapsed: float, q: np.ndarray, qd: np.ndarray) -> Verdict:
        """The verdict at `elapsed` s into the motion for the estimated q, qd."""
        tol = self.tolerances
        T = self.trajectory.duration
        planned, _, _ = self.trajectory.evaluate(np.array([min(elapsed, T)]))
        error = np.abs(q - planned[0])
        self.worst = np.maximum(self.worst, error)
        if elapsed <= T:
            over = error > tol.path
            if over.any():
                j = int(np.argmax(error - tol.path))
                return Verdict(Outcome.ABORTED, "FOLLOWING_ERROR", {
                    "joint": self.names[j], "error": float(error[j]),
                    "limit": float(tol.path[j])})
            return Verdict(Outcome.RUNNING)
        if np.all(error <= tol.goal) and np.all(np.abs(qd) <= tol.stopped_velocity):
            return Verdict(Outcome.SUCCEEDED)
        if elapsed > T + tol.goal_time:
            j = int(np.argmax(error - tol.goal))
            return Verdict(Outcome.ABORTED, "GOAL_TOLERANCE", {
                "joint": self.names[j], "error": float(error[j]), "limit": float(tol.goal[j]),
                "late": elapsed - T})
        return Verdict(Outcome.RUNNING)
