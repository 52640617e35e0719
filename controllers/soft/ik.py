"""Inverse kinematics of the PCC arm: the paper's linearised step and a full damped solve.

Two methods, both batched over targets:

* :func:`linearised_ik` — paper 001, section 4: one step from a fixed reference,
  q = q_ref + J⁺(q_ref) (y_target − y(q_ref)), with J the pose Jacobian of
  :func:`controllers.soft.jacobian.pose_jacobian` in the paper's pose coordinates
  (x, y, z, yaw, pitch, roll). It is the CC prior u' = f_cc⁻¹(y) of the hybrid controller: cheap,
  exact only near the reference, and unconstrained (the result can leave the joint limits).
  The paper writes J⁺ = (JᵀJ)⁻¹Jᵀ, but J has rank 5 everywhere (see :mod:`.jacobian`), so the step
  uses the SVD pseudo-inverse with a relative cut-off (the minimum-norm joint step).
* :func:`solve_ik` — an iterative Levenberg–Marquardt (damped least-squares) solve with joint
  limits θ ∈ [0, θmax], α wrapped, L within the bellows range. It iterates in curvature-vector
  coordinates (u, v, L) = (θ cos α, θ sin α, L), in which the straight configuration θ = 0 is a
  regular point (in (α, θ) it is a coordinate singularity: ∂/∂α = 0 there), θ ≥ 0 and the wrap of
  α are automatic, and the θ limit is the disc u² + v² ≤ θmax² (steps are projected onto it).
  The error is position (m) and the rotation vector of R_target Rᵀ (rad, scaled to m by
  ``orientation_scale``), so there is no gimbal lock. Weights on the six error components select
  e.g. position-only IK (weights (1, 1, 1, 0, 0, 0)). Targets that do not converge from the first
  start are retried from seeded random starts within the limits; the result reports convergence,
  residuals and iteration counts per target.

Reachability. Two twist-free PCC segments reach only a 5-dimensional set of tip poses (the tip's
roll about its own axis follows from the rest, see :mod:`.jacobian`). A full 6-component target
taken from the arm (a recorded or forward-computed pose) is reachable; an arbitrary
(x, y, z, yaw, pitch, roll) generally is not, and :func:`solve_ik` then returns the weighted
least-squares compromise with ``converged`` False. Position-only targets (3 of 6 joints
redundant) and position + tip-axis targets are the natural tasks for arbitrary goals.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from controllers.soft.arm import ArmParams, JointLimits
from controllers.soft.jacobian import damped_pinv, geometric_jacobian_uvl, pose_jacobian
from controllers.soft.pcc import check_joints, forward, joints_from_uvl, uvl_from_joints
from controllers.soft.pose import (
    check_pose,
    check_transform,
    pose_difference,
    pose_from_transform,
    transform_from_pose,
)

_LINEAR_RCOND = 1e-10  # relative cut-off for the rank-5 Jacobian's zero singular value


def linearised_ik(y_target: np.ndarray, q_ref: np.ndarray, damping: float = 0.0) -> np.ndarray:
    """The paper's linearised inverse: q_ref + J⁺(q_ref) (y_target − y(q_ref)).

    Parameters
    ----------
    y_target : ndarray, shape (..., 6)
        Target poses (x, y, z, yaw, pitch, roll), m and rad.
    q_ref : ndarray, shape (3n,) or (..., 3n)
        Fixed reference configuration(s), broadcast against the targets.
    damping : float
        λ of the damped pseudo-inverse; 0 gives the Moore–Penrose inverse with singular values
        below 1e-10 σ_max dropped (J always has one zero singular value).

    Returns
    -------
    ndarray, shape (..., 3n)
        Joint estimate (α, θ, L) per segment. Not clamped to the joint limits; α is wrapped
        to [−π, π).
    """
    y_target = check_pose(y_target, "y_target")
    q_ref, _ = check_joints(q_ref, "q_ref")
    y_ref = pose_from_transform(forward(q_ref))
    Jp = damped_pinv(pose_jacobian(q_ref), damping, rcond=_LINEAR_RCOND)
    dy = pose_difference(y_target, np.broadcast_to(y_ref, y_target.shape))
    q = q_ref + np.einsum("...ij,...j->...i", Jp, dy)
    q[..., 0::3] = (q[..., 0::3] + np.pi) % (2 * np.pi) - np.pi
    return q


@dataclass(frozen=True)
class IKResult:
    """Outcome of :func:`solve_ik`, one entry per target (batch shape ``...``).

    Attributes
    ----------
    q : ndarray, shape (..., 3n)
        Best configuration found, (α, θ, L) per segment, within the limits; α ∈ (−π, π].
    converged : ndarray of bool, shape (...)
        Weighted position error ≤ tol and weighted orientation error ≤ tol_orientation.
    residual : ndarray, shape (...)
        Norm of the weighted error vector (position m, rotation scaled to m).
    position_error : ndarray, shape (...)
        |p_target − p(q)|, m (unweighted).
    orientation_error : ndarray, shape (...)
        Angle of R_target R(q)ᵀ, rad (unweighted).
    iterations : ndarray of int, shape (...)
        Levenberg–Marquardt iterations spent on the target, all starts together.
    starts : ndarray of int, shape (...)
        Starts used (1 = converged from the first).
    """

    q: np.ndarray
    converged: np.ndarray
    residual: np.ndarray
    position_error: np.ndarray
    orientation_error: np.ndarray
    iterations: np.ndarray
    starts: np.ndarray


def _rotation_vector(R: np.ndarray) -> np.ndarray:
    """Log map of rotation matrices (..., 3, 3) → rotation vectors (..., 3), rad."""
    cos = np.clip(0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0), -1.0, 1.0)
    angle = np.arccos(cos)
    w = 0.5 * np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )  # = sin(angle) · axis
    s = np.sin(angle)
    near_pi = (s < 1e-6) & (angle > 1.0)
    scale = np.where(angle < 1e-8, 1.0, angle / np.where(s > 0, s, 1.0))
    out = w * scale[..., None]
    if np.any(near_pi):
        # sin(angle) → 0 at π: take the axis from R + I (its columns are 2 cos² · axis).
        B = R[near_pi] + np.eye(3)
        col = np.argmax(np.linalg.norm(B, axis=-2), axis=-1)
        axis = B[np.arange(B.shape[0]), :, col]
        axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
        sign = np.where(np.einsum("ij,ij->i", axis, w[near_pi]) < 0, -1.0, 1.0)
        out[near_pi] = axis * (sign * angle[near_pi])[:, None]
    return out


def _project(x: np.ndarray, theta_max: np.ndarray, lmin: np.ndarray, lmax: np.ndarray) -> None:
    """Project (u, v, L) per segment onto the limits, in place."""
    u, v = x[..., 0::3], x[..., 1::3]
    t = np.hypot(u, v)
    shrink = np.where(t > theta_max, theta_max / np.where(t > 0, t, 1.0), 1.0)
    x[..., 0::3] = u * shrink
    x[..., 1::3] = v * shrink
    x[..., 2::3] = np.clip(x[..., 2::3], lmin, lmax)


def heuristic_start(T_target: np.ndarray, limits: JointLimits) -> np.ndarray:
    """A first guess from the target alone: all segments bent equally in one plane.

    The tip's z axis gives the total bend Θ and its plane α; each of the n segments takes
    θ = Θ/n in that plane, and the lengths are scaled together from the middle of their ranges so
    that a single arc of bend Θ would reach the target's distance from the base.

    Parameters
    ----------
    T_target : ndarray, shape (..., 4, 4)
    limits : JointLimits

    Returns
    -------
    ndarray, shape (..., 3n), within the limits.
    """
    n = limits.n_segments
    z = T_target[..., :3, 2]
    bend = np.arccos(np.clip(z[..., 2], -1.0, 1.0))
    alpha = np.arctan2(z[..., 1], z[..., 0])
    mid = 0.5 * (limits.length_min + limits.length_max)
    chord = np.linalg.norm(T_target[..., :3, 3], axis=-1)
    half = 0.5 * bend
    arc = chord / np.where(half > 1e-9, np.sin(half) / np.where(half > 1e-9, half, 1.0), 1.0)
    scale = arc / mid.sum()
    q = np.empty((*T_target.shape[:-2], 3 * n))
    q[..., 0::3] = alpha[..., None]
    q[..., 1::3] = np.minimum(bend[..., None] / n, limits.theta_max)
    q[..., 2::3] = np.clip(scale[..., None] * mid, limits.length_min, limits.length_max)
    return q


def _random_starts(rng: np.random.Generator, count: int, limits: JointLimits) -> np.ndarray:
    n = limits.n_segments
    q = np.empty((count, 3 * n))
    q[:, 0::3] = rng.uniform(-np.pi, np.pi, (count, n))
    q[:, 1::3] = rng.uniform(0.0, 1.0, (count, n)) * limits.theta_max
    q[:, 2::3] = rng.uniform(limits.length_min, limits.length_max, (count, n))
    return q


def _bounded_step(
    x: np.ndarray,
    J: np.ndarray,
    r: np.ndarray,
    lam: np.ndarray,
    lim: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> np.ndarray:
    """Marquardt step (JᵀJ + λ diag(JᵀJ)) δ = Jᵀ r with the blocking limits held (active set).

    Each segment's (u, v) is expressed in a radial/tangential basis at the current point; a
    radial coordinate on the θ limit, or an L on its bound, is frozen when the free step would
    push it outwards. Without this, projecting such steps back stalls the solve on the limit.
    """
    N, m = x.shape
    theta_max, lmin, lmax = lim
    u, v = x[:, 0::3], x[:, 1::3]
    t = np.hypot(u, v)
    cr = np.where(t > 0, u / np.where(t > 0, t, 1.0), 1.0)
    sr = np.where(t > 0, v / np.where(t > 0, t, 1.0), 0.0)
    # Q maps (radial, tangential, L) per segment to (u, v, L).
    Q = np.zeros((N, m, m))
    for i in range(m // 3):
        a, b, c = 3 * i, 3 * i + 1, 3 * i + 2
        Q[:, a, a], Q[:, a, b] = cr[:, i], -sr[:, i]
        Q[:, b, a], Q[:, b, b] = sr[:, i], cr[:, i]
        Q[:, c, c] = 1.0
    Jy = J @ Q
    A = np.swapaxes(Jy, -1, -2) @ Jy
    g = np.einsum("nki,nk->ni", Jy, r)
    diag = np.einsum("nii->ni", A) + 1e-12
    H = A + lam[:, None, None] * (diag[:, :, None] * np.eye(m))
    at_upper = np.zeros((N, m), dtype=bool)
    at_lower = np.zeros((N, m), dtype=bool)
    at_upper[:, 0::3] = t >= theta_max * (1.0 - 1e-12)
    at_upper[:, 2::3] = x[:, 2::3] >= lmax
    at_lower[:, 2::3] = x[:, 2::3] <= lmin
    free = np.ones((N, m), dtype=bool)
    for _ in range(3):
        Hf = np.where(free[:, :, None] & free[:, None, :], H, 0.0)
        Hf = Hf + np.eye(m) * (~free)[:, None, :]
        dy = np.linalg.solve(Hf, (g * free)[..., None])[..., 0]
        blocked = (at_upper & (dy > 0)) | (at_lower & (dy < 0))
        if not np.any(blocked):
            break
        free &= ~blocked
    return np.einsum("nij,nj->ni", Q, dy)


def _lm(
    x: np.ndarray,
    T_t: np.ndarray,
    w: np.ndarray,
    scale: float,
    lim: tuple[np.ndarray, np.ndarray, np.ndarray],
    tol: float,
    tol_orientation: float,
    damping: float,
    max_iter: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Levenberg–Marquardt on a flat batch: x (N, 3n) in (u, v, L); returns x, converged, iters."""
    N = x.shape[0]
    wv = np.concatenate([w[:3], w[3:] * scale])
    use_rot = bool(np.any(w[3:] > 0))
    _project(x, *lim)

    def evaluate(xb: np.ndarray, Tb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        T, J = geometric_jacobian_uvl(xb)
        e = np.empty((xb.shape[0], 6))
        e[:, :3] = Tb[:, :3, 3] - T[:, :3, 3]
        e[:, 3:] = _rotation_vector(Tb[:, :3, :3] @ np.swapaxes(T[:, :3, :3], -1, -2))
        return e * wv, J * wv[:, None], np.einsum("ij,ij->i", e * wv, e * wv)

    r, J, cost = evaluate(x, T_t)
    lam = np.full(N, damping)
    iters = np.zeros(N, dtype=int)
    done = np.zeros(N, dtype=bool)
    stalled = np.zeros(N, dtype=bool)
    for _ in range(max_iter):
        pos_ok = np.linalg.norm(r[:, :3], axis=1) <= tol
        rot_ok = (np.linalg.norm(r[:, 3:], axis=1) <= tol_orientation * scale) | (not use_rot)
        done |= pos_ok & rot_ok
        active = np.flatnonzero(~done & ~stalled)
        if active.size == 0:
            break
        iters[active] += 1
        step = _bounded_step(x[active], J[active], r[active], lam[active], lim)
        x_new = x[active] + step
        _project(x_new, *lim)
        r_new, J_new, cost_new = evaluate(x_new, T_t[active])
        better = cost_new < cost[active]
        acc = active[better]
        x[acc], r[acc], J[acc], cost[acc] = (
            x_new[better],
            r_new[better],
            J_new[better],
            cost_new[better],
        )
        lam[acc] = np.maximum(lam[acc] / 3.0, 1e-12)
        rej = active[~better]
        lam[rej] *= 4.0
        # A start that cannot lower its cost even with a tiny step is at a (projected) local
        # minimum; leave it for a restart.
        stalled[rej[lam[rej] > 1e8]] = True
    pos_ok = np.linalg.norm(r[:, :3], axis=1) <= tol
    rot_ok = (np.linalg.norm(r[:, 3:], axis=1) <= tol_orientation * scale) | (not use_rot)
    return x, pos_ok & rot_ok, iters


def solve_ik(
    y_target: np.ndarray,
    q0: np.ndarray | None,
    limits: JointLimits | ArmParams,
    weights: Sequence[float] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0),
    tol: float = 1e-9,
    max_iter: int = 60,
    *,
    tol_orientation: float = 1e-9,
    damping: float = 1e-3,
    orientation_scale: float = 0.3,
    restarts: int = 12,
    seed: int = 0,
) -> IKResult:
    """Full IK by damped least squares (Levenberg–Marquardt) with joint limits.

    Parameters
    ----------
    y_target : ndarray, shape (..., 6) or (..., 4, 4)
        Target poses (x, y, z, yaw, pitch, roll) in m and rad, or target transforms T_base_tip.
    q0 : ndarray, shape (3n,) or (..., 3n), or None
        First start (α, θ, L) per segment, broadcast to the targets; clipped into the limits.
        None: :func:`heuristic_start` from each target.
    limits : JointLimits or ArmParams
        θ ∈ [0, θmax] and L ∈ [Lmin, Lmax] per segment.
    weights : 6 floats ≥ 0
        On the error components (x, y, z, rot_x, rot_y, rot_z); (1, 1, 1, 0, 0, 0) is
        position-only IK. Rotation components are in rad times ``orientation_scale`` (m).
    tol : float
        Convergence threshold on the weighted position error, m.
    max_iter : int
        Iterations per start.
    tol_orientation : float
        Convergence threshold on the weighted rotation error, rad (ignored in position-only mode).
    damping : float
        Initial Marquardt damping (adapted per target).
    orientation_scale : float
        Metres that one radian of rotation error counts as.
    restarts : int
        Further starts (seeded random within the limits) for targets still unconverged.
    seed : int
        Seed of the restart generator (results are deterministic).

    Returns
    -------
    IKResult
    """
    if isinstance(limits, ArmParams):
        limits = limits.limits
    n = limits.n_segments
    y_target = np.asarray(y_target, dtype=float)
    if y_target.ndim >= 2 and y_target.shape[-2:] == (4, 4):
        T_t = check_transform(y_target, "y_target")
    else:
        T_t = transform_from_pose(check_pose(y_target, "y_target"))
    w = np.asarray(weights, dtype=float)
    if w.shape != (6,) or np.any(w < 0) or not np.any(w > 0):
        raise ValueError(f"weights must be 6 numbers ≥ 0, not all zero, got {weights!r}")
    if tol <= 0 or tol_orientation <= 0 or max_iter < 1 or restarts < 0:
        raise ValueError("tol and tol_orientation must be > 0, max_iter ≥ 1 and restarts ≥ 0")
    batch = T_t.shape[:-2]
    T_flat = T_t.reshape(-1, 4, 4)
    N = T_flat.shape[0]
    if q0 is None:
        q_start = heuristic_start(T_flat, limits)
    else:
        q0, n0 = check_joints(q0, "q0")
        if n0 != n:
            raise ValueError(f"q0 has {n0} segments, the limits {n}")
        q_start = np.broadcast_to(q0, (*batch, 3 * n)).reshape(N, 3 * n)
    lim = (limits.theta_max, limits.length_min, limits.length_max)
    args = (w, orientation_scale, lim, tol, tol_orientation, damping, max_iter)
    x, ok, iters = _lm(uvl_from_joints(q_start), T_flat, *args)
    starts = np.ones(N, dtype=int)
    rng = np.random.default_rng(seed)
    for _ in range(restarts):
        todo = np.flatnonzero(~ok)
        if todo.size == 0:
            break
        xr, okr, itr = _lm(
            uvl_from_joints(_random_starts(rng, todo.size, limits)), T_flat[todo], *args
        )
        iters[todo] += itr
        starts[todo] += 1
        # Keep the better of the old and the new solution for targets still failing.
        T_old, T_new = forward(joints_from_uvl(x[todo])), forward(joints_from_uvl(xr))
        better = okr | (
            _cost(T_new, T_flat[todo], w, orientation_scale)
            < _cost(T_old, T_flat[todo], w, orientation_scale)
        )
        x[todo[better]] = xr[better]
        ok[todo] = okr
    q = joints_from_uvl(x)
    T = forward(q)
    dp = np.linalg.norm(T_flat[:, :3, 3] - T[:, :3, 3], axis=1)
    rot = np.linalg.norm(
        _rotation_vector(T_flat[:, :3, :3] @ np.swapaxes(T[:, :3, :3], -1, -2)), axis=1
    )
    return IKResult(
        q=q.reshape(*batch, 3 * n),
        converged=ok.reshape(batch),
        residual=np.sqrt(_cost(T, T_flat, w, orientation_scale)).reshape(batch),
        position_error=dp.reshape(batch),
        orientation_error=rot.reshape(batch),
        iterations=iters.reshape(batch),
        starts=starts.reshape(batch),
    )


def _cost(T: np.ndarray, T_t: np.ndarray, w: np.ndarray, scale: float) -> np.ndarray:
    e = np.concatenate(
        [
            (T_t[:, :3, 3] - T[:, :3, 3]) * w[:3],
            _rotation_vector(T_t[:, :3, :3] @ np.swapaxes(T[:, :3, :3], -1, -2)) * w[3:] * scale,
        ],
        axis=1,
    )
    return np.einsum("ij,ij->i", e, e)
