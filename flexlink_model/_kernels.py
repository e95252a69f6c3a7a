"""Compiled inner loop of the fixed-step integrator (numba).

At 12 elastic DOFs a step is a few hundred multiply-adds; in numpy the cost is the ~1 us overhead
of each of the ~60 small array operations per step, which caps the simulator near 15x real time
at 1 ms. Compiled, the same arithmetic runs in ~2-3 us. The kernel mirrors, operation for
operation, ``FlexibleLinkModel.mass_matrix`` and ``generalized_forces`` (a test checks that the
compiled residual equals the numpy one to rounding).
"""
from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["residual", "generalized_alpha_step", "pack", "run_held_torques", "hold_torque"]


@numba.njit(cache=True, fastmath=False)
def residual(n, pos, vel, acc, torque, K, Cd, G, M, D, c, b, d0, inertia0, g, viscous=0.0,
             coulomb=0.0, coulomb_velocity=1.0):
    """M(u) acc - h(pos, vel, torque), shape (n + 1,); hub friction viscous * q' +
    coulomb * tanh(q' / coulomb_velocity) as ``FlexibleLinkModel.hub_friction``."""
    u = pos[:n]
    q = pos[n]
    du = vel[:n]
    dq = vel[n]
    ddu = acc[:n]
    ddq = acc[n]
    cq, sq = math.cos(q), math.sin(q)
    # gravity in the rotating frame: R(q)^T g
    gx = cq * g[0] + sq * g[1]
    gy = -sq * g[0] + cq * g[1]
    out = np.empty(n + 1)
    cu = 0.0
    cdu = 0.0
    mu_du = 0.0
    umu = 0.0
    dux = 0.0
    duy = 0.0
    coup_ddu = 0.0
    for i in range(n):
        cu += c[i] * u[i]
        cdu += c[i] * du[i]
        dux += D[0, i] * u[i]
        duy += D[1, i] * u[i]
    for i in range(n):
        ku = 0.0
        cddu = 0.0
        gu = 0.0
        gdu = 0.0
        mu = 0.0
        mddu = 0.0
        for j in range(n):
            ku += K[i, j] * u[j]
            cddu += Cd[i, j] * du[j]
            gu += G[i, j] * u[j]
            gdu += G[i, j] * du[j]
            mu += M[i, j] * u[j]
            mddu += M[i, j] * ddu[j]
        coupling = b[i] - gu
        coup_ddu += coupling * ddu[i]
        mu_du += mu * du[i]
        umu += mu * u[i]
        h = (-ku - cddu + dq * dq * (c[i] + mu) + 2.0 * dq * gdu
             + D[0, i] * gx + D[1, i] * gy)
        out[i] = mddu + coupling * ddq - h
    inertia = inertia0 + 2.0 * cu + umu
    # g_local^T J s with J s = [-s_y, s_x], s = d0 + D u
    sx = d0[0] + dux
    sy = d0[1] + duy
    hq = (torque - 2.0 * dq * (cdu + mu_du) + (-gx * sy + gy * sx)
          - (viscous * dq + coulomb * math.tanh(dq / coulomb_velocity)))
    out[n] = coup_ddu + inertia * ddq - hq
    return out


def pack(model, hhbeta, hgamma, scale, h, beta, gamma, alpha_m, alpha_f):
    """Pack the model's matrices and the scheme's constants into three contiguous arrays
    (few arguments keep numba's per-call dispatch cheap)."""
    m = model.matrices
    matrices = np.ascontiguousarray(np.stack([m.stiffness, m.damping, m.gyro, m.mass]))
    vectors = np.ascontiguousarray(np.stack([m.axial_moment, m.rotation_moment,
                                             m.first_moment[0], m.first_moment[1]]))
    constants = np.array([m.rigid_first_moment[0], m.rigid_first_moment[1],
                          m.rigid_inertia + model.params.hub_inertia, model.g[0], model.g[1],
                          hhbeta, hgamma, scale, h, beta, gamma, alpha_m, alpha_f,
                          model.params.hub_viscous_friction, model.params.hub_coulomb_friction,
                          model.params.hub_coulomb_velocity])
    return matrices, vectors, constants


@numba.njit(cache=True, fastmath=False)
def generalized_alpha_step(x, acc_n, a_n, torque, torque_jump, iterations, iteration_inverse,
                           mass_inverse, matrices, vectors, constants):
    """One generalised-alpha step with modified Newton; returns (state, acc, a_next).

    ``x`` = [pos, vel] at the start, ``acc_n`` the true and ``a_n`` the acceleration-like
    variable there (see ``FixedStepIntegrator``). ``torque_jump`` is the change of the held
    torque at the start of this step: the accelerations jump with it, by M(u)^-1 e_q times the
    jump, and both acceleration histories are shifted by that amount (a restart of the scheme
    at the discontinuity; without it a zero-order-hold input costs the scheme its second order).
    ``mass_inverse`` is the inverse of the constant elastic block M.
    """
    nd = acc_n.shape[0]
    n = nd - 1
    K, Cd, G, M = matrices[0], matrices[1], matrices[2], matrices[3]
    c, b, D = vectors[0], vectors[1], vectors[2:4]
    d0 = constants[0:2]
    inertia0 = constants[2]
    g = constants[3:5]
    hhbeta, hgamma, scale, h, beta, gamma, am, af = (constants[5], constants[6], constants[7],
                                                     constants[8], constants[9], constants[10],
                                                     constants[11], constants[12])
    viscous, coulomb, coulomb_velocity = constants[13], constants[14], constants[15]
    acc_n = acc_n.copy()
    a_n = a_n.copy()
    if torque_jump != 0.0:
        # Schur complement of the mass matrix [[M, m], [m^T, J(u)]] for the unit hub torque.
        u = x[:n]
        coupling = np.empty(n)
        for i in range(n):
            gu = 0.0
            for j in range(n):
                gu += G[i, j] * u[j]
            coupling[i] = b[i] - gu
        minv_m = mass_inverse @ coupling
        inertia = inertia0
        for i in range(n):
            mu = 0.0
            for j in range(n):
                mu += M[i, j] * u[j]
            inertia += 2.0 * c[i] * u[i] + mu * u[i]
        ddq = torque_jump / (inertia - coupling @ minv_m)
        for i in range(n):
            acc_n[i] -= minv_m[i] * ddq
            a_n[i] -= minv_m[i] * ddq
        acc_n[n] += ddq
        a_n[n] += ddq
    pos_base = np.empty(nd)
    vel_base = np.empty(nd)
    a_base = np.empty(nd)
    for i in range(nd):
        pos_base[i] = x[i] + h * x[nd + i] + h * h * (0.5 - beta) * a_n[i]
        vel_base[i] = x[nd + i] + h * (1.0 - gamma) * a_n[i]
        a_base[i] = (af * acc_n[i] - am * a_n[i]) / (1.0 - am)
    pos = np.empty(nd)
    vel = np.empty(nd)
    a_next = np.empty(nd)
    acc = acc_n.copy()
    for _ in range(iterations):
        for i in range(nd):
            a_next[i] = a_base[i] + scale * acc[i]
            pos[i] = pos_base[i] + hhbeta * a_next[i]
            vel[i] = vel_base[i] + hgamma * a_next[i]
        r = residual(n, pos, vel, acc, torque, K, Cd, G, M, D, c, b, d0, inertia0, g, viscous,
                     coulomb, coulomb_velocity)
        new_acc = np.empty(nd)
        step = np.empty(nd)
        for i in range(nd):
            s = 0.0
            for j in range(nd):
                s += iteration_inverse[i, j] * r[j]
            step[i] = s
        if viscous != 0.0 or coulomb != 0.0:
            # The hub friction's slope d(friction)/dq' changes by F_c / v_s within a few v_s:
            # far too much for the fixed iteration matrix. Its exact current value enters as a
            # rank-one update of that matrix (Sherman-Morrison, on the symmetric inverse), so
            # the friction term converges as in a full Newton iteration.
            th = math.tanh(vel[n] / coulomb_velocity)
            k = hgamma * scale * (viscous + coulomb / coulomb_velocity * (1.0 - th * th))
            factor = k * step[n] / (1.0 + k * iteration_inverse[n, n])
            for i in range(nd):
                step[i] -= factor * iteration_inverse[i, n]
        for i in range(nd):
            new_acc[i] = acc[i] - step[i]
        acc = new_acc
    state = np.empty(2 * nd)
    for i in range(nd):
        a_next[i] = a_base[i] + scale * acc[i]
        state[i] = pos_base[i] + hhbeta * a_next[i]
        state[nd + i] = vel_base[i] + hgamma * a_next[i]
    return state, acc, a_next


# nogil: an output-error fit simulates its recordings in threads, one per recording
# (flexlink_sim.identify); the loop touches no Python object.
@numba.njit(cache=True, fastmath=False, nogil=True)
def run_held_torques(x, acc_n, a_n, previous_torque, torques, substeps, iterations,
                     iteration_inverse, mass_inverse, matrices, vectors, constants, strain_row):
    """Step through a sequence of torques, each held for ``substeps`` steps; returns the hub
    angle and the gauge strain at the start of every period, shape (len(torques),) each, and
    the final state. The same steps as calling ``generalized_alpha_step`` from Python, without
    its per-call overhead (output-error fits simulate whole recordings many times)."""
    nd = acc_n.shape[0]
    n = nd - 1
    count = torques.shape[0]
    q = np.empty(count)
    strain = np.empty(count)
    prev = previous_torque
    for k in range(count):
        q[k] = x[n]
        s = 0.0
        for i in range(n):
            s += strain_row[i] * x[i]
        strain[k] = s
        x, acc_n, a_n, largest = hold_torque(x, acc_n, a_n, prev, torques[k], substeps,
                                             iterations, iteration_inverse, mass_inverse,
                                             matrices, vectors, constants, n)
        prev = torques[k]
        if not np.isfinite(largest):
            break
    return q, strain, x


@numba.njit(cache=True, fastmath=False)
def hold_torque(x, acc_n, a_n, previous_torque, torque, substeps, iterations, iteration_inverse,
                mass_inverse, matrices, vectors, constants, n_elastic):
    """Hold ``torque`` for ``substeps`` steps from ``x``: the same steps as ``substeps`` calls of
    ``generalized_alpha_step`` from Python (one control period of the simulated rig in one
    call). Returns (state, acc, a_next, largest |elastic displacement| of the final state, inf
    when the state is not finite); it stops early at a non-finite state."""
    prev = previous_torque
    for _ in range(substeps):
        x, acc_n, a_n = generalized_alpha_step(x, acc_n, a_n, torque, torque - prev, iterations,
                                               iteration_inverse, mass_inverse, matrices,
                                               vectors, constants)
        prev = torque
        if not np.isfinite(x.sum()):
            return x, acc_n, a_n, np.inf
    largest = 0.0
    for i in range(n_elastic):
        if abs(x[i]) > largest:
            largest = abs(x[i])
    return x, acc_n, a_n, largest
