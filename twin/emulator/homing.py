"""The controller model's homing cycle (firmware/core/controller.cpp's, twin/link/PROTOCOL.md
"Homing"): GRBL's seek, back off, locate slowly and pull off, joint by joint on its limit
switch; where the slow approach opens the switch is the joint's limit, and the counts are set
from there. A mixin of the model's Controller, whose state it reads and moves."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from ..link.protocol import COUNTS_PER_RAD, N_JOINTS, ControllerState, FaultCode, Inputs

#: the limit switches' input bits, j1..j4, as plain ints (the control tick works on them
#: 1,000 times a second, and IntFlag's operators build a new flag each time)
LIMIT_BITS = tuple(int(flag) for flag in (Inputs.LIMIT_J1, Inputs.LIMIT_J2, Inputs.LIMIT_J3,
                                          Inputs.LIMIT_J4))
#: the homing cycle (firmware/core/controller.h kHome*): the joints in this order, j1 and j2
#: to their upper ends' switches, j3 and j4 to their lower; seek at half the drive clamp, back
#: off and pull off at HOME_BACK (rad/s) by HOME_PULLOFF (rad), locate at HOME_LOCATE (rad/s);
#: a seek past the joint's range + HOME_SEARCH_MARGIN (rad) without its switch fails
HOME_ORDER = (3, 2, 1, 0)
HOME_UPPER = (True, True, False, False)
HOME_LOCATE, HOME_BACK, HOME_PULLOFF, HOME_SEARCH_MARGIN = 0.05, 0.2, 0.02, 0.2


class HomingCycle:
    """The cycle's phases on the Controller's state (its `_steps` in counts, `_rate` rad/s)."""

    settings: Any
    state: ControllerState
    homed: int
    origin: list[float]
    _steps: list[float] | None
    _rate: list[float]
    _target: list[float] | None
    _home_index: int
    _phase: str
    _home_from: float
    _home_goal: float
    _fail: Callable[[FaultCode], None]  # the Controller's controlled stop, latched

    def _home_switch(self, opened: int, counts: list[float]) -> int:
        """The cycle's switch events: the joint being homed opening its switch ends its seek
        (back off) and its locate (it is at its limit: the counts are set from there);
        returns the opened switches the cycle did not expect."""
        j = HOME_ORDER[self._home_index]
        if not opened & LIMIT_BITS[j] or self._phase not in ("seek", "locate"):
            return opened
        assert self._steps is not None
        self._rate[j] = 0.0  # the step interrupts stopped it there
        self._steps[j] = counts[j]
        if self._phase == "seek":
            self._phase = "clear"
        else:  # the first count past the limit, as the switch opened at
            s = self.settings
            edge = (math.floor(s.upper[j] * COUNTS_PER_RAD) + 1.0 if HOME_UPPER[j]
                    else math.ceil(s.lower[j] * COUNTS_PER_RAD) - 1.0)
            self.origin[j] += edge - counts[j]
            self.homed |= 1 << j  # (in the STATE whose counts moved by it)
            self._steps[j] = edge
            pulloff = HOME_PULLOFF * COUNTS_PER_RAD
            self._home_goal = edge - pulloff if HOME_UPPER[j] else edge + pulloff
            self._phase = "pulloff"
        self._home_from = float(self._steps[j])
        return opened & ~LIMIT_BITS[j]

    def _home_rate(self, j: int, limits: int) -> float:
        """The rate the cycle wants of joint j, the one it homes (rad/s; the soft limits do
        not apply: until its locate, where the joint is is not known)."""
        assert self._steps is not None
        s = self.settings
        toward = 1.0 if HOME_UPPER[j] else -1.0
        steps = float(self._steps[j])
        travel = abs(steps - self._home_from) / COUNTS_PER_RAD
        if self._phase == "seek":
            middle = 0.5 * (s.lower[j] + s.upper[j]) * COUNTS_PER_RAD
            if limits & LIMIT_BITS[j] and (steps > middle) == (toward > 0):
                self._phase, self._home_from = "clear", steps  # on the switch it seeks
                return 0.0
            if travel > s.upper[j] - s.lower[j] + HOME_SEARCH_MARGIN:
                self._fail(FaultCode.HOMING_FAILED)
                return 0.0
            return toward * 0.5 * float(s.max_velocity[j])
        if self._phase == "clear":
            if not limits & LIMIT_BITS[j]:  # closed: a pull-off further
                self._phase = "back"
                self._home_goal = steps - toward * HOME_PULLOFF * COUNTS_PER_RAD
            return -toward * HOME_BACK
        if self._phase == "locate":
            if travel > 2.0 * HOME_PULLOFF + HOME_SEARCH_MARGIN:
                self._fail(FaultCode.HOMING_FAILED)
                return 0.0
            return toward * HOME_LOCATE
        error = self._home_goal - steps  # back, pulloff: to the goal, then the next phase
        if abs(error) < 1.0:  # there (within a count, at a count in kp periods: stopped at once)
            self._rate[j] = 0.0
            self._steps[j] = self._home_goal
            if self._phase == "back":
                self._phase, self._home_from = "locate", float(self._steps[j])
            else:
                self._home_next()
            return 0.0
        return min(max(float(s.kp[j]) * error / COUNTS_PER_RAD, -HOME_BACK), HOME_BACK)

    def _home_next(self) -> None:
        """The joint pulled off its switch: the next, or ENABLED holding where they are."""
        assert self._steps is not None
        self._home_index += 1
        if self._home_index == N_JOINTS:
            self.state, self._target = ControllerState.ENABLED, None
            return
        self._phase = "seek"
        self._home_from = float(self._steps[HOME_ORDER[self._home_index]])
