"""Rotation conversions of the robot program writers without importing scipy (0.2 s of every program command).

The same values bit for bit as scipy's ``Rotation`` (``from_quat(...).as_matrix()``,
``from_matrix(...).as_quat()``, ``from_matrix(...).as_rotvec()``), which stays the reference and the
fallback: the same arithmetic in the same order (the rotation vector's atan2 and sin by the C library, as
scipy's compiled backend, in ``finplan._fastgeom.quat_rotvec``); a matrix scipy would first orthogonalise
(one not within 1e-12 of orthogonal) or refuse (determinant not positive), or any input without the compiled
extension, goes to scipy itself.  tests/test_perf_plan9.py compares the two.
"""

from __future__ import annotations

import numpy as np

from .._types import FloatArray
from ..tolerances import TOL

try:
    from .. import _fastgeom as _fg

    if not hasattr(_fg, "quat_rotvec"):  # pragma: no cover - an extension built before it was added
        _fg = None
except ImportError:  # pragma: no cover - installed without a C compiler
    _fg = None

__all__ = ["matrix_of_quats", "quats_of_matrices", "rotvecs_of_matrices"]



def matrix_of_quats(q_xyzw: FloatArray) -> FloatArray:
    """(n, 3, 3) ``Rotation.from_quat(q).as_matrix()`` of (n, 4) quaternions (x, y, z, w), normalised first."""
    q = np.asarray(q_xyzw, dtype=float).reshape(-1, 4)
    n = np.sqrt(((q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1]) + q[:, 2] * q[:, 2]) + q[:, 3] * q[:, 3])
    if not np.all(n > 0) or not np.all(np.isfinite(q)):
        from scipy.spatial.transform import Rotation

        return Rotation.from_quat(q).as_matrix()  # scipy's own error for a zero quaternion
    x, y, z, w = (q[:, i] / n for i in range(4))
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    m = np.empty((len(q), 3, 3))
    m[:, 0, 0] = x2 - y2 - z2 + w2
    m[:, 0, 1] = 2 * (xy - zw)
    m[:, 0, 2] = 2 * (xz + yw)
    m[:, 1, 0] = 2 * (xy + zw)
    m[:, 1, 1] = -x2 + y2 - z2 + w2
    m[:, 1, 2] = 2 * (yz - xw)
    m[:, 2, 0] = 2 * (xz - yw)
    m[:, 2, 1] = 2 * (yz + xw)
    m[:, 2, 2] = -x2 - y2 + z2 + w2
    return m


def _plainly_rotations(m: FloatArray) -> bool:
    """Whether every matrix is finite, of positive determinant and orthogonal well within scipy's 1e-12 (so
    that scipy takes it as it is)."""
    if not np.all(np.isfinite(m)):
        return False
    g = np.einsum("nij,nkj->nik", m, m)
    if not np.all(np.abs(g - np.eye(3)) <= TOL.rotation_ortho):  # well inside scipy's own 1e-12
        return False
    return bool(np.all(np.linalg.det(m) > 0.5))


def quats_of_matrices(R: FloatArray) -> FloatArray:
    """(n, 4) ``Rotation.from_matrix(R).as_quat()`` (x, y, z, w) of (n, 3, 3) rotation matrices."""
    m = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    if not _plainly_rotations(m):
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(m).as_quat()
    return _quats_plain(m)


def _quats_plain(m: FloatArray) -> FloatArray:
    """:func:`quats_of_matrices` of matrices :func:`_plainly_rotations` passed."""
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    choice = np.argmax(np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], tr], axis=-1), axis=-1)
    cases = (
        (1 - tr + 2 * m[:, 0, 0], m[:, 1, 0] + m[:, 0, 1], m[:, 2, 0] + m[:, 0, 2], m[:, 2, 1] - m[:, 1, 2]),
        (m[:, 1, 0] + m[:, 0, 1], 1 - tr + 2 * m[:, 1, 1], m[:, 2, 1] + m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0]),
        (m[:, 2, 0] + m[:, 0, 2], m[:, 2, 1] + m[:, 1, 2], 1 - tr + 2 * m[:, 2, 2], m[:, 1, 0] - m[:, 0, 1]),
        (m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1], 1 + tr),
    )
    q = np.empty((len(m), 4))
    for k, case in enumerate(cases):
        sel = choice == k
        if sel.any():
            q[sel] = np.stack([c[sel] for c in case], axis=-1)
    n = np.sqrt(((q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1]) + q[:, 2] * q[:, 2]) + q[:, 3] * q[:, 3])
    return q / n[:, None]


def rotvecs_of_matrices(R: FloatArray) -> FloatArray:
    """(n, 3) ``Rotation.from_matrix(R).as_rotvec()`` [rad] of (n, 3, 3) rotation matrices."""
    m = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    if _fg is None or not _plainly_rotations(m):
        from scipy.spatial.transform import Rotation

        return Rotation.from_matrix(m).as_rotvec()
    q = np.ascontiguousarray(_quats_plain(m))
    out = np.empty((len(q), 3))
    _fg.quat_rotvec(q, out)
    return out
