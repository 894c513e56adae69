"""The OSC of :mod:`tandem.control.osc`, compiled with numba: one fused loop over all arms.

The numpy version costs ~40 small batched array operations per control update, whose
per-call overhead dominated a 100 Hz control loop at 128 environments. This kernel reads
MuJoCo's batched arrays directly (joint axes and anchors, the CSR mass matrix, bias forces,
the end-effector site), builds each arm's Jacobian, and computes the same torques with
Cholesky solves (both matrices are symmetric positive definite) into preallocated scratch,
arms one after another: numba's thread pool would spin against MuJoCo's threads on a
small machine, which cost more than it saved. Tests check it against the numpy reference.
"""

from __future__ import annotations

import numba
import numpy as np

from tandem.config import OSCConfig

NJ = 7


@numba.njit(cache=True)
def _cholesky(a, low, n):
    """Write the lower Cholesky factor of SPD ``a`` [n, n] into ``low``."""
    for i in range(n):
        for j in range(i + 1):
            s = a[i, j]
            for k in range(j):
                s -= low[i, k] * low[j, k]
            if i == j:
                low[i, i] = np.sqrt(max(s, 1e-12))
            else:
                low[i, j] = s / low[j, j]
        for j in range(i + 1, n):
            low[i, j] = 0.0


@numba.njit(cache=True)
def _chol_solve_vec(low, x, n):
    """Solve (L L^T) y = x in place for a vector x [n]."""
    for i in range(n):
        s = x[i]
        for k in range(i):
            s -= low[i, k] * x[k]
        x[i] = s / low[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, n):
            s -= low[k, i] * x[k]
        x[i] = s / low[i, i]


@numba.njit(cache=True)
def _rot_error(rt, r, out):
    """Rotation vector turning r [9] into rt [3, 3], world frame (as osc.orientation_error)."""
    # e = rt @ r^T, r given row-major as MuJoCo's xmat.
    e00 = rt[0, 0] * r[0] + rt[0, 1] * r[1] + rt[0, 2] * r[2]
    e01 = rt[0, 0] * r[3] + rt[0, 1] * r[4] + rt[0, 2] * r[5]
    e02 = rt[0, 0] * r[6] + rt[0, 1] * r[7] + rt[0, 2] * r[8]
    e10 = rt[1, 0] * r[0] + rt[1, 1] * r[1] + rt[1, 2] * r[2]
    e11 = rt[1, 0] * r[3] + rt[1, 1] * r[4] + rt[1, 2] * r[5]
    e12 = rt[1, 0] * r[6] + rt[1, 1] * r[7] + rt[1, 2] * r[8]
    e20 = rt[2, 0] * r[0] + rt[2, 1] * r[1] + rt[2, 2] * r[2]
    e21 = rt[2, 0] * r[3] + rt[2, 1] * r[4] + rt[2, 2] * r[5]
    e22 = rt[2, 0] * r[6] + rt[2, 1] * r[7] + rt[2, 2] * r[8]
    t0 = 1 + e00 + e11 + e22
    t1 = 1 + e00 - e11 - e22
    t2 = 1 - e00 + e11 - e22
    t3 = 1 - e00 - e11 + e22
    if t0 >= t1 and t0 >= t2 and t0 >= t3:
        s = np.sqrt(max(t0, 1e-12)) * 2
        w, x, y, z = s / 4, (e21 - e12) / s, (e02 - e20) / s, (e10 - e01) / s
    elif t1 >= t2 and t1 >= t3:
        s = np.sqrt(max(t1, 1e-12)) * 2
        w, x, y, z = (e21 - e12) / s, s / 4, (e01 + e10) / s, (e02 + e20) / s
    elif t2 >= t3:
        s = np.sqrt(max(t2, 1e-12)) * 2
        w, x, y, z = (e02 - e20) / s, (e01 + e10) / s, s / 4, (e12 + e21) / s
    else:
        s = np.sqrt(max(t3, 1e-12)) * 2
        w, x, y, z = (e10 - e01) / s, (e02 + e20) / s, (e12 + e21) / s, s / 4
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    nrm = np.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / nrm, x / nrm, y / nrm, z / nrm
    sh = np.sqrt(x * x + y * y + z * z)
    f = 2 * np.arctan2(sh, w) / sh if sh > 1e-9 else 2.0
    out[0], out[1], out[2] = x * f, y * f, z * f


@numba.njit(cache=True)
def _clip(v, n, max_norm):
    s = 0.0
    for i in range(n):
        s += v[i] * v[i]
    s = np.sqrt(s)
    if s > max_norm:
        for i in range(n):
            v[i] *= max_norm / s


@numba.njit(cache=True)
def _osc_kernel(
    gains,
    qpos,
    qvel,
    mass_csr,
    qfrc_bias,
    xaxis,
    xanchor,
    site_xpos,
    site_xmat,
    qadr,
    dadr,
    jnt,
    csr,
    site,
    pos_t,
    rot_t,
    q_home,
    limit,
    out,
    scratch,
):
    kp_p, kp_r, zeta, kp_n, lam_reg, max_p, max_r = gains
    kd_p = 2 * zeta * np.sqrt(kp_p)
    kd_r = 2 * zeta * np.sqrt(kp_r)
    kd_n = 2 * np.sqrt(kp_n)
    n_env = qpos.shape[0]
    n_arm = qadr.shape[0]
    for flat in range(n_env * n_arm):
        e = flat // n_arm
        a = flat % n_arm
        sc = scratch[flat]
        jac = sc[0:6, 0:NJ]
        m = sc[6:13, 0:NJ]
        low_m = sc[13:20, 0:NJ]
        minv_jt = sc[20:27, 0:6]
        lam_inv = sc[27:33, 0:6]
        low_l = sc[33:39, 0:6]
        vec = sc[39]  # 7 slots reused as 6-vectors
        tau = sc[40]
        tau_n = sc[41]
        pos = site_xpos[e, site[a]]
        rot = site_xmat[e, site[a]]
        # Jacobian of a chain of hinges: linear axis x (p - anchor), angular axis.
        for j in range(NJ):
            ax = xaxis[e, jnt[a, j]]
            an = xanchor[e, jnt[a, j]]
            dx, dy, dz = pos[0] - an[0], pos[1] - an[1], pos[2] - an[2]
            jac[0, j] = ax[1] * dz - ax[2] * dy
            jac[1, j] = ax[2] * dx - ax[0] * dz
            jac[2, j] = ax[0] * dy - ax[1] * dx
            jac[3, j] = ax[0]
            jac[4, j] = ax[1]
            jac[5, j] = ax[2]
            for k in range(NJ):
                m[j, k] = mass_csr[e, csr[a, j, k]]
        _cholesky(m, low_m, NJ)
        # minv_jt = M^-1 J^T, column by column.
        for c in range(6):
            for j in range(NJ):
                vec[j] = jac[c, j]
            _chol_solve_vec(low_m, vec, NJ)
            for j in range(NJ):
                minv_jt[j, c] = vec[j]
        for r in range(6):
            for c in range(6):
                s = 0.0
                for j in range(NJ):
                    s += jac[r, j] * minv_jt[j, c]
                lam_inv[r, c] = s
            lam_inv[r, r] += lam_reg
        _cholesky(lam_inv, low_l, 6)
        # Task-space PD acceleration, into vec[0:6].
        for i in range(3):
            vec[i] = pos_t[e, a, i] - pos[i]
        _clip(vec, 3, max_p)
        err_r = sc[42, 0:3]
        _rot_error(rot_t[e, a], rot, err_r)
        _clip(err_r, 3, max_r)
        for r in range(6):
            tw = 0.0
            for j in range(NJ):
                tw += jac[r, j] * qvel[e, dadr[a, j]]
            if r < 3:
                vec[r] = kp_p * vec[r] - kd_p * tw
            else:
                vec[r] = kp_r * err_r[r - 3] - kd_r * tw
        _chol_solve_vec(low_l, vec, 6)  # wrench = Lambda acc
        for j in range(NJ):
            s = 0.0
            for r in range(6):
                s += jac[r, j] * vec[r]
            tau[j] = s
        if kp_n > 0:
            for j in range(NJ):
                vec[j] = kp_n * (q_home[a, j] - qpos[e, qadr[a, j]]) - kd_n * qvel[e, dadr[a, j]]
            for j in range(NJ):
                s = 0.0
                for k in range(NJ):
                    s += m[j, k] * vec[k]
                tau_n[j] = s
            # N^T tau_n = tau_n - J^T Lambda (J M^-1) tau_n, with J M^-1 = (M^-1 J^T)^T.
            for r in range(6):
                s = 0.0
                for j in range(NJ):
                    s += minv_jt[j, r] * tau_n[j]
                vec[r] = s
            _chol_solve_vec(low_l, vec, 6)
            for j in range(NJ):
                s = 0.0
                for r in range(6):
                    s += jac[r, j] * vec[r]
                tau[j] += tau_n[j] - s
        for j in range(NJ):
            t = tau[j] + qfrc_bias[e, dadr[a, j]]
            out[e, a, j] = min(max(t, -limit[j]), limit[j])


class FusedOSC:
    """OSC torques for every arm of every simulation in one compiled call.

    Holds the model addresses and scratch memory; :meth:`__call__` reads the backend's
    arrays as they are. Same result as :func:`tandem.control.osc.osc_torques` on the
    gathered inputs.
    """

    def __init__(self, cfg: OSCConfig, num_envs: int, qadr, dadr, jnt, csr, site, q_home, torque_limit):
        self.gains = np.array(
            [
                cfg.kp_pos,
                cfg.kp_ori,
                cfg.damping_ratio,
                cfg.kp_null,
                cfg.lambda_reg,
                cfg.max_pos_error,
                cfg.max_ori_error,
            ]
        )
        self.idx = tuple(np.ascontiguousarray(x, dtype=np.int64) for x in (qadr, dadr, jnt, csr, site))
        n_arm = self.idx[0].shape[0]
        self.q_home = np.ascontiguousarray(q_home, dtype=np.float64)
        self.limit = np.ascontiguousarray(torque_limit, dtype=np.float64)
        self.out = np.zeros((num_envs, n_arm, NJ))
        self.scratch = np.zeros((num_envs * n_arm, 43, NJ))

    def __call__(self, qpos, qvel, mass_csr, qfrc_bias, xaxis, xanchor, site_xpos, site_xmat, pos_t, rot_t):
        """Torques [N, A, 7] (a buffer reused by the next call)."""
        n = qpos.shape[0]
        _osc_kernel(
            self.gains,
            qpos,
            qvel,
            mass_csr,
            qfrc_bias,
            xaxis,
            xanchor,
            site_xpos,
            site_xmat,
            *self.idx,
            np.ascontiguousarray(pos_t),
            np.ascontiguousarray(rot_t),
            self.q_home,
            self.limit,
            self.out[:n],
            self.scratch,
        )
        return self.out[:n]
