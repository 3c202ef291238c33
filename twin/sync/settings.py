"""The control loop's settings (picklable: the loop's process receives them)."""

from __future__ import annotations

from dataclasses import dataclass, field

from ..clock import REAL, Clock
from .monitor import Tolerances


@dataclass(frozen=True)
class SyncSettings:
    """rate_hz: the loop rate; stale_after: feedback older than this (s) is stale;
    stale_cycles: that many stale cycles raise FEEDBACK_TIMEOUT; link_error_rate: errors/s
    that raise LINK_ERRORS; start_tolerance: how far (rad) a plan may start from the hold
    point; start_velocity_tolerance: the arm's speed (rad/s) under which it counts as at
    rest for a new plan, for a reset and for a brake to end (the lifecycle leaves MOVING or
    JOGGING only then); brake_settle: how long (s) a brake whose command is at rest waits
    for the arm to be measured at rest before it holds; reset_settle: how long (s) the arm
    must have been at rest before a reset completes and takes the hold point; vacuum
    thresholds (kPa) for "holding a part"; command_timeout: how long enable and reset may
    take (s); force_limit_n: the load cell's limit (N) while commanding (OVERFORCE);
    jitter_window: cycles in the loop statistics;
    standstill_window: how far (rad) a holding joint may stray from its hold point for
    standstill_cycles cycles before STANDSTILL (a drive's safe operating stop, IEC
    61800-5-2); clock: the twin's (twin/clock.py); check_query_s: on a virtual clock, the
    time one distance query of a plan's check takes the host (s): a caller's `execute` waits
    that long per query, as the check takes the host's CPU live (0: the check takes no
    time, as on the real clock, where it takes its own)."""

    rate_hz: float = 100.0
    stale_after: float = 0.05
    stale_cycles: int = 10
    link_error_rate: float = 5.0
    tolerances: Tolerances = field(default_factory=Tolerances)
    start_tolerance: float = 0.05
    start_velocity_tolerance: float = 0.2  # a holding stepper hunts at up to ~0.06
    brake_settle: float = 0.5
    reset_settle: float = 0.1
    vacuum_held_kpa: float = -40.0
    vacuum_released_kpa: float = -30.0
    force_limit_n: float = 20.0
    command_timeout: float = 2.0
    jitter_window: int = 1000  # cycles the loop statistics cover
    standstill_window: float = 0.05
    standstill_cycles: int = 3
    clock: Clock = REAL
    check_query_s: float = 0.0
