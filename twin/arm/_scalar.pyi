"""Types of twin/arm/_scalar.c: the arm's kinematics' arithmetic, compiled."""

from collections.abc import Sequence

import numpy as np

Four = tuple[float, float, float, float]

def planar(lengths: Four, q2: float, q3: float, q4: float) -> tuple[
    float, float, float, float, float, float, float, float]: ...
def tool_point(lengths: Four, q1: float, q2: float, q3: float, q4: float) -> np.ndarray: ...
def jacobian(lengths: Four, q1: float, q2: float, q3: float, q4: float) -> np.ndarray: ...
def closed_form(lengths: Four, lower: tuple[float, ...], upper: tuple[float, ...], x: float,
                y: float, z: float, rho: float, phi: float, within_limits: bool,
                rounding: float, names: tuple[str, ...], near: tuple[float, ...] | None) -> tuple[
    bool, list[tuple[np.ndarray, float, str, float]], list[str]]: ...
def dls(lengths: Four, lower: tuple[float, ...], upper: tuple[float, ...],
        target: tuple[float, float, float], phi: float | None, q: Sequence[float],
        tolerance: float, max_iterations: int, stall: float, mu: float,
        lambda_min: float) -> tuple[np.ndarray, float, float, int, bool]: ...
def critical(lengths: Four, lower: tuple[float, ...], upper: tuple[float, ...], z: float,
             radial: list[float]) -> list[float]: ...
def scan(lengths: Four, lower: tuple[float, ...], upper: tuple[float, ...], z: float,
         yaws: list[float], radial: list[float], pitches: list[float], ref: Sequence[float],
         preferred: int, rounding: float) -> tuple[np.ndarray | None, float]: ...
def branches(lengths: Four, x: np.ndarray, y: np.ndarray, z: np.ndarray, phi: np.ndarray,
             indices: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]: ...
