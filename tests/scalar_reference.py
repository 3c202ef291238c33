"""The compiled scalar kinematics (twin/arm/_scalar.c) written again in plain Python: the
specification the C must equal bit for bit (tests/test_scalar.py compares them call by call).

Each function has the C function's name, arguments and results, and each expression the C's
operations in the C's order on IEEE doubles: Python's float arithmetic, `%` for the C's
py_mod (CPython's own float remainder), the math module's cos, sin, atan2 and sqrt (the
C library's), and the C library's own hypot and fmax through ctypes (math.hypot is CPython's
own algorithm, which may differ in the last bit). Lengths L (m), limits lo, hi (rad), joints
(rad) and points (m, the base frame) as _scalar.c's header says; the planar chain is in the
arm's vertical plane (r from the j1 axis, z up).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
from collections.abc import Sequence

import numpy as np

_LIBM = ctypes.CDLL(ctypes.util.find_library("m"))
for _name in ("hypot", "fmax"):
    getattr(_LIBM, _name).restype = ctypes.c_double
    getattr(_LIBM, _name).argtypes = (ctypes.c_double, ctypes.c_double)
hypot, fmax = _LIBM.hypot, _LIBM.fmax

PI = 3.141592653589793
TWO_PI = 6.283185307179586
INF = math.inf


def wrap(angle: float) -> float:
    return (angle + PI) % TWO_PI - PI


def _clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def planar(L: Sequence[float], q2: float, q3: float, q4: float) -> tuple[float, ...]:
    """r, z and dr/dq2..4, dz/dq2..4, summed from the tool inwards."""
    t3 = q2 + q3
    t4 = t3 + q4
    c2, s2, c3, s3, c4, s4 = math.cos(q2), math.sin(q2), math.cos(t3), math.sin(t3), \
        math.cos(t4), math.sin(t4)
    rz4, zz4 = L[3] * c4, L[3] * s4
    rz3, zz3 = L[2] * c3 + rz4, L[2] * s3 + zz4
    rz2, zz2 = L[1] * c2 + rz3, L[1] * s2 + zz3
    return (L[0] + rz2, zz2, -zz2, -zz3, -zz4, rz2, rz3, rz4)


def _reach(L: Sequence[float], q2: float, q3: float, q4: float) -> tuple[float, float]:
    """The tool point in the arm's plane, summed from L1 outwards."""
    t3 = q2 + q3
    t4 = t3 + q4
    r = L[0] + L[1] * math.cos(q2) + L[2] * math.cos(t3) + L[3] * math.cos(t4)
    z = L[1] * math.sin(q2) + L[2] * math.sin(t3) + L[3] * math.sin(t4)
    return r, z


def tool_point(L: Sequence[float], q1: float, q2: float, q3: float, q4: float) -> np.ndarray:
    r, z = _reach(L, q2, q3, q4)
    return np.array([r * math.cos(q1), r * math.sin(q1), z])


def jacobian(L: Sequence[float], q1: float, q2: float, q3: float, q4: float) -> np.ndarray:
    p = planar(L, q2, q3, q4)
    r, c1, s1 = p[0], math.cos(q1), math.sin(q1)
    return np.array([[-s1 * r, c1 * p[2], c1 * p[3], c1 * p[4]],
                     [c1 * r, s1 * p[2], s1 * p[3], s1 * p[4]],
                     [0.0, p[5], p[6], p[7]],
                     [0.0, s1, s1, s1],
                     [0.0, -c1, -c1, -c1],
                     [1.0, 0.0, 0.0, 0.0]])


def _two_link_core(d2: float, near: float, far: float) -> tuple[bool, float, float]:
    """A planar two-link chain reaching a point at squared distance d2: whether it is within
    reach, the elbow's angle and the turn from the line to the point to the near link."""
    c = (d2 - near * near - far * far) / (2.0 * near * far)
    reached = not (c > 1.0 + 1e-12 or c < -1.0 - 1e-12)
    c = c if -1.0 < c else -1.0
    c = c if c < 1.0 else 1.0
    s = math.sqrt(1.0 - c * c)
    return reached, math.atan2(s, c), math.atan2(far * s, near + far * c)


def _wrist(L: Sequence[float], radial: float, z: float, phi: float, cphi: float, sphi: float
           ) -> tuple[bool, list[list[float]]]:
    """The closed form's arm plane: whether the wrist is reached; q2, q3, q4 of the elbow up
    and down."""
    L2, L3, L4 = L[1], L[2], L[3]
    rw, zw = radial - L4 * cphi, z - L4 * sphi
    reached, elbow, turn = _two_link_core(rw * rw + zw * zw, L2, L3)
    base = math.atan2(zw, rw)
    out = []
    for down in (0, 1):
        sign = -1.0 if (rw >= 0.0) == (not down) else 1.0
        q2, q3 = (base - sign * turn + PI) % TWO_PI - PI, sign * elbow
        out.append([q2, q3, (phi - q2 - q3 + PI) % TWO_PI - PI])
    return reached, out


def closed_form(L: Sequence[float], lo: Sequence[float], hi: Sequence[float], x: float,
                y: float, z: float, rho: float, phi: float, within_limits: bool, e: float,
                names: tuple[str, ...], near: Sequence[float] | None
                ) -> tuple[bool, list[tuple[np.ndarray, float, str, float]], list[str]]:
    sort = near is not None
    yaw = math.atan2(y, x) if rho > 1e-12 else near[0] if near is not None else 0.0
    cphi, sphi = math.cos(phi), math.sin(phi)
    L1 = L[0]
    found: list[tuple[np.ndarray, float, str, float]] = []
    distances: list[float] = []
    rejected: list[str] = []
    reachable = False
    for turned in (0, 1):
        reached, wrists = _wrist(L, (-rho if turned else rho) - L1, z, phi, cphi, sphi)
        if not reached:
            continue
        reachable = True
        yaw_branch = wrap(yaw + PI) if turned else yaw
        c1, s1 = math.cos(yaw_branch), math.sin(yaw_branch)
        for down in (0, 1):
            q = [yaw_branch, *wrists[down]]
            name = names[2 * turned + down]
            if within_limits and not all(lo[k] <= q[k] <= hi[k] for k in range(4)):
                if not all(lo[k] - e <= q[k] <= hi[k] + e for k in range(4)):
                    rejected.append(name)
                    continue
                q = [_clamp(q[k], lo[k], hi[k]) for k in range(4)]
            rr, zz = _reach(L, q[1], q[2], q[3])
            cq, sq = c1, s1
            if q[0] != yaw_branch:
                cq, sq = math.cos(q[0]), math.sin(q[0])
            dx, dy, dz = rr * cq - x, rr * sq - y, zz - z
            at = len(found)
            distance = float(at)
            if near is not None and sort:
                d = [q[k] - near[k] for k in range(4)]
                distance = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + d[3] * d[3])
                while at > 0 and distances[at - 1] > distance:  # (stable: after equals)
                    at -= 1
                distances.insert(at, distance)
            found.insert(at, (np.array(q), math.sqrt(dx * dx + dy * dy + dz * dz), name,
                              distance))
    return reachable, found, rejected


def _evaluate(L: Sequence[float], t: Sequence[float], phi: float | None,
              q: Sequence[float]) -> dict[str, float]:
    """The search's state at q: the task error, its squared norm, r, cos/sin q1, the partials."""
    p = planar(L, q[1], q[2], q[3])
    s = {"r": p[0], "a2": p[2], "a3": p[3], "a4": p[4], "b2": p[5], "b3": p[6], "b4": p[7],
         "c1": math.cos(q[0]), "s1": math.sin(q[0])}
    s["ex"] = t[0] - s["r"] * s["c1"]
    s["ey"] = t[1] - s["r"] * s["s1"]
    s["ez"] = t[2] - p[1]
    s["ep"] = (phi - q[1] - q[2] - q[3] + PI) % TWO_PI - PI if phi is not None else 0.0
    s["err2"] = s["ex"] * s["ex"] + s["ey"] * s["ey"] + s["ez"] * s["ez"] + s["ep"] * s["ep"]
    return s


def dls(L: Sequence[float], lo: Sequence[float], hi: Sequence[float], t: Sequence[float],
        phi: float | None, q0: Sequence[float], tolerance: float, max_iterations: int,
        stall: float, mu: float, lambda_min: float
        ) -> tuple[np.ndarray, float, float, int, bool]:
    """ik._dls's damped least squares search with its active set and step halving."""
    q = [float(v) for v in q0]
    tol2, stall2, last2 = tolerance * tolerance, stall * stall, INF
    s = _evaluate(L, t, phi, q)
    iteration = 0
    while iteration <= max_iterations:
        if s["err2"] < tol2:
            return (np.array(q), math.sqrt(s["err2"]), math.sqrt(s["err2"] - s["ep"] * s["ep"]),
                    iteration, True)
        if iteration == max_iterations or (iteration >= 2 and s["err2"] > stall2 * last2):
            break
        last2 = s["err2"]
        er = s["c1"] * s["ex"] + s["s1"] * s["ey"]
        et = s["c1"] * s["ey"] - s["s1"] * s["ex"]
        lam = mu * s["err2"] + lambda_min
        r = s["r"]
        d1 = r * et / (r * r + lam)
        if (q[0] <= lo[0] and d1 < 0) or (q[0] >= hi[0] and d1 > 0):
            d1 = 0.0
        f = [1.0, 1.0, 1.0]
        A = [s["a2"], s["a3"], s["a4"]]
        B = [s["b2"], s["b3"], s["b4"]]
        on_limit = any(q[k] <= lo[k] or q[k] >= hi[k] for k in (1, 2, 3))
        d = [0.0, 0.0, 0.0]
        for _ in range(2):
            Aaa = A[0] * A[0] + A[1] * A[1] + A[2] * A[2] + lam
            Abb = B[0] * B[0] + B[1] * B[1] + B[2] * B[2] + lam
            Aab = A[0] * B[0] + A[1] * B[1] + A[2] * B[2]
            if phi is None:
                det = Aaa * Abb - Aab * Aab
                ya = (Abb * er - Aab * s["ez"]) / det
                yb = (Aaa * s["ez"] - Aab * er) / det
                d = [A[k] * ya + B[k] * yb for k in range(3)]
            else:
                Aac, Abc, Acc = A[0] + A[1] + A[2], B[0] + B[1] + B[2], f[0] + f[1] + f[2] + lam
                m11, m12 = Abb * Acc - Abc * Abc, Aab * Acc - Abc * Aac
                m13, m22 = Aab * Abc - Abb * Aac, Aaa * Acc - Aac * Aac
                m23, m33 = Aaa * Abc - Aab * Aac, Aaa * Abb - Aab * Aab
                det = Aaa * m11 - Aab * m12 + Aac * m13
                ya = (m11 * er - m12 * s["ez"] + m13 * s["ep"]) / det
                yb = (-m12 * er + m22 * s["ez"] - m23 * s["ep"]) / det
                yc = (m13 * er - m23 * s["ez"] + m33 * s["ep"]) / det
                d = [A[k] * ya + B[k] * yb + yc * f[k] for k in range(3)]
            if not on_limit:
                break
            g = [0.0 if (q[k + 1] <= lo[k + 1] and d[k] < 0) or (q[k + 1] >= hi[k + 1] and d[k] > 0)
                 else f[k] for k in range(3)]
            if g == f:
                break
            f = g
            A = [s[f"a{k + 2}"] * f[k] for k in range(3)]
            B = [s[f"b{k + 2}"] * f[k] for k in range(3)]
        step, steps, trial = 1.0, [d1, *d], None
        for _ in range(4):  # halve the step until the error falls
            n = [_clamp(q[k] + step * steps[k], lo[k], hi[k]) for k in range(4)]
            candidate = _evaluate(L, t, phi, n)
            if candidate["err2"] < s["err2"]:
                trial = candidate
                break
            step *= 0.5
        if trial is None:  # stuck
            return np.array(q), math.sqrt(s["err2"]), INF, iteration, False
        q, s = n, trial
        iteration += 1
    return np.array(q), math.sqrt(s["err2"]), INF, iteration, False


def _far_link_angles(d2: float, angle: float, near: float, far: float, out: list[float]) -> None:
    """The far link's absolute angles of a planar two-link chain reaching the point at squared
    distance d2 and `angle` from its base, both elbows; nothing out of its reach."""
    if near * far == 0.0:
        if abs(math.sqrt(d2) - near - far) <= 1e-12:
            out.append(angle)
        return
    reached, elbow, turn = _two_link_core(d2, near, far)
    if not reached:
        return
    out.append(angle - turn + elbow)
    out.append(angle + turn - elbow)


def critical(L: Sequence[float], lo: Sequence[float], hi: Sequence[float], z: float,
             radial: list[float]) -> list[float]:
    """The critical tool pitches, sorted, then the midpoints between neighbours."""
    L2, L3, L4 = L[1], L[2], L[3]
    found: list[float] = []
    for a in radial:
        d2, angle = a * a + z * z, math.atan2(z, a)
        _far_link_angles(d2, angle, L2 + L3, L4, found)
        _far_link_angles(d2, angle, abs(L2 - L3), L4, found)
        for held in (lo[2], hi[2]):  # q3 held: links 2 and 3 one rigid link
            _far_link_angles(d2, angle, hypot(L2 + L3 * math.cos(held), L3 * math.sin(held)), L4,
                      found)
        for held in (lo[3], hi[3]):  # q4 held: links 3 and 4 one, at mu to link 3
            mx, mz = L3 + L4 * math.cos(held), L4 * math.sin(held)
            first = len(found)
            _far_link_angles(d2, angle, L2, hypot(mx, mz), found)
            shift = held - math.atan2(mz, mx)
            found[first:] = [v + shift for v in found[first:]]
        for held in (lo[1], hi[1]):  # q2 held: links 3 and 4 from the elbow
            vx, vz = a - L2 * math.cos(held), z - L2 * math.sin(held)
            _far_link_angles(vx * vx + vz * vz, math.atan2(vz, vx), L3, L4, found)
    if not found:
        return [0.0]
    found = sorted(wrap(v) for v in found)
    nexts = [*found[1:], found[0] + TWO_PI]
    return [*found, *[(v + w) / 2.0 for v, w in zip(found, nexts, strict=True)]]


def scan(L: Sequence[float], lo: Sequence[float], hi: Sequence[float], z: float,
         yaws: list[float], radial: list[float], pitches: list[float], ref: Sequence[float],
         preferred: int, e: float) -> tuple[np.ndarray | None, float]:
    """Every closed-form branch at each pitch on each side; the one nearest ref."""
    branches: dict[tuple[int, int, int], tuple[list[float], float, bool, bool]] = {}
    first_preferred = -1
    for k, a in enumerate(radial):
        for j, phi in enumerate(pitches):
            reached, wrists = _wrist(L, a, z, phi, math.cos(phi), math.sin(phi))
            for down in (0, 1):
                q = wrists[down]
                over = -INF
                for i in range(3):
                    excess = fmax(lo[i + 1] - q[i], q[i] - hi[i + 1])
                    over = excess if excess > over else over
                ok = over <= e and reached
                branches[k, down, j] = (q, over, reached, ok)
                if ok and j < preferred and (first_preferred < 0 or j < first_preferred):
                    first_preferred = j
    if not any(b[3] for b in branches.values()):
        least = min((b[1] for b in branches.values() if b[2]), default=INF)
        return None, least if least > 0.0 else 0.0
    last = first_preferred if first_preferred >= 0 else len(pitches) - 1
    best, best_d2 = [0.0] * 4, INF
    for k in range(len(yaws)):
        for down in (0, 1):
            for j in range(last + 1):
                q, _, _, ok = branches[k, down, j]
                if not ok:
                    continue
                c = [_clamp(v, lo[i], hi[i]) for i, v in enumerate((yaws[k], *q))]
                d2 = 0.0
                for i in range(4):
                    d2 += (c[i] - ref[i]) * (c[i] - ref[i])
                if d2 < best_d2:  # (the first of equals)
                    best_d2, best = d2, c
    return np.array(best), 0.0


def branches(L: Sequence[float], x: np.ndarray, y: np.ndarray, z: np.ndarray, phi: np.ndarray,
             indices: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The closed form's branches `indices` for each target, limits not applied."""
    joints = np.empty((len(indices), len(x), 4))
    reached = np.empty((len(indices), len(x)), dtype=bool)
    for i, (xi, yi, zi, p) in enumerate(zip(x.tolist(), y.tolist(), z.tolist(), phi.tolist(),
                                            strict=True)):
        rho, yaw = hypot(xi, yi), math.atan2(yi, xi)
        cphi, sphi = math.cos(p), math.sin(p)
        for b, index in enumerate(indices):
            turned, down = divmod(index, 2)
            ok, wrists = _wrist(L, (-rho if turned else rho) - L[0], zi, p, cphi, sphi)
            joints[b, i] = [wrap(yaw + PI) if turned else yaw, *wrists[down]]
            reached[b, i] = ok
    return joints, reached
