"""The seed's worked example (its printed motions, `armtwin demo`): points in the base
frame (m) and the cup's pitch (rad). Joint move P1 -> P2 over 5 s, then a line P2 -> P3 over
3 s, the cup pointing down."""

from __future__ import annotations

import math

SEED_P1 = (0.91971765, -0.03076838, 0.27)
SEED_P2 = (0.0, 0.9, 0.3)
SEED_P3 = (0.0, 0.9, 0.0)
SEED_PITCH = -math.pi / 2
