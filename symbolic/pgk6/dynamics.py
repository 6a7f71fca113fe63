"""6-PGK dynamics in Newton-Euler / virtual-work form, the generated model of eqs. (3)-(4), as casadi Functions.

The physics is that of the Lagrange derivation of :mod:`symbolic.pgk6.lagrange` (the paper's eq. (3)
plus slender rods and friction); only the route to the equations differs. Instead of differentiating
the energies twice, each body's inertial and gravity forces are written down directly and collected
by virtual work:

- **Twist.** The platform moves with the base-frame twist ``nu = (r_dot, omega)``, ``omega = E eta_dot``
  (``eta = (psi, phi, theta)``, :func:`symbolic.conventions.angular_velocity_map`), and its rate
  ``nu_dot = (r_ddot, alpha)`` with ``alpha = E eta_ddot + E_dot eta_dot``.
- **Legs** (eq. (1)). With ``a_i = R p_i``, ``d_i = r + a_i - B_i`` and ``sigma_i = sqrt(b_i^2 - c_i)``,
  the slider is at ``q_i = b_i - sigma_i`` and the rod vector is ``rho_i = d_i - q_i u_i`` (slider to
  cardan centre), so ``rho_i . u_i = sigma_i``. Differentiating ``|rho_i|^2 = L_i^2`` once and twice::

      q_dot_i  = rho_i . v_Pi / sigma_i,                          v_Pi = r_dot + omega x a_i
      q_ddot_i = (rho_i . a_Pi + |v_Pi - q_dot_i u_i|^2) / sigma_i,  a_Pi = r_ddot + alpha x a_i + omega x (omega x a_i)

  i.e. ``q_dot = D^-1 W^T nu`` with ``D = diag(sigma)`` and ``W`` the 6x6 matrix whose column ``i`` is
  the rod line ``(rho_i, a_i x rho_i)``: the Cartesian form of eq. (2).
- **Platform + payload** (mass ``M = m0 + mp``, COM ``G = r + R c``, ``J_kl`` about ``G`` in the mobile
  frame, turned into the base frame as ``R J R^T``): Newton-Euler about the COM,
  ``F = M (a_G + g e_z)`` and ``N_G = R (J alpha_b + omega_b x J omega_b)`` with
  ``omega_b = R^T omega``, ``alpha_b = R^T alpha``; moved to the reference point ``r``:
  ``N_r = N_G + R c x F``.
- **Sliders**: the force along the rail ``m_i (q_ddot_i + g u_iz)``.
- **Uniform slender rods** of mass ``m_ri`` (the Lagrange model's ``T = m_ri/6 (|v_S|^2 + v_S.v_P + |v_P|^2)``,
  ``V = m_ri g (S_z + P_z)/2``). The rod's points move as ``x(s) = (1-s) S + s P``, so its virtual work
  ``int m_r (x_ddot + g e_z) . delta x ds`` is exactly that of two forces,
  ``F_S = m_r (a_S/3 + a_P/6 + g e_z/2)`` at the slider (``a_S = q_ddot u``) and
  ``F_P = m_r (a_S/6 + a_P/3 + g e_z/2)`` at the cardan centre.
- **Projection** (eq. (4), virtual work ``Q_m . delta q = w . delta X``): the wrench at ``r``
  ``w = (F + sum F_P, N_r + sum a_i x F_P)`` reaches the actuators through ``Q_m = D W^-1 w`` (this
  is ``J^T`` of eq. (2) in base-frame twist coordinates, so ``E`` is never inverted here); the
  forces already along the rails add directly: ``d_i = m_i (q_ddot_i + g u_iz) + u_i . F_Si``.
- **Friction** per actuator: ``F_f = viscous q_dot + coulomb tanh(q_dot / v_s)``.

Forward dynamics uses the same terms: ``w + W D^-1 d = M_X nu_dot + h_X``, with the bias
``h_X`` from the Newton-Euler terms at ``nu_dot = 0`` and the 6x6 twist-space mass matrix ``M_X`` in
closed form (platform, plus ``(m_i + m_ri/3) k_i k_i^T``, ``m_ri/6 (k_i g_i^T + g_i k_i^T)`` and a
point mass ``m_ri/3`` at ``P_i``, with ``k_i = W_i / sigma_i``, ``g_i = (u_i, a_i x u_i)``). It is
solved by LDL^T; then ``eta_ddot = E^-1 (alpha - E_dot eta_dot)`` in closed form. The pose-coordinate
quantities of the Lagrange model follow with ``B = blockdiag(I, E)``: ``Q = B^T (w + W D^-1 d)``
and ``mass_matrix = B^T M_X B``.

**Coulomb friction is a build-time parameter check.** When the parameter set has no Coulomb friction
(``friction.coulomb`` all zero, the paper's model) the Functions are built without the Coulomb term:
no ``tanh`` at all in the generated C. The ``coulomb`` input stays, so every caller keeps the same
signature, but it is then unused and must be zero: :class:`symbolic.pgk6.Robot` rejects a non-zero
value and the FMUs pin ``coulomb_i`` to ``[0, 0]`` (:func:`coulomb_is_modelled` tells them). A
parameter set with Coulomb friction gets the term, tunable per call and in the FMUs. A run-time
branch (a CasADi Switch around the six ``tanh``) was rejected: CasADi differentiates the branch
taken, so at ``coulomb = 0`` the directional derivative with respect to ``coulomb_i`` (which the
FMUs offer) would be 0 instead of ``tanh(q_dot_i / v_s)``.

A tunable ``payload_mass`` changes the translational mass ``M`` only (a point mass at the COM), as
in the Lagrange model.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from symbolic.conventions import N_LEGS, angular_velocity_map, rotation_matrix, skew
from symbolic.pgk6.interface import dynamics_table
from symbolic.pgk6.parameters import RobotParameters

__all__ = ["dynamics_functions", "coulomb_is_modelled"]

_E_Z = ca.DM([0.0, 0.0, 1.0])


class _Geometry:
    """Position-level terms of one pose: ``R``, ``a_i = R p_i``, ``rho_i``, ``sigma_i``, ``q_i`` (eq. 1), ``W``."""

    def __init__(self, pose, params: RobotParameters):
        self.params = params
        self.R = rotation_matrix(pose[3], pose[4], pose[5])
        self.E = angular_velocity_map(pose[3], pose[4], pose[5])
        self.angles = pose[3:6]
        self.r = r = pose[0:3]
        self.u = [ca.DM(params.rail_directions[i]) for i in range(N_LEGS)]
        self.a, self.rho, self.sigma, self.inv_sigma, self.q, self.m = [], [], [], [], [], []
        for i in range(N_LEGS):
            a = ca.mtimes(self.R, ca.DM(params.platform_points[i]))
            d = r + a - ca.DM(params.base_points[i])
            b = ca.dot(self.u[i], d)
            c = ca.dot(d, d) - float(params.rod_lengths[i]) ** 2
            disc = b * b - c
            sigma = ca.sqrt(disc)             # NaN outside the workspace: it propagates to every output
            q = b - sigma                     # the root of (1) chosen in symbolic.pgk6.kinematics
            rho = d - q * self.u[i]
            self.a.append(a)
            self.sigma.append(sigma)
            # 1/sigma as sigma/disc: CasADi would rewrite every x * (1/sigma) back into a division
            self.inv_sigma.append(sigma / disc)
            self.q.append(q)
            self.rho.append(rho)
            self.m.append(ca.cross(a, rho))
        # columns (rho_i; a_i x rho_i) of W: the lines of the rods
        self.W_cols = [ca.vertcat(self.rho[i], self.m[i]) for i in range(N_LEGS)]


class _Motion:
    """Velocity-level terms: ``omega``, ``e_i = omega x a_i``, ``q_dot_i`` and ``rho_dot_i`` (eq. 2)."""

    def __init__(self, geo: _Geometry, vel):
        self.r_dot = vel[0:3]
        self.rates = vel[3:6]
        self.omega = ca.mtimes(geo.E, self.rates)
        self.e, self.q_dot, self.rho_dot = [], [], []
        for i in range(N_LEGS):
            e = ca.cross(self.omega, geo.a[i])
            # rho . v_P = rho . r_dot + omega . (a x rho): the row of W^T
            q_dot = (ca.dot(geo.rho[i], self.r_dot) + ca.dot(self.omega, geo.m[i])) * geo.inv_sigma[i]
            self.e.append(e)
            self.q_dot.append(q_dot)
            self.rho_dot.append(self.r_dot + e - q_dot * geo.u[i])

    def v_P(self, i):
        return self.r_dot + self.e[i]

    def alpha_bias(self, geo: _Geometry):
        """``E_dot eta_dot``: the angular acceleration at ``eta_ddot = 0``.

        ``omega = psi_dot e_z + theta_dot e2 + phi_dot e1`` with ``e2 = Rz e_y`` turning at ``psi_dot e_z``
        and ``e1 = Rz Ry e_x`` turning at ``psi_dot e_z + theta_dot e2``.
        """
        psi_d, phi_d, theta_d = self.rates[0], self.rates[1], self.rates[2]
        e1, e2 = geo.E[:, 1], geo.E[:, 2]
        return theta_d * psi_d * ca.cross(_E_Z, e2) + phi_d * ca.cross(psi_d * _E_Z + theta_d * e2, e1)


def _newton_euler(geo: _Geometry, mot: _Motion, r_ddot, alpha, total_mass):
    """The wrench ``w`` at ``r`` (platform + rod ends at ``P_i``) and the rail forces ``d_i`` needed for
    the twist rate ``(r_ddot, alpha)``, gravity included; see the module docstring."""
    p = geo.params
    g = float(p.gravity)
    gz = g * _E_Z
    R = geo.R
    Rc = ca.mtimes(R, ca.DM(p.platform_com))
    J = ca.DM(p.platform_inertia)
    a_G = r_ddot + ca.cross(alpha, Rc) + ca.cross(mot.omega, ca.cross(mot.omega, Rc))
    F = total_mass * (a_G + gz)
    w_b = ca.mtimes(R.T, mot.omega)
    al_b = ca.mtimes(R.T, alpha)
    N = ca.mtimes(R, ca.mtimes(J, al_b) + ca.cross(w_b, ca.mtimes(J, w_b))) + ca.cross(Rc, F)
    d = []
    for i in range(N_LEGS):
        u, a, rho = geo.u[i], geo.a[i], geo.rho[i]
        centripetal = ca.cross(mot.omega, mot.e[i])                       # omega x (omega x a)
        # rho . a_P with rho . (alpha x a) = alpha . (a x rho)
        rho_aP = ca.dot(rho, r_ddot) + ca.dot(alpha, geo.m[i]) + ca.dot(rho, centripetal)
        q_ddot = (rho_aP + ca.dot(mot.rho_dot[i], mot.rho_dot[i])) * geo.inv_sigma[i]
        d_i = float(p.slider_masses[i]) * (q_ddot + g * float(u[2]))
        m_r = float(p.rod_masses[i])
        if m_r > 0.0:
            a_P = r_ddot + ca.cross(alpha, a) + centripetal
            F_P = m_r * (q_ddot * u / 6.0 + a_P / 3.0 + 0.5 * gz)
            F += F_P
            N += ca.cross(a, F_P)
            d_i += m_r * (q_ddot / 3.0 + ca.dot(u, a_P) / 6.0 + 0.5 * g * float(u[2]))   # u . F_S
        d.append(d_i)
    return ca.vertcat(F, N), d


def _W_times(geo: _Geometry, y):
    """``W y`` for a list of six leg scalars."""
    return sum((geo.W_cols[i] * y[i] for i in range(N_LEGS)), ca.SX.zeros(6))


def _twist_mass_matrix(geo: _Geometry, total_mass):
    """The 6x6 mass matrix ``M_X`` of the kinetic energy in the twist ``(r_dot, omega)`` (closed form).

    The leg terms ``sum_i mu_i k_i k_i^T = W diag(mu_i / sigma_i^2) W^T`` are summed entry by entry
    on the lower triangle and mirrored, so each of the 21 distinct entries costs six products.
    """
    p = geo.params
    R = geo.R
    Rc = ca.mtimes(R, ca.DM(p.platform_com))
    S = skew(Rc)
    I_G = ca.mtimes([R, ca.DM(p.platform_inertia), R.T])
    M = ca.blockcat([[total_mass * ca.DM.eye(3), -total_mass * S],
                     [total_mass * S, I_G - total_mass * ca.mtimes(S, S)]])
    h = []
    for i in range(N_LEGS):
        mu = float(p.slider_masses[i]) + float(p.rod_masses[i]) / 3.0
        h.append(geo.W_cols[i] * ((mu * geo.inv_sigma[i]) * geo.inv_sigma[i]))
    legs = ca.SX(6, 6)
    for a in range(6):
        for b in range(a + 1):
            legs[a, b] = sum(h[i][a] * geo.W_cols[i][b] for i in range(N_LEGS))
            legs[b, a] = legs[a, b]
    M += legs
    for i in range(N_LEGS):
        m_r = float(p.rod_masses[i])
        if m_r > 0.0:
            u, a = geo.u[i], geo.a[i]
            k = geo.W_cols[i] * geo.inv_sigma[i]
            kg = ca.mtimes(k, ca.vertcat(u, ca.cross(a, u)).T)
            A = skew(a)
            M += m_r / 6.0 * (kg + kg.T) + m_r / 3.0 * ca.blockcat([[ca.DM.eye(3), -A], [A, -ca.mtimes(A, A)]])
    return M


def _static_pivot_order(params: RobotParameters) -> list[int]:
    """Row order of ``W`` chosen by partial pivoting at the home pose.

    The symbolic LU of :func:`_lu_solve` cannot pivot at run time; this order keeps its pivots large
    in the workspace around the home pose, where the workspace check (``limits.max_condition``)
    keeps ``W`` far from singular.
    """
    pose = ca.SX.sym("pose", 6)
    geo = _Geometry(pose, params)
    W = np.array(ca.Function("W", [pose], [ca.horzcat(*geo.W_cols)])(params.home_pose))
    order = list(range(N_LEGS))
    for k in range(N_LEGS):
        j = k + int(np.argmax(np.abs(W[order[k:], k])))
        order[k], order[j] = order[j], order[k]
        piv = W[order[k], k]
        for i in order[k + 1:]:
            W[i, k:] -= W[i, k] / piv * W[order[k], k:]
    return order


def _lu_solve(cols, b, order):
    """Solve ``A x = b`` (``A`` given by its six columns) by Gaussian elimination in the row ``order``.

    Each pivot costs one division: the multipliers use ``nr_k = -1/U_kk`` (CasADi rewrites
    ``x * (1/U_kk)`` into ``x / U_kk``, but keeps ``x * (-1/U_kk)`` a product).
    """
    n = len(cols)
    U = [[cols[j][order[i]] for j in range(n)] for i in range(n)]
    y = [b[order[i]] for i in range(n)]
    nr = [None] * n
    for k in range(n):
        nr[k] = -1.0 / U[k][k]
        for i in range(k + 1, n):
            g = U[i][k] * nr[k]                       # minus the elimination multiplier
            for j in range(k + 1, n):
                U[i][j] = U[i][j] + g * U[k][j]
            y[i] = y[i] + g * y[k]
    x = [None] * n
    for i in reversed(range(n)):
        s = -y[i]
        for j in range(i + 1, n):
            s += U[i][j] * x[j]
        x[i] = s * nr[i]
    return x


def _ldlt_solve(A, b):
    """Solve ``A x = b`` for a symbolic symmetric positive definite ``A`` by ``L D L^T`` (no square roots).

    One division per pivot, through ``nr_j = -1/D_j`` as in :func:`_lu_solve`.
    """
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    D = [None] * n
    nr = [None] * n
    for j in range(n):
        LD = [L[j][k] * D[k] for k in range(j)]       # L_jk D_k, reused down column j
        s = A[j, j]
        for k in range(j):
            s -= LD[k] * L[j][k]
        D[j] = s
        nr[j] = -1.0 / s
        for i in range(j + 1, n):
            s = -A[i, j]
            for k in range(j):
                s += L[i][k] * LD[k]
            L[i][j] = s * nr[j]
    y = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i][k] * y[k]
        y[i] = s
    x = [None] * n
    for i in reversed(range(n)):
        s = -y[i] * nr[i]
        for k in range(i + 1, n):
            s -= L[k][i] * x[k]
        x[i] = s
    return ca.vertcat(*x)


def _angle_rates(geo: _Geometry, w):
    """``E^-1 w`` in closed form: the ZYX angle rates (psi, phi, theta) of a base-frame angular vector ``w``."""
    psi, theta = geo.angles[0], geo.angles[2]
    cps, sps = ca.cos(psi), ca.sin(psi)
    phi_r = (cps * w[0] + sps * w[1]) / ca.cos(theta)
    return ca.vertcat(w[2] + ca.sin(theta) * phi_r, phi_r, cps * w[1] - sps * w[0])


def coulomb_is_modelled(functions: dict[str, ca.Function]) -> bool:
    """Whether the ``inverse_dynamics`` of a set of dynamics Functions depends on its ``coulomb`` input.

    :func:`dynamics_functions` leaves the Coulomb term out when the parameter set has none; the
    input then stays (same signature) but must be zero. The answer is read from the Function's
    Jacobian sparsity, so it holds for any builder (the Lagrange reference always models it).
    """
    f = functions["inverse_dynamics"]
    return f.jac_sparsity(0, f.index_in("coulomb")).nnz() > 0


def dynamics_functions(params: RobotParameters) -> dict[str, ca.Function]:
    """Named dynamics Functions of one robot, in Newton-Euler / virtual-work form.

    Returns
    -------
    dict
        ``"mass_matrix"``: (pose, payload_mass) -> (M), the pose-coordinate mass matrix ``d^2T/dq_p_dot^2``;
        ``"energy"``: (pose, vel, payload_mass) -> (T, V) [J];
        ``"generalized_forces"``: (pose, vel, acc, payload_mass) -> (Q), eq. (3);
        ``"inverse_dynamics"``: (pose, vel, acc, payload_mass, viscous, coulomb) -> (Qm) [N], eqs. (3)-(4);
        ``"forward_dynamics"``: (pose, vel, Qm, payload_mass, viscous, coulomb) -> (acc).
        Names, inputs and outputs are those of :func:`symbolic.pgk6.lagrange.lagrange_functions`;
        when ``params.coulomb`` is all zero the ``coulomb`` input is not used (see the module docs
        and :func:`coulomb_is_modelled`).
    """
    pose = ca.SX.sym("pose", 6)
    vel = ca.SX.sym("vel", 6)
    acc = ca.SX.sym("acc", 6)
    Qm = ca.SX.sym("Qm", 6)
    mp = ca.SX.sym("payload_mass")
    visc = ca.SX.sym("viscous", 6)
    coul = ca.SX.sym("coulomb", 6)
    M_tot = float(params.platform_mass) + mp
    order = _static_pivot_order(params)

    geo = _Geometry(pose, params)
    mot = _Motion(geo, vel)
    q_dot = ca.vertcat(*mot.q_dot)
    friction = visc * q_dot
    if np.any(params.coulomb != 0.0):   # the parameter check: no Coulomb friction, no tanh
        friction += coul * ca.tanh(q_dot / float(params.smoothing_velocity))

    # inverse dynamics: Newton-Euler at the given twist rate, projected by D W^-1
    alpha = ca.mtimes(geo.E, acc[3:6]) + mot.alpha_bias(geo)
    w, d = _newton_euler(geo, mot, acc[0:3], alpha, M_tot)
    t = _lu_solve(geo.W_cols, w, order)
    Qm_expr = ca.vertcat(*[geo.sigma[i] * t[i] + d[i] for i in range(N_LEGS)]) + friction
    B_T = ca.blockcat([[ca.DM.eye(3), ca.DM.zeros(3, 3)], [ca.DM.zeros(3, 3), geo.E.T]])
    Q_gen = ca.mtimes(B_T, w + _W_times(geo, [d[i] * geo.inv_sigma[i] for i in range(N_LEGS)]))

    # forward dynamics: M_X nu_dot = W D^-1 (Qm - F_f - d_0) - w_0, then eta_ddot = E^-1 (alpha - E_dot eta_dot)
    zero3 = ca.SX.zeros(3)
    w0, d0 = _newton_euler(geo, mot, zero3, zero3, M_tot)
    M_X = _twist_mass_matrix(geo, M_tot)
    rail = Qm - friction
    rhs = _W_times(geo, [(rail[i] - d0[i]) * geo.inv_sigma[i] for i in range(N_LEGS)]) - w0
    nu_dot = _ldlt_solve(M_X, rhs)
    acc_expr = ca.vertcat(nu_dot[0:3], _angle_rates(geo, nu_dot[3:6] - mot.alpha_bias(geo)))

    # mass matrix and energies in closed form (same velocities as above)
    B = B_T.T
    M_task = ca.mtimes([B_T, M_X, B])
    T, V = _energies(geo, mot, M_tot)

    symbols = {"pose": pose, "vel": vel, "acc": acc, "Qm": Qm, "payload_mass": mp, "viscous": visc, "coulomb": coul}
    return dynamics_table(symbols, {"M": M_task, "T": T, "V": V, "Q": Q_gen, "Qm": Qm_expr, "acc": acc_expr}, cse=True)


def _energies(geo: _Geometry, mot: _Motion, total_mass):
    """Kinetic and potential energy ``(T, V)`` [J] from the twist and the leg velocities."""
    p = geo.params
    g = float(p.gravity)
    Rc = ca.mtimes(geo.R, ca.DM(p.platform_com))
    v_G = mot.r_dot + ca.cross(mot.omega, Rc)
    w_b = ca.mtimes(geo.R.T, mot.omega)
    T = 0.5 * total_mass * ca.dot(v_G, v_G) + 0.5 * ca.dot(w_b, ca.mtimes(ca.DM(p.platform_inertia), w_b))
    V = total_mass * g * (geo.r[2] + Rc[2])
    for i in range(N_LEGS):
        u, q_dot = geo.u[i], mot.q_dot[i]
        S_z = float(p.base_points[i][2]) + geo.q[i] * float(u[2])
        m_i = float(p.slider_masses[i])
        T += 0.5 * m_i * q_dot ** 2
        V += m_i * g * S_z
        m_r = float(p.rod_masses[i])
        if m_r > 0.0:
            v_P = mot.v_P(i)
            T += m_r / 6.0 * (q_dot ** 2 + q_dot * ca.dot(u, v_P) + ca.dot(v_P, v_P))
            V += m_r * g * 0.5 * (S_z + geo.r[2] + geo.a[i][2])
    return T, V
