"""The cell's settings: heights, speeds, forces and times of its moves."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CellSettings:
    """Heights in m (base frame), speeds m/s, forces N, times s.

    speed: moves are planned minimum-time at this fraction of the joints' limits (exact time
    scaling: 1 / speed as long), the drives' headroom to follow them;
    approach_clearance: the lip's height above the belt at the end of the approach;
    thickest: the thickest piece the line cuts (m): the descent runs fast to touch_margin
    above it and guarded from there; transfer_z: the lip's height for moves between
    stations; retract_radius: how far from the base axis a transfer passes when the direct
    way would take the piece into the cell's objects; overtravel:
    how far below the belt's top the descent aims (it ends on touch long before);
    touch_speed / touch_force: the guarded descent; settle: wait before judging the vacuum;
    grip_timeout / release_timeout: how long the vacuum may take; search_offset: how far
    beside the first point a retry goes; retries: search points before asking the operator;
    place_gap: the piece's height above the surface when it is let go; place_guarded:
    the last part of the way down to it, run guarded at the touch speed; released_kpa: the
    vacuum (kPa) above which a piece counts as let go (the held threshold, -40 kPa, is the
    twin's: hysteresis); profile: joint moves
    (time-optimal: "jerk" is ruckig's, "trapezoid" the velocity/acceleration one) and
    line_timing; joint_duration / line_duration: fixed move times instead of the minimum
    (the seed's 5 s and 3 s are the benchmark's baseline; a fixed line time also sets the
    descent's speed); blend: sweep between stations without stopping at the travel height
    (a piece lifted lift_clearance straight off the belt first, and lowered straight onto
    its place over the last place_clearance, the cup as far off a placed piece; the sweep
    passes over the travel height, and the cell checks its path against its scrap stacks,
    `widest` the largest side of a piece the line cuts), else stop at each corner."""

    speed: float = 0.96
    approach_clearance: float = 0.03
    thickest: float = 0.02
    touch_margin: float = 0.005
    transfer_z: float = 0.10
    retract_radius: float = 0.6
    overtravel: float = 0.004
    touch_speed: float = 0.04
    touch_force: float = 4.0
    settle: float = 0.05
    grip_timeout: float = 0.6
    release_timeout: float = 0.6
    search_offset: float = 0.02
    retries: int = 4
    place_gap: float = 0.002
    place_guarded: float = 0.005
    released_kpa: float = -30.0
    profile: str = "jerk"
    line_timing: str = "trapezoid"
    joint_duration: float | None = None
    line_duration: float | None = None
    blend: bool = True
    lift_clearance: float = 0.03
    place_clearance: float = 0.012
    widest: float = 0.15
