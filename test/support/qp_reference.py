"""An independent formulation of the MPC's QP (paper eq. 12-16) for the tests, in cvxpy.

Built from the plant's (A, B, C) only, not from the MPC's prediction matrices: the forced
response of move i is the torque *step* response of the absolute model started at sample i, the
free response sums A^t dx(k) onto y(k); cost and bounds are written out as the paper states them.
Solved with HiGHS (its active-set QP solver), a solver none of the MPC's back-ends uses.
"""
from __future__ import annotations

import cvxpy as cp
import numpy as np

from flexlink_control.mpc_settings import MPCSettings

__all__ = ["ReferenceQP"]


class ReferenceQP:
    """Eq. 12-16 in cvxpy, built from (A, B, C) without the MPC's matrices; solved by HiGHS."""

    def __init__(self, plant, s: MPCSettings):
        A, B, C = plant.A, plant.B.reshape(-1), plant.C
        hp, hc, n = s.prediction_horizon, s.control_horizon, plant.n
        # Unit torque step response y_step[j] = C x(j+1), x(0) = 0: the move at sample i adds
        # y_step[j - i] to y(k+j+1).
        x, y_step = np.zeros(n), np.empty((hp, 2))
        for j in range(hp):
            x = A @ x + B
            y_step[j] = C @ x
        Phi = np.zeros((hp, 2, hc))
        for i in range(hc):
            Phi[i:, :, i] = y_step[: hp - i]
        self.A, self.C, self.hp, self.hc, self.s = A, C, hp, hc, s
        js: list[int] = []
        if s.output_constraints:
            # "at prediction steps stride, 2 stride, ..., Hp": y(k+j), j = m * stride, and Hp.
            js = list(range(s.output_constraint_stride, hp + 1, s.output_constraint_stride))
            if js[-1] != hp:
                js.append(hp)
        Phi = Phi.reshape(2 * hp, hc)
        T = np.tile(np.eye(2), (hp, 1))
        w = np.sqrt(np.tile(np.asarray(s.q_weights), hp))
        # The tracking term sum |W (free + Phi dz - T y_ref)|^2 expanded in dz (a 2 Hp-row
        # least-squares term made Clarabel 10x slower): dz' WPhi'WPhi dz + 2 e0' W WPhi dz + const.
        WPhi = w[:, None] * Phi
        self._WPhi = WPhi
        self.lin = cp.Parameter(hc)
        self.y_con = cp.Parameter(2 * len(js)) if js else None
        self.z_prev = cp.Parameter()
        self.dz = cp.Variable(hc)
        self.slack = cp.Variable(2)
        H = WPhi.T @ WPhi + s.r_weight * np.eye(hc)
        cost = (cp.quad_form(self.dz, cp.psd_wrap(H)) + self.lin @ self.dz
                + s.slack_weight_linear * cp.sum(self.slack)
                + s.slack_weight_quadratic * cp.sum_squares(self.slack))
        torque = self.z_prev + cp.cumsum(self.dz)
        cons = [self.dz >= s.torque_rate_min, self.dz <= s.torque_rate_max,
                torque >= s.torque_min, torque <= s.torque_max, self.slack >= 0]
        if js:
            rows = np.concatenate([[2 * (j - 1), 2 * (j - 1) + 1] for j in js])
            y_con = self.y_con + Phi[rows] @ self.dz
            lo = np.tile(np.asarray(s.output_min), len(js))
            hi = np.tile(np.asarray(s.output_max), len(js))
            slack_rows = np.tile(np.eye(2), (len(js), 1))
            cons += [y_con <= hi + slack_rows @ self.slack, y_con >= lo - slack_rows @ self.slack]
            self._rows = rows
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        self.Phi, self.T, self.w, self.js = Phi, T, w, js

    def free_response(self, xi):
        """y(k+j), j = 1..Hp, with no moves: y(k) + C (A + A^2 + ... + A^j) dx(k)."""
        n = self.A.shape[0]
        d, acc, out = xi[:n].copy(), np.zeros(n), np.empty((self.hp, 2))
        for j in range(self.hp):
            d = self.A @ d
            acc += d
            out[j] = xi[n:] + self.C @ acc
        return out.reshape(-1)

    def solve(self, xi, y_ref, z_prev):
        """The optimal (dz, slack) for augmented state ``xi``, reference ``y_ref`` and previous
        torque ``z_prev``, by HiGHS' active-set QP solver. (Clarabel, interior point, was tried
        first: at 1e-11 gap tolerances its moves were still 1.5e-5 N m off on a step where the
        cost is ~3e3 and the Hessian's smallest eigenvalue 2, a flat valley a relative gap test
        cannot resolve; HiGHS ends on an active set and agrees with DAQP to ~5e-8.)"""
        free = self.free_response(xi)
        e0 = free - self.T @ np.asarray(y_ref, dtype=float)
        self.lin.value = 2.0 * self._WPhi.T @ (self.w * e0)
        if self.y_con is not None:
            self.y_con.value = free[self._rows]
        self.z_prev.value = float(z_prev)
        self.problem.solve(solver=cp.HIGHS)
        assert self.problem.status == cp.OPTIMAL, self.problem.status
        return self.dz.value.copy(), self.slack.value.copy()

    def cost(self, xi, y_ref, z_prev, dz, slack):
        """Eq. 15 with the slack penalty, evaluated (numpy) at one (dz, slack)."""
        s = self.s
        y = self.free_response(xi) + self.Phi @ dz
        e = self.w * (y - self.T @ np.asarray(y_ref))
        return float(e @ e + s.r_weight * dz @ dz + s.slack_weight_linear * slack.sum()
                     + s.slack_weight_quadratic * slack @ slack)

    def residuals(self, xi, y_ref, z_prev, dz, slack):
        """Every constraint of eq. 16 as ``g <= 0`` (numpy), in no particular order."""
        s = self.s
        torque = z_prev + np.cumsum(dz)
        g = [dz - s.torque_rate_max, s.torque_rate_min - dz, torque - s.torque_max,
             s.torque_min - torque, -slack]
        y = self.free_response(xi) + self.Phi @ dz
        for j in self.js:
            yj = y[2 * (j - 1): 2 * j]
            g += [yj - np.asarray(s.output_max) - slack, np.asarray(s.output_min) - slack - yj]
        return np.concatenate(g)
