"""A slow, obvious scalar reference of the uuvpid plant, written to be read (tests only).

It is written independently from the compiled kernels in ``uuvpid`` and imports none of them; it
only reads plain attributes of a ``Vehicle`` (mass, gravity, density, volume, inertia, cog, cob,
M_a, D_lin, D_quad, thrusters). Everything is one vehicle, one state: Python lists and loops, with
numpy only for a 6x6 linear solve and a pseudo-inverse.

Conventions (docs/conventions.md §1-§2, docs/vehicle_model.md §8): earth NED, body FRD, SNAME order,
eta = [x, y, z, phi, theta, psi] (zyx Euler), nu = [u, v, w, p, q, r].

    eta_dot = J(eta) nu,   J = blockdiag(R, T)
    M_RB nu_dot + C_RB(nu) nu + M_A nu_r_dot + C_A(nu_r) nu_r + D(nu_r) nu_r + g(eta) = tau
    nu_r = nu - [R^T v_c; 0],   nu_r_dot = nu_dot - nu_c_dot,  nu_c_dot = [-S(w) R^T v_c; 0]
    =>  (M_RB + M_A) nu_dot = tau - C_RB(nu) nu - C_A(nu_r) nu_r - D(nu_r) nu_r - g(eta) + M_A nu_c_dot

Thrusters: f_cmd = B^+ tau_cmd + noise, clipped per thruster to [-f_max,rev, f_max], rotor
set-point w_cmd = sign(f) sqrt(|f| / k), rotor speed w(t) = w_cmd + (w0 - w_cmd) exp(-t / T_c)
(exact lag), thrust k |w| w, wrench B f; k is the forward rotor constant for f, w >= 0 and the
reverse one (``rotor_constant_reverse``) below zero (asymmetric thrusters, docs/vehicle_model.md
§9). One control period is split into ``substeps`` RK4 steps; the thrust at each RK4 stage is
that of the analytic rotor speed at the stage time; the current is held.
"""

from __future__ import annotations

import math

import numpy as np

# ------------------------------------------------------------------------------ small linear algebra


def zeros(n, m=None):
    """A list of n zeros, or an n x m list of lists of zeros."""
    if m is None:
        return [0.0] * n
    return [[0.0] * m for _ in range(n)]


def matvec(A, x):
    """A x for a list-of-lists matrix A and a list x."""
    return [sum(A[i][j] * x[j] for j in range(len(x))) for i in range(len(A))]


def matmul(A, B):
    """A B for list-of-lists matrices."""
    n, k, m = len(A), len(B), len(B[0])
    return [[sum(A[i][l] * B[l][j] for l in range(k)) for j in range(m)] for i in range(n)]


def transpose(A):
    return [[A[i][j] for i in range(len(A))] for j in range(len(A[0]))]


def cross(a, b):
    """a x b for 3-lists."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def skew(a):
    """S(a) with S(a) b = a x b."""
    return [[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]


def as_list(x):
    """A numpy array (or nested sequence) as nested Python float lists."""
    return np.asarray(x, dtype=float).tolist()


# ------------------------------------------------------------------------------ kinematics


def wrap(a):
    """Wrap one angle to (-pi, pi] by adding or removing whole turns."""
    a = float(a)
    while a > math.pi:
        a -= 2.0 * math.pi
    while a <= -math.pi:
        a += 2.0 * math.pi
    return a


def Rx(a):
    c, s = math.cos(a), math.sin(a)
    return [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]


def Ry(a):
    c, s = math.cos(a), math.sin(a)
    return [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]


def Rz(a):
    c, s = math.cos(a), math.sin(a)
    return [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]


def rotation(phi, theta, psi):
    """R = Rz(psi) Ry(theta) Rx(phi): body FRD -> NED (Fossen 2011, eq. 2.18)."""
    return matmul(Rz(psi), matmul(Ry(theta), Rx(phi)))


def euler_rate(phi, theta):
    """T(phi, theta) with [phi_dot, theta_dot, psi_dot] = T [p, q, r] (Fossen eq. 2.28)."""
    sf, cf = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return [[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]]


def euler_rate_inv(phi, theta):
    """T^-1(phi, theta) with [p, q, r] = T^-1 [phi_dot, theta_dot, psi_dot]."""
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    return [[1.0, 0.0, -st], [0.0, cf, ct * sf], [0.0, -sf, ct * cf]]


def jacobian(eta):
    """J(eta) = blockdiag(R, T), 6x6 list."""
    R = rotation(eta[3], eta[4], eta[5])
    T = euler_rate(eta[3], eta[4])
    J = zeros(6, 6)
    for i in range(3):
        for j in range(3):
            J[i][j] = R[i][j]
            J[3 + i][3 + j] = T[i][j]
    return J


def jacobian_inv(eta):
    """J^-1(eta) = blockdiag(R^T, T^-1), 6x6 list."""
    R = rotation(eta[3], eta[4], eta[5])
    Ti = euler_rate_inv(eta[3], eta[4])
    Ji = zeros(6, 6)
    for i in range(3):
        for j in range(3):
            Ji[i][j] = R[j][i]
            Ji[3 + i][3 + j] = Ti[i][j]
    return Ji


# ------------------------------------------------------------------------------ kinetics


def rigid_body_mass(vehicle):
    """M_RB about the body origin (Fossen eq. 3.44): [[m I, -m S(r_g)], [m S(r_g), I_g - m S(r_g)^2]]."""
    m = float(vehicle.mass)
    Ig = as_list(vehicle.inertia)
    S = skew(as_list(vehicle.cog))
    S2 = matmul(S, S)
    M = zeros(6, 6)
    for i in range(3):
        M[i][i] = m
        for j in range(3):
            M[i][3 + j] = -m * S[i][j]
            M[3 + i][j] = m * S[i][j]
            M[3 + i][3 + j] = Ig[i][j] - m * S2[i][j]
    return M


def total_mass(vehicle):
    """M = M_RB + M_A."""
    Mrb, Ma = rigid_body_mass(vehicle), as_list(vehicle.M_a)
    return [[Mrb[i][j] + Ma[i][j] for j in range(6)] for i in range(6)]


def coriolis(A, nu):
    """Fossen's C(nu) for a symmetric A: [[0, -S(a1)], [-S(a1), -S(a2)]] with [a1; a2] = A nu."""
    a = matvec(A, list(nu))
    S1, S2 = skew(a[:3]), skew(a[3:])
    C = zeros(6, 6)
    for i in range(3):
        for j in range(3):
            C[i][3 + j] = -S1[i][j]
            C[3 + i][j] = -S1[i][j]
            C[3 + i][3 + j] = -S2[i][j]
    return C


def damping(vehicle, nu_r):
    """D(nu_r) = D_l + diag(D_q |nu_r|)."""
    D = as_list(vehicle.D_lin)
    Dq = as_list(vehicle.D_quad)
    for i in range(6):
        D[i][i] += Dq[i] * abs(nu_r[i])
    return D


def restoring(vehicle, eta):
    """g(eta) of Fossen 2011 eq. 4.6, with W = m g, B = rho g V, r_g = cog, r_b = cob (body)."""
    W = vehicle.mass * vehicle.gravity
    B = vehicle.density * vehicle.gravity * vehicle.volume
    xg, yg, zg = as_list(vehicle.cog)
    xb, yb, zb = as_list(vehicle.cob)
    phi, theta = eta[3], eta[4]
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    return [
        (W - B) * st,
        -(W - B) * ct * sf,
        -(W - B) * ct * cf,
        -(yg * W - yb * B) * ct * cf + (zg * W - zb * B) * ct * sf,
        (zg * W - zb * B) * st + (xg * W - xb * B) * ct * cf,
        -(xg * W - xb * B) * ct * sf - (yg * W - yb * B) * st,
    ]


def potential_energy(vehicle, eta):
    """U(eta) with dU/dt = nu^T g(eta): U = (B - W) z + e3^T R (B r_b - W r_g) (NED, z down)."""
    W = vehicle.mass * vehicle.gravity
    B = vehicle.density * vehicle.gravity * vehicle.volume
    R = rotation(eta[3], eta[4], eta[5])
    rg, rb = as_list(vehicle.cog), as_list(vehicle.cob)
    lever = [B * rb[i] - W * rg[i] for i in range(3)]
    return (B - W) * eta[2] + sum(R[2][i] * lever[i] for i in range(3))


def current_in_body(eta, v_c):
    """nu_c = [R^T v_c; 0] for a NED current v_c (3,)."""
    R = rotation(eta[3], eta[4], eta[5])
    vb = [sum(R[j][i] * v_c[j] for j in range(3)) for i in range(3)]
    return vb + [0.0, 0.0, 0.0]


def nu_dot(vehicle, eta, nu, tau, v_c=(0.0, 0.0, 0.0)):
    """Body acceleration of the plant (docs/vehicle_model.md §8); added mass enters through
    M = M_RB + M_A."""
    eta, nu, tau, v_c = list(eta), list(nu), list(tau), list(v_c)
    Mrb, Ma = rigid_body_mass(vehicle), as_list(vehicle.M_a)
    nu_c = current_in_body(eta, v_c)
    nu_r = [nu[i] - nu_c[i] for i in range(6)]
    w = nu[3:]
    vcb = nu_c[:3]
    nu_c_dot = [-x for x in cross(w, vcb)] + [0.0, 0.0, 0.0]  # -S(w) R^T v_c
    c_rb = matvec(coriolis(Mrb, nu), nu)
    c_a = matvec(coriolis(Ma, nu_r), nu_r)
    d = matvec(damping(vehicle, nu_r), nu_r)
    g = restoring(vehicle, eta)
    ma_ncd = matvec(Ma, nu_c_dot)
    rhs = [tau[i] - c_rb[i] - c_a[i] - d[i] - g[i] + ma_ncd[i] for i in range(6)]
    return np.linalg.solve(np.array(total_mass(vehicle)), np.array(rhs)).tolist()


def eta_dot(eta, nu):
    """eta_dot = J(eta) nu."""
    return matvec(jacobian(list(eta)), list(nu))


def kinetic_energy(vehicle, nu):
    """1/2 nu^T M nu with M = M_RB + M_A."""
    Mn = matvec(total_mass(vehicle), list(nu))
    return 0.5 * sum(nu[i] * Mn[i] for i in range(6))


# ------------------------------------------------------------------------------ thrusters


def allocation_matrix(vehicle):
    """B_thr (6 x n): column i = [a_i; r_i x a_i] from the thruster positions and axes (body FRD)."""
    cols = []
    for t in vehicle.thrusters:
        a, r = as_list(t.axis), as_list(t.position)
        cols.append(a + cross(r, a))
    return [[cols[i][j] for i in range(len(cols))] for j in range(6)]


def allocation_pinv(vehicle):
    """B_thr^+ (n x 6), Moore-Penrose pseudo-inverse."""
    return np.linalg.pinv(np.array(allocation_matrix(vehicle))).tolist()


def reverse_limits(thruster):
    """(reverse force limit > 0, reverse rotor constant) of a thruster; the forward values if unset."""
    f_rev = getattr(thruster, "max_thrust_reverse", None)
    k_rev = getattr(thruster, "rotor_constant_reverse", None)
    return (
        thruster.max_thrust if f_rev is None else f_rev,
        thruster.rotor_constant if k_rev is None else k_rev,
    )


def force_commands(vehicle, tau_cmd, f_noise=None):
    """Saturated force commands: f_i = B^+_i tau + noise_i, clipped to [-f_max,rev,i, f_max,i]."""
    Bp = allocation_pinv(vehicle)
    out = []
    for i, t in enumerate(vehicle.thrusters):
        f = sum(Bp[i][j] * tau_cmd[j] for j in range(6))
        if f_noise is not None:
            f += f_noise[i]
        f_rev, _ = reverse_limits(t)
        if f > t.max_thrust:
            f = t.max_thrust
        if f < -f_rev:
            f = -f_rev
        out.append(f)
    return out


def rotor_setpoints(vehicle, tau_cmd, f_noise=None):
    """Rotor speed set-points of the saturated force commands: w = sqrt(f / k_fwd) for f >= 0,
    -sqrt(-f / k_rev) for f < 0."""
    out = []
    for t, f in zip(vehicle.thrusters, force_commands(vehicle, tau_cmd, f_noise)):
        if f >= 0:
            out.append(math.sqrt(abs(f) / t.rotor_constant))
        else:
            out.append(-math.sqrt(abs(f) / reverse_limits(t)[1]))
    return out


def rotor_speed_at(vehicle, omega0, omega_cmd, t):
    """Exact first-order lag: w(t) = w_cmd + (w0 - w_cmd) exp(-t / T_c), per thruster."""
    return [
        omega_cmd[i] + (omega0[i] - omega_cmd[i]) * math.exp(-t / th.time_constant)
        for i, th in enumerate(vehicle.thrusters)
    ]


def thrusts(vehicle, omega):
    """f_i = k_i |w_i| w_i, k_i forward for w_i >= 0, reverse for w_i < 0."""
    out = []
    for th, w in zip(vehicle.thrusters, omega):
        k = th.rotor_constant if w >= 0 else reverse_limits(th)[1]
        out.append(k * abs(w) * w)
    return out


def thruster_wrench(vehicle, omega):
    """Body wrench B_thr f with f_i = k_i |w_i| w_i."""
    return matvec(allocation_matrix(vehicle), thrusts(vehicle, omega))


# ------------------------------------------------------------------------------ integration


def rk4_step(vehicle, eta, nu, tau0, tau_half, tau1, h, v_c=(0.0, 0.0, 0.0)):
    """Classical RK4 of (eta, nu) over h; wrenches tau0, tau_half, tau1 at t, t + h/2, t + h."""

    def f(e, n, tau):
        return eta_dot(e, n), nu_dot(vehicle, e, n, tau, v_c)

    def add(x, k, c):
        return [x[i] + c * k[i] for i in range(6)]

    k1e, k1n = f(eta, nu, tau0)
    k2e, k2n = f(add(eta, k1e, h / 2), add(nu, k1n, h / 2), tau_half)
    k3e, k3n = f(add(eta, k2e, h / 2), add(nu, k2n, h / 2), tau_half)
    k4e, k4n = f(add(eta, k3e, h), add(nu, k3n, h), tau1)
    eta_new = [eta[i] + h / 6 * (k1e[i] + 2 * k2e[i] + 2 * k3e[i] + k4e[i]) for i in range(6)]
    nu_new = [nu[i] + h / 6 * (k1n[i] + 2 * k2n[i] + 2 * k3n[i] + k4n[i]) for i in range(6)]
    return eta_new, nu_new


def open_loop(vehicle, eta0, nu0, tau, n_steps, h):
    """RK4 with a constant body wrench and no current; returns lists of n_steps + 1 states."""
    eta, nu = list(eta0), list(nu0)
    etas, nus = [eta], [nu]
    for _ in range(n_steps):
        eta, nu = rk4_step(vehicle, eta, nu, tau, tau, tau, h)
        etas.append(eta)
        nus.append(nu)
    return etas, nus


def control_period(vehicle, eta, nu, omega, tau_cmd, f_noise, v_c, dt=0.05, substeps=2):
    """One control period with thrusters: returns the new (eta, nu, omega).

    The set-points are computed once from tau_cmd (+ force noise), the thrust at each RK4 stage time
    s h, s h + h/2, (s + 1) h (measured from the start of the period) comes from the analytic rotor
    speed, and the NED current v_c is held over the period.
    """
    eta, nu, omega = list(eta), list(nu), list(omega)
    w_cmd = rotor_setpoints(vehicle, list(tau_cmd), list(f_noise))
    h = dt / substeps

    def tau_at(t):
        return thruster_wrench(vehicle, rotor_speed_at(vehicle, omega, w_cmd, t))

    for s in range(substeps):
        t = s * h
        eta, nu = rk4_step(vehicle, eta, nu, tau_at(t), tau_at(t + h / 2), tau_at(t + h), h, v_c)
    return eta, nu, rotor_speed_at(vehicle, omega, w_cmd, dt)
