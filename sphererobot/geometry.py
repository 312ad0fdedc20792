"""Frames, rails and rotations (seed paper, Sec. 2.2).

The functions here work on numbers and on CasADi symbols alike.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = [
    "RAIL_DIRECTIONS",
    "TETRAHEDRAL_ANGLE",
    "euler_rotation",
    "euler_to_quaternion",
    "quaternion_rotation",
    "quaternion_to_euler",
    "rotation_to_quaternion",
    "skew",
]

#: ``eps = acos(-1/3)``, the angle between two rails [rad] (Sec. 2.2).
TETRAHEDRAL_ANGLE = float(np.arccos(-1.0 / 3.0))


def _rails() -> np.ndarray:
    eps = TETRAHEDRAL_ANGLE
    u1 = np.array([0.0, 0.0, 1.0])
    u2 = np.array([np.sin(eps), 0.0, np.cos(eps)])  # R_eps u1, eq. (4)
    c, s = np.cos(2 * np.pi / 3), np.sin(2 * np.pi / 3)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # R_120, eq. (4)
    return np.column_stack([u1, u2, rz @ u2, rz.T @ u2])


#: Body-frame unit vectors of the four rails as columns (3 x 4), eq. (5). They sum to zero.
RAIL_DIRECTIONS = _rails()


def skew(v):
    """The cross-product matrix ``[v]x`` such that ``skew(a) @ b = a x b``."""
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]),
        ca.horzcat(v[2], 0, -v[0]),
        ca.horzcat(-v[1], v[0], 0),
    )


def _rz(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def _rx(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))


def euler_rotation(phi, theta, psi):
    """Body-to-world rotation ``R_phi R_theta R_psi`` (z-x'-z'' intrinsic), eq. (1)."""
    return ca.mtimes([_rz(phi), _rx(theta), _rz(psi)])


def quaternion_rotation(q):
    """Body-to-world rotation of the quaternion ``q = (w, x, y, z)``.

    Uses the homogeneous form divided by ``|q|^2``, so the matrix is a rotation for any
    non-zero ``q``: a quaternion slightly off the unit sphere (integration error) still gives
    an orthonormal frame.
    """
    w, x, y, z = q[0], q[1], q[2], q[3]
    n = w * w + x * x + y * y + z * z
    return (
        ca.vertcat(
            ca.horzcat(w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)),
            ca.horzcat(2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)),
            ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z),
        )
        / n
    )


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, av = a[0], a[1:]
    bw, bv = b[0], b[1:]
    return np.concatenate([[aw * bw - av @ bv], aw * bv + bw * av + np.cross(av, bv)])


def euler_to_quaternion(phi: float, theta: float, psi: float) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of ``R_phi R_theta R_psi`` (z-x'-z'')."""
    qz1 = np.array([np.cos(phi / 2), 0.0, 0.0, np.sin(phi / 2)])
    qx = np.array([np.cos(theta / 2), np.sin(theta / 2), 0.0, 0.0])
    qz2 = np.array([np.cos(psi / 2), 0.0, 0.0, np.sin(psi / 2)])
    return _qmul(_qmul(qz1, qx), qz2)


def rotation_to_quaternion(rot) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)``, with ``w >= 0``, of a 3 x 3 rotation matrix.

    Raises
    ------
    ValueError
        If ``rot`` is not a proper rotation (orthonormal, determinant +1) to 1e-6.
    """
    r = np.asarray(rot, dtype=float)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"rotation must be a finite 3x3 matrix, got shape {r.shape}")
    if np.abs(r.T @ r - np.eye(3)).max() > 1e-6 or abs(np.linalg.det(r) - 1) > 1e-6:
        raise ValueError("rotation must be orthonormal with determinant +1 (to 1e-6)")
    # Shepperd's method: pick the largest diagonal term for numerical stability.
    tr = np.trace(r)
    k = int(np.argmax([tr, r[0, 0], r[1, 1], r[2, 2]]))
    if k == 0:
        s = 2 * np.sqrt(1 + tr)
        q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif k == 1:
        s = 2 * np.sqrt(1 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif k == 2:
        s = 2 * np.sqrt(1 - r[0, 0] + r[1, 1] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2 * np.sqrt(1 - r[0, 0] - r[1, 1] + r[2, 2])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quaternion_to_euler(q) -> np.ndarray:
    """z-x'-z'' Euler angles ``(phi, theta, psi)`` of a quaternion, ``theta`` in [0, pi].

    At ``sin(theta) = 0`` the split between ``phi`` and ``psi`` is arbitrary; ``psi = 0``
    is returned there.
    """
    r = np.array(quaternion_rotation(np.asarray(q, dtype=float)), dtype=float)
    theta = np.arccos(np.clip(r[2, 2], -1.0, 1.0))
    if np.sin(theta) < 1e-12:
        return np.array([np.arctan2(r[1, 0], r[0, 0]), theta, 0.0])
    phi = np.arctan2(r[0, 2], -r[1, 2])
    psi = np.arctan2(r[2, 0], r[2, 1])
    return np.array([phi, theta, psi])
