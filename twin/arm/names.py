"""The names a plan is asked for by: a point-to-point move's profile and a line's timing
(one declaration each: the planners, the API's request types and the command line's choices
read them here; no numpy, so that `armtwin --help` loads none)."""

from __future__ import annotations

from typing import Literal, get_args

#: a point-to-point move's profile (twin/arm/trajectory.py)
Profile = Literal["quintic", "cubic", "trapezoid", "jerk"]
PROFILES: tuple[str, ...] = get_args(Profile)
#: a line's timing along its path (twin/arm/line.py)
Timing = Literal["constant", "quintic", "trapezoid"]
TIMINGS: tuple[str, ...] = get_args(Timing)
