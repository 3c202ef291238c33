"""Forward, differential and velocity kinematics of the seed's arm (pure numpy).

Frames: everything is in the base frame (DH frame 0, z up, see `twin.arm.model`). Units:
m, rad, m/s, rad/s. The tool point is the origin of DH frame 4 (the suction cup's face).

Because j2..j4 are parallel pitch axes, the arm is a base yaw q1 on top of a planar 3R chain:
with theta2 = q2, theta3 = q2 + q3, theta4 = q2 + q3 + q4 (= the tool pitch phi),

    r = L1 + L2 cos(theta2) + L3 cos(theta3) + L4 cos(theta4)     (radial distance)
    z =      L2 sin(theta2) + L3 sin(theta3) + L4 sin(theta4)
    x = r cos(q1),  y = r sin(q1)

which is the seed's X, Y, Z expression simplified (tests check it against a transcription).
Single-configuration functions check their inputs in Python and leave the chain's arithmetic
to `_scalar` (twin/arm/_scalar.c, the same expressions compiled: in CPython each float
operation costs more than the whole chain in C); the `*_batch` functions take (N, 4) arrays,
in numpy, and share no code with it.

Long (tests/test_layers.py LONG allows it): FK, the Jacobians, singularities and the velocity
kinematics, single and batch, share the input checks and the batch's planar-chain helpers;
apart, each would re-derive them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidInput
from ._scalar import jacobian as jacobian_of
from ._scalar import planar
from ._scalar import tool_point as point_of
from .model import MAX_ABS_M, MAX_ABS_RAD, N_JOINTS, ArmModel

JointsLike = Sequence[float] | np.ndarray

#: |sin(q3)| below this is an elbow singularity (arm stretched or folded).
ELBOW_SINGULAR = 1e-3
#: tool point closer than this to the j1 axis (m) makes the base yaw ineffective.
AXIS_SINGULAR = 1e-3


def unpack(model: ArmModel, q: JointsLike, check_limits: bool = True) -> tuple[float, ...]:
    """q as four Python floats, checked finite (and inside the limits when asked).

    The fast path of every single-configuration function; raises InvalidInput or
    JointLimitError with the same messages as `ArmModel.check_joints`.
    """
    try:
        q1, q2, q3, q4 = q.tolist() if type(q) is np.ndarray else q
        q1, q2, q3, q4 = float(q1), float(q2), float(q3), float(q4)
    except (TypeError, ValueError):
        model.check_joints(q, within_limits=False)  # raises the detailed error
        raise
    if check_limits:
        lo1, lo2, lo3, lo4 = model.limits.lower_floats
        hi1, hi2, hi3, hi4 = model.limits.upper_floats
        if lo1 <= q1 <= hi1 and lo2 <= q2 <= hi2 and lo3 <= q3 <= hi3 and lo4 <= q4 <= hi4:
            return q1, q2, q3, q4  # NaN fails the comparisons and takes the slow path
        model.check_joints((q1, q2, q3, q4))  # raises InvalidInput or JointLimitError
    elif not (abs(q1) <= MAX_ABS_RAD and abs(q2) <= MAX_ABS_RAD and abs(q3) <= MAX_ABS_RAD
              and abs(q4) <= MAX_ABS_RAD):  # NaN fails too
        model.check_joints((q1, q2, q3, q4), within_limits=False)  # raises the detailed error
    return q1, q2, q3, q4


def wrap_angle(angle: float) -> float:
    """angle (rad) wrapped into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def tool_point(model: ArmModel, q: JointsLike, check_limits: bool = True) -> np.ndarray:
    """p_base_tool (3,), m: the suction cup's face in the base frame."""
    q1, q2, q3, q4 = unpack(model, q, check_limits)
    return point_of(model.lengths, q1, q2, q3, q4)


def tool_pitch(model: ArmModel, q: JointsLike, check_limits: bool = True) -> float:
    """phi = q2 + q3 + q4 wrapped into [-pi, pi), rad; -pi/2 is the cup pointing down."""
    _, q2, q3, q4 = unpack(model, q, check_limits)
    return wrap_angle(q2 + q3 + q4)


def tool_pose(model: ArmModel, q: JointsLike, check_limits: bool = True) -> np.ndarray:
    """T_base_tool (4, 4): DH frame 4 in the base frame; x_tool is the cup's approach axis."""
    q1, q2, q3, q4 = unpack(model, q, check_limits)
    r, z = planar(model.lengths, q2, q3, q4)[:2]
    c1, s1 = math.cos(q1), math.sin(q1)
    cp, sp = math.cos(q2 + q3 + q4), math.sin(q2 + q3 + q4)
    # R = Rz(q1) Rx(pi/2) Rz(phi): columns x_tool, y_tool, z_tool
    return np.array((
        (c1 * cp, -c1 * sp, s1, r * c1),
        (s1 * cp, -s1 * sp, -c1, r * s1),
        (sp, cp, 0.0, z),
        (0.0, 0.0, 0.0, 1.0),
    ))


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """A_i = Rz(theta) Tz(d) Tx(a) Rx(alpha), the classic DH link transform (4, 4)."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array((
        (ct, -st * ca, st * sa, a * ct),
        (st, ct * ca, -ct * sa, a * st),
        (0.0, sa, ca, d),
        (0.0, 0.0, 0.0, 1.0),
    ))


def frames(model: ArmModel, q: JointsLike, check_limits: bool = True) -> np.ndarray:
    """T_base_i for the DH frames i = 0..4, shape (5, 4, 4), by the product of the DH table.

    Frame i sits on the axis of joint i + 1 (frame 4: the tool). This is the reference the
    closed-form functions are tested against, and what the URDF must agree with.
    """
    joints = unpack(model, q, check_limits)
    out = np.empty((N_JOINTS + 1, 4, 4))
    out[0] = np.eye(4)
    for i, (row, theta) in enumerate(zip(model.dh_table(), joints, strict=True)):
        link = dh_transform(theta + row.theta_offset, row.d, row.a, row.alpha)
        out[i + 1] = out[i] @ link
    return out


def jacobian_position(model: ArmModel, q: JointsLike, check_limits: bool = True) -> np.ndarray:
    """J_v (3, 4): d p_base_tool / d q, so that v_tool = J_v qd (m/s per rad/s)."""
    q1, q2, q3, q4 = unpack(model, q, check_limits)
    r, _, dr2, dr3, dr4, dz2, dz3, dz4 = planar(model.lengths, q2, q3, q4)
    c1, s1 = math.cos(q1), math.sin(q1)
    return np.array((
        (-s1 * r, c1 * dr2, c1 * dr3, c1 * dr4),
        (c1 * r, s1 * dr2, s1 * dr3, s1 * dr4),
        (0.0, dz2, dz3, dz4),
    ))


def jacobian(model: ArmModel, q: JointsLike, check_limits: bool = True) -> np.ndarray:
    """Geometric Jacobian (6, 4) in the base frame: rows (v_x, v_y, v_z, w_x, w_y, w_z).

    The linear rows are the tool point's velocity; the angular rows are the joint axes:
    z0 = (0, 0, 1) for j1 and z1 = (sin q1, -cos q1, 0) for the pitch joints.
    """
    q1, q2, q3, q4 = unpack(model, q, check_limits)
    return jacobian_of(model.lengths, q1, q2, q3, q4)


def jacobian_task(model: ArmModel, q: JointsLike, check_limits: bool = True) -> np.ndarray:
    """J_task (4, 4): d (x, y, z, phi) / d q, the square Jacobian of position + tool pitch."""
    J = np.empty((4, N_JOINTS))
    J[:3] = jacobian_position(model, q, check_limits)
    J[3] = (0.0, 1.0, 1.0, 1.0)
    return J


@dataclass(frozen=True)
class Singularity:
    """How close a configuration is to losing a direction of motion.

    manipulability: sqrt(det(J_v J_v^T)) of the position Jacobian (m^3); task_determinant:
    det(J_task) = -r L2 L3 sin(q3) for position + pitch, where r is the tool point's distance
    from the j1 axis. reasons lists what is singular: "arm stretched" / "arm folded"
    (|sin q3| < ELBOW_SINGULAR) and "tool over the base axis" (r < AXIS_SINGULAR m).
    """

    manipulability: float
    task_determinant: float
    reasons: tuple[str, ...]

    @property
    def singular(self) -> bool:
        return bool(self.reasons)


def manipulability(model: ArmModel, q: JointsLike, check_limits: bool = True) -> float:
    """Yoshikawa's measure sqrt(det(J_v J_v^T)) of the position Jacobian, m^3."""
    Jv = jacobian_position(model, q, check_limits)
    return math.sqrt(max(float(np.linalg.det(Jv @ Jv.T)), 0.0))


def singularity(model: ArmModel, q: JointsLike, check_limits: bool = True) -> Singularity:
    """The Singularity report for configuration q (rad)."""
    _, q2, q3, q4 = unpack(model, q, check_limits)
    r = planar(model.lengths, q2, q3, q4)[0]
    reasons = []
    if abs(math.sin(q3)) < ELBOW_SINGULAR:
        reasons.append("arm stretched" if math.cos(q3) > 0 else "arm folded")
    if abs(r) < AXIS_SINGULAR:
        reasons.append("tool over the base axis")
    return Singularity(
        manipulability=manipulability(model, q, check_limits=False),
        task_determinant=-r * model.L2 * model.L3 * math.sin(q3),
        reasons=tuple(reasons),
    )


def tool_velocity(
    model: ArmModel, q: JointsLike, qd: JointsLike, check_limits: bool = True
) -> np.ndarray:
    """Forward velocity kinematics: (v, w) = J(q) qd, shape (6,), m/s and rad/s, base frame."""
    rates = model.check_joints(qd, within_limits=False, what="joint velocities")
    return jacobian(model, q, check_limits) @ rates


@dataclass(frozen=True)
class JointVelocity:
    """Inverse velocity kinematics result.

    qd: joint velocities (rad/s) after damping and scaling; scale (0, 1]: the uniform factor
    applied so that every |qd_j| <= its velocity limit (1 when none was exceeded); damping:
    the lambda^2 used (0 away from singularities); achieved: the task velocity qd produces.
    """

    qd: np.ndarray
    scale: float
    damping: float
    achieved: np.ndarray


def joint_velocity(
    model: ArmModel,
    q: JointsLike,
    v_tool: Sequence[float] | np.ndarray,
    pitch_rate: float | None = None,
    *,
    damping: float = 1e-4,
    threshold: float = 0.02,
    check_limits: bool = True,
) -> JointVelocity:
    """Joint velocities (rad/s) for a tool point velocity v_tool (3,), m/s, base frame.

    With pitch_rate (rad/s) the task is position + pitch (square, 4x4), else position only
    (minimum-norm). Damped least squares qd = J^T (J J^T + lambda^2 I)^-1 xd with
    lambda^2 = damping (1 - w / threshold)^2 when the manipulability-like measure w
    (|det J_task| or Yoshikawa's) falls below `threshold`, so the velocity stays bounded
    near singularities. The result is scaled uniformly to respect the velocity limits.
    """
    q_arr = model.check_joints(q, within_limits=check_limits)
    v = np.array(v_tool, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InvalidInput(f"v_tool must be 3 finite numbers, got {np.asarray(v_tool).tolist()}")
    if pitch_rate is None:
        J = jacobian_position(model, q_arr, check_limits=False)
        xd = v
    else:
        if not math.isfinite(pitch_rate):
            raise InvalidInput(f"pitch_rate must be finite, got {pitch_rate}")
        J = jacobian_task(model, q_arr, check_limits=False)
        xd = np.append(v, pitch_rate)
    A = J @ J.T
    w = math.sqrt(max(float(np.linalg.det(A)), 0.0))
    lam2 = damping * (1.0 - w / threshold) ** 2 if w < threshold else 0.0
    qd = J.T @ np.linalg.solve(A + lam2 * np.eye(len(xd)), xd)
    ratio = float(np.max(np.abs(qd) / model.limits.velocity))
    scale = 1.0 / ratio if ratio > 1.0 else 1.0
    qd = qd * scale
    return JointVelocity(qd=qd, scale=scale, damping=lam2, achieved=J @ qd)


#: rows per block in the batch functions: big enough to amortise numpy's call overhead,
#: small enough that the temporaries stay in cache (3x faster than whole-array passes here)
BLOCK = 16384


def check_point(position: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    """A tool point (m, base frame) as three finite floats within +-MAX_ABS_M; InvalidInput
    otherwise (a point 1e308 m away would overflow its distance to infinity)."""
    try:
        x, y, z = position.tolist() if type(position) is np.ndarray else position
        x, y, z = float(x), float(y), float(z)
    except (TypeError, ValueError):
        raise InvalidInput(f"position must be 3 numbers (m), got {position!r}") from None
    if not (abs(x) <= MAX_ABS_M and abs(y) <= MAX_ABS_M and abs(z) <= MAX_ABS_M):  # NaN too
        raise InvalidInput(f"position must be finite and within +-{MAX_ABS_M:g} m, got "
                           f"{[x, y, z]}")
    return x, y, z


def check_batch(model: ArmModel, Q: np.ndarray, check_limits: bool = True,
                offset: int = 0) -> np.ndarray:
    """Q as a float (N, 4) array, checked finite (and inside the limits when asked).

    Errors name the first bad row, numbered from `offset`.
    """
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 2 or Q.shape[1] != N_JOINTS:
        raise InvalidInput(f"configurations must have shape (N, {N_JOINTS}), got {Q.shape}")
    lo, hi = model.limits.lower, model.limits.upper
    if check_limits and (Q >= lo).all() and (Q <= hi).all():  # NaN fails these too
        return Q
    finite = np.isfinite(Q).all(axis=1)
    if not finite.all():
        bad = int(np.argmin(finite))
        raise InvalidInput(f"configuration {bad + offset} is not finite: {Q[bad].tolist()}")
    if check_limits:
        bad = int(np.argmin(model.within_limits(Q)))
        model.check_limits(Q[bad], what=f"configuration {bad + offset}")
    return Q


def cos_sin(angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin of an array (rad) from the half-angle tangent t = tan(angle / 2):
    cos = (1 - t^2) / (1 + t^2), sin = 2 t / (1 + t^2), within 2.3e-16 of np.cos / np.sin.

    numpy's float64 sin and cos run element by element (~11 ns each here) while tan is
    vectorised (~5 ns): one tan instead of a sin and a cos halves the batch cost.
    """
    t = np.tan(angle * 0.5)
    t2 = t * t
    inverse = 1.0 / (1.0 + t2)
    sin = t * inverse
    sin *= 2.0
    np.subtract(1.0, t2, out=t2)
    t2 *= inverse
    return t2, sin


def link_cos_sin(Q: np.ndarray) -> tuple[np.ndarray, ...]:
    """cos and sin of q1 and of the links' absolute angles in the arm's plane (q2, q2 + q3,
    q2 + q3 + q4) for configurations Q (N, 4): (c1, s1, c2, s2, c3, s3, c4, s4)."""
    q2 = Q[:, 1]
    t3 = q2 + Q[:, 2]
    c1, s1 = cos_sin(Q[:, 0])
    c2, s2 = cos_sin(q2)
    c3, s3 = cos_sin(t3)
    c4, s4 = cos_sin(t3 + Q[:, 3])
    return c1, s1, c2, s2, c3, s3, c4, s4


def tool_points_batch(model: ArmModel, Q: np.ndarray, check_limits: bool = True) -> np.ndarray:
    """p_base_tool for N configurations: Q (N, 4) rad -> (N, 3) m."""
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 2 or Q.shape[1] != N_JOINTS:
        raise InvalidInput(f"configurations must have shape (N, {N_JOINTS}), got {Q.shape}")
    L1, L2, L3, L4 = model.lengths
    out = np.empty((len(Q), 3))
    for k in range(0, len(Q), BLOCK):
        q = check_batch(model, Q[k : k + BLOCK], check_limits, offset=k)
        c1, s1, c2, s2, c3, s3, c4, s4 = link_cos_sin(q)
        r = L1 + L2 * c2 + L3 * c3 + L4 * c4
        block = out[k : k + BLOCK]
        block[:, 2] = L2 * s2 + L3 * s3 + L4 * s4
        np.multiply(r, c1, out=block[:, 0])
        np.multiply(r, s1, out=block[:, 1])
    return out


def joint_points_batch(model: ArmModel, Q: np.ndarray) -> np.ndarray:
    """Positions (N, 4, 3), m, of the shoulder (j2 axis), elbow (j3), wrist (j4) and tool
    point for configurations Q (N, 4) (assumed checked): the DH frames 1..4's origins."""
    L1, L2, L3, L4 = model.lengths
    c1, s1, c2, s2, c3, s3, c4, s4 = link_cos_sin(Q)
    radial = np.stack([np.full_like(c1, L1), L1 + L2 * c2, L1 + L2 * c2 + L3 * c3,
                       L1 + L2 * c2 + L3 * c3 + L4 * c4], axis=1)
    height = np.stack([np.zeros_like(c1), L2 * s2, L2 * s2 + L3 * s3,
                       L2 * s2 + L3 * s3 + L4 * s4], axis=1)
    return np.stack([radial * c1[:, None], radial * s1[:, None], height], axis=2)


def tool_pitch_batch(model: ArmModel, Q: np.ndarray, check_limits: bool = True) -> np.ndarray:
    """phi = q2 + q3 + q4 wrapped into [-pi, pi) for N configurations, (N,) rad."""
    Q = check_batch(model, Q, check_limits)
    return (Q[:, 1:].sum(axis=1) + math.pi) % (2.0 * math.pi) - math.pi


def _tails_batch(model: ArmModel, Q: np.ndarray) -> tuple[np.ndarray, ...]:
    """cos q1, sin q1 and the chain's tail sums for N configurations: rz_k / zz_k = the
    radial / height reach of links k..4 (so dr/dq_k = -zz_k, dz/dq_k = rz_k)."""
    return _tails(model, link_cos_sin(Q))


def _tails(model: ArmModel, trig: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    """_tails_batch from the configurations' link_cos_sin."""
    _, L2, L3, L4 = model.lengths
    c1, s1, c2, s2, c3, s3, c4, s4 = trig
    rz4, zz4 = L4 * c4, L4 * s4
    rz3, zz3 = L3 * c3 + rz4, L3 * s3 + zz4
    rz2, zz2 = L2 * c2 + rz3, L2 * s2 + zz3
    return c1, s1, rz2, rz3, rz4, zz2, zz3, zz4


def jacobian_task_batch(model: ArmModel, Q: np.ndarray) -> np.ndarray:
    """J_task for N configurations (N, 4, 4); Q is assumed checked."""
    c1, s1, rz2, rz3, rz4, zz2, zz3, zz4 = _tails_batch(model, Q)
    r = model.L1 + rz2
    J = np.zeros((len(Q), 4, 4))
    J[:, 0, 0], J[:, 1, 0] = -s1 * r, c1 * r
    for k, (dr, dz) in enumerate(((-zz2, rz2), (-zz3, rz3), (-zz4, rz4)), start=1):
        J[:, 0, k], J[:, 1, k], J[:, 2, k] = c1 * dr, s1 * dr, dz
    J[:, 3, 1:] = 1.0
    return J


def solve_task_batch(model: ArmModel, Q: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """qd with J_task(q) qd = xd for N configurations Q (N, 4) and task rates xd (N, 4)
    (v_x, v_y, v_z in m/s, pitch rate in rad/s); NaN rows where J_task is singular.

    In the frame turned by q1 the yaw row decouples (qd1 = v_tangential / r) and the pitch
    row (0, 1, 1, 1) leaves a 2x2 system with determinant L2 L3 sin(q3): closed form, no
    LAPACK call per configuration.
    """
    return _task_solver(model, _tails_batch(model, Q))(xd)


def task_rates_batch(model: ArmModel, Q: np.ndarray, xd: np.ndarray,
                     xdd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """qd = J_task^-1 xd and qdd = J_task^-1 (xdd - Jdot qd) (N, 4) for configurations Q
    (N, 4) and task rates xd, xdd (N, 4): solve_task_batch twice and task_bias_batch between,
    on one pass of the configurations' sines and cosines and one inverse of J_task."""
    trig = link_cos_sin(Q)
    solve = _task_solver(model, _tails(model, trig))
    qd = solve(xd)
    return qd, solve(xdd - _bias(model, trig, qd))


def _task_solver(model: ArmModel,
                 tails: tuple[np.ndarray, ...]) -> Callable[[np.ndarray], np.ndarray]:
    """solve_task_batch's solve for the configurations' _tails, its inverse determinants
    taken once (NaN where singular, so that whole rows come out NaN there)."""
    c1, s1, rz2, rz3, rz4, zz2, zz3, zz4 = tails
    r = model.L1 + rz2
    # rows: dr/dq_k = -zz_k, dz/dq_k = rz_k; subtract column 4 times the pitch row
    a2, a3 = zz4 - zz2, zz4 - zz3
    b2, b3 = rz2 - rz4, rz3 - rz4
    det = a2 * b3 - a3 * b2
    singular = (np.abs(det) < 1e-12) | (np.abs(r) < 1e-12)
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse_det = np.where(singular, np.nan, 1.0 / det)
        inverse_r = np.where(singular, np.nan, 1.0 / r)
    a2, a3, b2, b3 = a2 * inverse_det, a3 * inverse_det, b2 * inverse_det, b3 * inverse_det

    def solve(xd: np.ndarray) -> np.ndarray:
        vx, vy, vz, w = xd.T
        e1 = c1 * vx + s1 * vy + zz4 * w  # the radial rate, less the pitch row's share
        e2 = vz - rz4 * w
        out = np.empty((4, len(xd)))  # (the transpose is returned: a column is a row here)
        np.multiply(c1 * vy - s1 * vx, inverse_r, out=out[0])
        np.subtract(e1 * b3, a3 * e2, out=out[1])
        np.subtract(a2 * e2, b2 * e1, out=out[2])
        np.subtract(w - out[1], out[2], out=out[3])
        return out.T

    return solve


def task_bias_batch(model: ArmModel, Q: np.ndarray, Qd: np.ndarray) -> np.ndarray:
    """Jdot(q) qd for position + pitch, (N, 4): the task acceleration at zero joint
    acceleration (centripetal and Coriolis terms), so that xdd = J qdd + Jdot qd."""
    return _bias(model, link_cos_sin(Q), Qd)


def _bias(model: ArmModel, trig: tuple[np.ndarray, ...], Qd: np.ndarray) -> np.ndarray:
    """task_bias_batch from the configurations' link_cos_sin."""
    L1, L2, L3, L4 = model.lengths
    w1, w2 = Qd[:, 0], Qd[:, 1]
    w3 = w2 + Qd[:, 2]
    w4 = w3 + Qd[:, 3]
    c1, s1, c2, s2, c3, s3, c4, s4 = trig
    r = L1 + L2 * c2 + L3 * c3 + L4 * c4
    rd = -(L2 * s2 * w2 + L3 * s3 * w3 + L4 * s4 * w4)
    rdd = -(L2 * c2 * w2**2 + L3 * c3 * w3**2 + L4 * c4 * w4**2)  # at zero joint acceleration
    zdd = -(L2 * s2 * w2**2 + L3 * s3 * w3**2 + L4 * s4 * w4**2)
    out = np.zeros((4, len(Qd)))  # (the transpose is returned: a column is a row here)
    out[0] = c1 * rdd - 2.0 * s1 * w1 * rd - c1 * w1**2 * r
    out[1] = s1 * rdd + 2.0 * c1 * w1 * rd - s1 * w1**2 * r
    out[2] = zdd
    return out.T
