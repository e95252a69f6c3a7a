"""Compiled inner loop of the fixed-step integrator (numba).

At 12 elastic DOFs a step is a few hundred multiply-adds; in numpy the cost is the ~1 us overhead
of each of the ~60 small array operations per step, which caps the simulator near 15x real time
at 1 ms. Compiled, the same arithmetic runs in ~2-3 us. The kernel mirrors, operation for
operation, ``FlexibleLinkModel.mass_matrix`` and ``generalized_forces`` (a test checks that the
compiled residual equals the numpy one to rounding).
"""
from __future__ import annotations

import math

import numpy as np

from flexlink_common.kernels import kernel

__all__ = ["residual", "generalized_alpha_step", "pack", "run_held_torques", "hold_torque",
           "hold_torque_into", "hold_torque_read"]


@kernel(cache=True, fastmath=False)
def residual(n, pos, vel, acc, torque, K, Cd, G, M, D, c, b, d0, inertia0, g, viscous=0.0,
             coulomb=0.0, coulomb_velocity=1.0):
    """M(u) acc - h(pos, vel, torque), shape (n + 1,); hub friction viscous * q' +
    coulomb * tanh(q' / coulomb_velocity) as ``FlexibleLinkModel.hub_friction``."""
    out = np.empty(n + 1)
    residual_into(out, n, pos, vel, acc, torque, K, Cd, G, M, D, c, b, d0, inertia0, g, viscous,
                  coulomb, coulomb_velocity)
    return out


@kernel(cache=True, fastmath=False)
def residual_into(out, n, pos, vel, acc, torque, K, Cd, G, M, D, c, b, d0, inertia0, g, viscous,
                  coulomb, coulomb_velocity):
    """`residual` written into ``out`` (shape (n + 1,)): the integrator's steps allocate nothing
    per Newton iteration."""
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


@kernel(cache=True, fastmath=False)
def generalized_alpha_step(x, acc_n, a_n, torque, torque_jump, iterations, iteration_inverse,
                           mass_inverse, matrices, vectors, constants):
    """One generalised-alpha step with modified Newton; returns (state, acc, a_next), new arrays.

    ``x`` = [pos, vel] at the start, ``acc_n`` the true and ``a_n`` the acceleration-like
    variable there (see ``FixedStepIntegrator``). ``torque_jump`` is the change of the held
    torque at the start of this step: the accelerations jump with it, by M(u)^-1 e_q times the
    jump, and both acceleration histories are shifted by that amount (a restart of the scheme
    at the discontinuity; without it a zero-order-hold input costs the scheme its second order).
    ``mass_inverse`` is the inverse of the constant elastic block M.
    """
    nd = acc_n.shape[0]
    state = np.empty(2 * nd)
    acc = np.empty(nd)
    a_next = np.empty(nd)
    alpha_step_into(x, acc_n, a_n, torque, torque_jump, iterations, iteration_inverse,
                    mass_inverse, matrices, vectors, constants, state, acc, a_next,
                    np.empty((STEP_WORK_ROWS, nd)))
    return state, acc, a_next


#: Rows of `alpha_step_into`'s scratch array ``work`` (each of length n_dof).
STEP_WORK_ROWS = 9


@kernel(cache=True, fastmath=False)
def alpha_step_into(x, acc_n, a_n, torque, torque_jump, iterations, iteration_inverse,
                    mass_inverse, matrices, vectors, constants, state, acc, a_next,
                    work):
    """`generalized_alpha_step` into the arrays ``state`` (2 n_dof), ``acc`` and ``a_next``
    (n_dof), with ``work`` (STEP_WORK_ROWS, n_dof) as scratch: a period's substeps and Newton
    iterations allocate nothing (each allocation costs about as much as a row of arithmetic).
    The outputs may be the inputs' arrays (``state`` is ``x``, ...): every input is read before
    its output is written."""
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
    # The inputs' histories, copied: the torque jump shifts them.
    acc_h, a_h = work[0], work[1]
    acc_h[:] = acc_n
    a_h[:] = a_n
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
            acc_h[i] -= minv_m[i] * ddq
            a_h[i] -= minv_m[i] * ddq
        acc_h[n] += ddq
        a_h[n] += ddq
    pos_base, vel_base, a_base = work[2], work[3], work[4]
    for i in range(nd):
        pos_base[i] = x[i] + h * x[nd + i] + h * h * (0.5 - beta) * a_h[i]
        vel_base[i] = x[nd + i] + h * (1.0 - gamma) * a_h[i]
        a_base[i] = (af * acc_h[i] - am * a_h[i]) / (1.0 - am)
    pos, vel, r, step = work[5], work[6], work[7], work[8]
    acc[:] = acc_h
    for _ in range(iterations):
        for i in range(nd):
            a_next[i] = a_base[i] + scale * acc[i]
            pos[i] = pos_base[i] + hhbeta * a_next[i]
            vel[i] = vel_base[i] + hgamma * a_next[i]
        residual_into(r, n, pos, vel, acc, torque, K, Cd, G, M, D, c, b, d0, inertia0, g,
                      viscous, coulomb, coulomb_velocity)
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
            acc[i] = acc[i] - step[i]
    for i in range(nd):
        a_next[i] = a_base[i] + scale * acc[i]
        state[i] = pos_base[i] + hhbeta * a_next[i]
        state[nd + i] = vel_base[i] + hgamma * a_next[i]


# nogil: an output-error fit simulates its recordings in threads, one per recording
# (flexlink_sim.identify); the loop touches no Python object.
@kernel(cache=True, fastmath=False, nogil=True)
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


@kernel(cache=True, fastmath=False)
def hold_torque(x, acc_n, a_n, previous_torque, torque, substeps, iterations, iteration_inverse,
                mass_inverse, matrices, vectors, constants, n_elastic):
    """Hold ``torque`` for ``substeps`` steps from ``x``: the same steps as ``substeps`` calls of
    ``generalized_alpha_step`` from Python (one control period of the simulated rig in one
    call). Returns (state, acc, a_next, largest |elastic displacement| of the final state, inf
    when the state is not finite), new arrays; it stops early at a non-finite state."""
    nd = acc_n.shape[0]
    state = np.empty(2 * nd)
    acc = np.empty(nd)
    a_next = np.empty(nd)
    largest = hold_torque_into(x, acc_n, a_n, previous_torque, torque, substeps, iterations,
                               iteration_inverse, mass_inverse, matrices, vectors, constants,
                               n_elastic, state, acc, a_next, np.empty((STEP_WORK_ROWS, nd)))
    return state, acc, a_next, largest


@kernel(cache=True, fastmath=False)
def hold_torque_into(x, acc_n, a_n, previous_torque, torque, substeps, iterations,
                     iteration_inverse, mass_inverse, matrices, vectors, constants, n_elastic,
                     state, acc, a_next, work):
    """`hold_torque` into the caller's arrays ``state`` (2 n_dof), ``acc``, ``a_next`` (n_dof)
    with ``work`` (STEP_WORK_ROWS, n_dof) as scratch; returns only the largest displacement
    (inf: not finite). Why: every array a compiled function returns is boxed with its dtype
    looked up through a Python call, so returning three cost ~1 us per period, about a tenth of
    the period's arithmetic. ``state`` must not be ``x`` (the caller keeps each period's state);
    ``acc``/``a_next`` may be ``acc_n``/``a_n`` (`alpha_step_into` reads before it writes)."""
    prev = previous_torque
    if substeps == 0:
        state[:] = x
        acc[:] = acc_n
        a_next[:] = a_n
    # The first substep from the inputs into the outputs, the later ones in place.
    for _ in range(substeps):
        alpha_step_into(x, acc_n, a_n, torque, torque - prev, iterations, iteration_inverse,
                        mass_inverse, matrices, vectors, constants, state, acc, a_next, work)
        x, acc_n, a_n = state, acc, a_next
        prev = torque
        if not np.isfinite(x.sum()):
            return np.inf
    largest = 0.0
    for i in range(n_elastic):
        if abs(state[i]) > largest:
            largest = abs(state[i])
    return largest


@kernel(cache=True, fastmath=False)
def hold_torque_read(x, acc_n, a_n, previous_torque, torque, substeps, iterations,
                     iteration_inverse, mass_inverse, matrices, vectors, constants, n_elastic,
                     state, acc, a_next, work, strain_row):
    """`hold_torque_into`, then the new state's hub angle ``state[n_elastic]`` and gauge strain
    ``strain_row . u`` (0 for an empty ``strain_row``) in the same call; returns (largest
    displacement, angle, strain). Why:
    the simulated rig samples both every period, and a separate dot from Python costs ~1 us,
    more than the compiled arithmetic. ``np.dot`` of two contiguous 1-D arrays is the BLAS dot
    that ``ndarray.dot`` calls, so the strain is the one the rig computed before, bit for bit."""
    largest = hold_torque_into(x, acc_n, a_n, previous_torque, torque, substeps, iterations,
                               iteration_inverse, mass_inverse, matrices, vectors, constants,
                               n_elastic, state, acc, a_next, work)
    if not np.isfinite(largest):
        return largest, np.nan, np.nan
    strain = np.dot(strain_row, state[:n_elastic]) if strain_row.shape[0] else 0.0
    return largest, state[n_elastic], strain
