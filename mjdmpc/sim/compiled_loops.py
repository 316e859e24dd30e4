"""The plant's loop-rate work compiled to C: the command at the virtual state, and the velocity
cascade with the control allocation, bit for bit as numpy computes them.

With a handful of vehicles the numpy loops (:class:`controllers.vehicle.velocity_loops.
VelocityLoopController`) spend their time in about a hundred small-array calls per step, not in
arithmetic. :class:`CompiledLoops` runs the cascade's element-wise chains vehicle by vehicle in
C (built once with the machine's compiler and cached, :mod:`controllers.solvers.native`), on
the controller's own constants and integrators, in four calls between which numpy does what C
would round differently: the yaw's ``arctan2`` and the cascade's four small matrix products
(numpy's go through BLAS, which may fuse and reorder). C does the rest with the same operations
in the same order (no contraction into fused multiply-adds: ISO C, ``-std=c99``) and the C
library's ``sin``, ``cos``, ``hypot`` and ``fmod``, which are numpy's here; the allocation of a
demand that does not fit is the numpy allocator's own. :class:`CompiledCommand` evaluates the
kinematic model's derivative at the plant's virtual state (:mod:`mjdmpc.sim.mujoco_plant`) with
the products of :func:`controllers.kinematics.derivative_entries` in their order. The tests hold
both to numpy bit for bit (``tests/test_compiled_loops.py``), so a flight is the same on either;
that rests on numpy's float64 ``sin``, ``cos``, ``hypot`` and ``remainder`` being the C
library's (as with numpy 2.4 on x86-64 Linux), which those tests would show where it is not.
"""

from __future__ import annotations

import ctypes
import functools

import numpy as np

from controllers.solvers import native
from controllers.vehicle.allocation import AllocationResult
from controllers.vehicle.velocity_loops import LoopOutput, VelocityLoopController

_SOURCE = r"""
#include <math.h>

/* numpy's maximum and minimum: NaN propagates */
static double mx(double a, double b) { return (a >= b || isnan(a)) ? a : b; }
static double mn(double a, double b) { return (a <= b || isnan(a)) ? a : b; }

/* numpy's float remainder (the sign of the divisor) */
static double rem(double a, double b) {
    double mod = fmod(a, b);
    if (!b) return mod;
    if (mod) {
        if ((b < 0) != (mod < 0)) mod += b;
    } else {
        mod = copysign(0.0, b);
    }
    return mod;
}

static const int NXT[3] = {1, 2, 0};
static const int PRV[3] = {2, 0, 1};

/* The loops' command at the virtual state [phi_c, theta_c, psi] for the input u: the world
   velocity R(phi_c, theta_c, psi) [U V W] and the Euler rates T(phi_c, theta_c) [P Q R] as
   controllers.kinematics.derivative_entries orders them; phi_c, theta_c advanced by T.
   angles (3, n) rows phi_c theta_c psi; u (6, n) rows U V W P Q R; v_cmd (n, 3); psi_dot (n) */
void command(int n, double T, double *angles, const double *u, double *v_cmd, double *psi_dot) {
    for (int i = 0; i < n; i++) {
        double phi = angles[i], theta = angles[n + i], psi = angles[2 * n + i];
        double sf = sin(phi), cf = cos(phi), st = sin(theta), ct = cos(theta);
        double sp = sin(psi), cp = cos(psi);
        double r[9] = {
            ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp,
            ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp,
            -st, sf * ct, cf * ct,
        };
        double uu = u[i], vv = u[n + i], ww = u[2 * n + i];
        double pp = u[3 * n + i], qq = u[4 * n + i], rr = u[5 * n + i];
        for (int c = 0; c < 3; c++)
            v_cmd[3 * i + c] = r[3 * c] * uu + r[3 * c + 1] * vv + r[3 * c + 2] * ww;
        double tt = st / ct;
        double phi_dot = pp + sf * tt * qq + cf * tt * rr;
        double theta_dot = cf * qq - sf * rr;
        psi_dot[i] = (sf * qq + cf * rr) / ct;
        angles[i] = phi + T * phi_dot;
        angles[n + i] = theta + T * theta_dot;
    }
}

/* The velocity cascade of controllers.vehicle.velocity_loops.VelocityLoopController.update,
   in four stages around numpy's products; each line follows a line of the numpy code.
   P: K_v[3] K_i[3] K_R[3] omega_max[3] v_int_max[3] a_max_z a_max_xy tan_tilt_max psi_err_max
      g T m pi
   in (n, 20): R[9] v[3] omega[3] v_cmd[3] psi_dot_cmd psi (numpy's arctan2 of R)
   state (n, 4): v_int[3] psi_ref */

/* to the desired attitude R_d (n, 3, 3); f (n, 3); a_cmd (n, 3); limited (n) */
void stage_attitude(int n, const double *P, const double *in, double *state, double *Rd,
                    double *f, double *acmd, double *limited) {
    const double *K_v = P, *K_i = P + 3, *vi_max = P + 12;
    const double a_max_z = P[15], a_max_xy = P[16], tan_tilt = P[17], psi_max = P[18];
    const double g = P[19], T = P[20], m = P[21], pi = P[22];
    for (int i = 0; i < n; i++) {
        const double *x = in + 20 * i, *v = x + 9, *vc = x + 15;
        const double psi_dot = x[18], psi = x[19];
        double *vi = state + 4 * i, *fi = f + 3 * i, *ac = acmd + 3 * i, *R_d = Rd + 9 * i;
        double e[3], ap[3], b3[3], b2[3], b1[3];
        for (int c = 0; c < 3; c++) {
            e[c] = vc[c] - v[c];
            ap[c] = K_v[c] * e[c] + K_i[c] * vi[c];
        }
        double az = mn(mx(ap[2], -a_max_z), a_max_z);
        double axy_max = mn((g + az) * tan_tilt, a_max_xy);
        double xy = mn(axy_max / mx(hypot(ap[0], ap[1]), 1e-12), 1.0);
        ac[0] = ap[0] * xy;
        ac[1] = ap[1] * xy;
        ac[2] = az;
        int lim_xy = xy < 1.0, lim_z = az != ap[2];
        limited[i] = (double)(lim_xy | lim_z);
        for (int c = 0; c < 3; c++) e[c] *= T;
        if (lim_xy) e[0] = e[1] = 0.0;
        if (lim_z) e[2] = 0.0;
        for (int c = 0; c < 3; c++) {
            vi[c] += e[c];
            vi[c] = mn(mx(vi[c], -vi_max[c]), vi_max[c]);
        }
        for (int c = 0; c < 3; c++) fi[c] = m * ac[c];
        fi[2] += m * g;
        double nf = sqrt(fi[0] * fi[0] + fi[1] * fi[1] + fi[2] * fi[2]);
        for (int c = 0; c < 3; c++) b3[c] = fi[c] / nf;
        double lead = rem(vi[3] + psi_dot * T - psi + pi, 2.0 * pi) - pi;
        vi[3] = psi + mn(mx(lead, -psi_max), psi_max);
        double cr = cos(vi[3]), sr = sin(vi[3]);
        b2[0] = -b3[2] * sr;
        b2[1] = b3[2] * cr;
        b2[2] = b3[0] * sr - b3[1] * cr;
        double n2 = sqrt(b2[0] * b2[0] + b2[1] * b2[1] + b2[2] * b2[2]);
        for (int c = 0; c < 3; c++) b2[c] /= n2;
        for (int c = 0; c < 3; c++) b1[c] = b2[NXT[c]] * b3[PRV[c]] - b2[PRV[c]] * b3[NXT[c]];
        for (int r = 0; r < 3; r++) {
            R_d[3 * r] = b1[r];
            R_d[3 * r + 1] = b2[r];
            R_d[3 * r + 2] = b3[r];
        }
    }
}

/* E = R_d^T R (n, 3, 3) to the rate error omega_d - omega (n, 3) */
void stage_rates(int n, const double *P, const double *in, const double *E, double *dw) {
    const double *K_R = P + 6, *w_max = P + 9;
    for (int i = 0; i < n; i++) {
        const double *x = in + 20 * i, *R = x, *om = x + 12, *Ei = E + 9 * i;
        const double psi_dot = x[18];
        double eR[3];
        eR[0] = 0.5 * (Ei[7] - Ei[5]);
        eR[1] = 0.5 * (Ei[2] - Ei[6]);
        eR[2] = 0.5 * (Ei[3] - Ei[1]);
        for (int c = 0; c < 3; c++) {
            double wd = psi_dot * R[6 + c] - K_R[c] * eR[c];
            wd = mn(mx(wd, -w_max[c]), w_max[c]);
            dw[3 * i + c] = wd - om[c];
        }
    }
}

/* (omega_d - omega) J K_omega^T (n, 3) and omega J^T (n, 3) to the torque (n, 3) and thrust */
void stage_torque(int n, const double *in, const double *t1, const double *Jw, const double *f,
                  double *torque, double *thrust) {
    for (int i = 0; i < n; i++) {
        const double *x = in + 20 * i, *R = x, *om = x + 12, *J = Jw + 3 * i, *fi = f + 3 * i;
        for (int c = 0; c < 3; c++)
            torque[3 * i + c] = t1[3 * i + c] + (om[NXT[c]] * J[PRV[c]] - om[PRV[c]] * J[NXT[c]]);
        thrust[i] = mx(fi[0] * R[2] + fi[1] * R[5] + fi[2] * R[8], 0.0);
    }
}

/* the direct allocation, thrust a + u_rp + torque_z a_yaw (n, k); 1 where all of it fits
   A: a[k] a_yaw[k] lo[k] hi[k] */
int stage_allocate(int n, int k, const double *A, const double *torque, const double *thrust,
                   const double *u_rp, double *ctrl) {
    const double *a = A, *a_yaw = A + k, *lo = A + 2 * k, *hi = A + 3 * k;
    int fits = 1;
    for (int i = 0; i < n; i++)
        for (int q = 0; q < k; q++) {
            double u = thrust[i] * a[q] + u_rp[k * i + q] + torque[3 * i + 2] * a_yaw[q];
            ctrl[k * i + q] = u;
            if (!(u >= lo[q] && u <= hi[q])) fits = 0;
        }
    return fits;
}

/* The physics step's applied force (actuation.world_force): each vehicle's body force turned
   to the world by its attitude, summed left to right as numpy's add.reduce sums it.
   xmat (n, 3, 3); body (n, 6) [force, torque]; qfrc (n, 6): its force part written */
void turn_forces(int n, const double *xmat, const double *body, double *qfrc) {
    for (int i = 0; i < n; i++) {
        const double *R = xmat + 9 * i, *f = body + 6 * i;
        for (int r = 0; r < 3; r++) {
            double s = R[3 * r] * f[0];
            s += R[3 * r + 1] * f[1];
            s += R[3 * r + 2] * f[2];
            qfrc[6 * i + r] = s;
        }
    }
}

/* 1 where every vehicle is within the bounds B = [v_max^2, omega_max^2, p_max, cos(tilt_max)]:
   speed^2 and angular speed^2 (summed left to right), each |position| coordinate, the tilt's
   R_22; a NaN fails every test, as it fails numpy's comparisons.
   qpos (n, 7) position then quaternion; xmat (n, 3, 3); qvel (n, 6) linear then angular */
int within_bounds(int n, const double *qpos, const double *xmat, const double *qvel,
                  const double *B) {
    for (int i = 0; i < n; i++) {
        const double *p = qpos + 7 * i, *w = qvel + 6 * i;
        for (int h = 0; h < 2; h++) {
            double s = w[3 * h] * w[3 * h];
            s += w[3 * h + 1] * w[3 * h + 1];
            s += w[3 * h + 2] * w[3 * h + 2];
            if (!(s <= B[h])) return 0;
        }
        for (int c = 0; c < 3; c++)
            if (!(fabs(p[c]) <= B[2])) return 0;
        if (!(xmat[9 * i + 8] >= B[3])) return 0;
    }
    return 1;
}
"""


@functools.cache
def _library() -> ctypes.CDLL:
    lib = native.load("plant_loops", _SOURCE)
    p, i, d = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    signatures = {
        "command": ([i, d] + [p] * 4, None),
        "stage_attitude": ([i] + [p] * 7, None),
        "stage_rates": ([i] + [p] * 4, None),
        "stage_torque": ([i] + [p] * 6, None),
        "stage_allocate": ([i, i] + [p] * 5, ctypes.c_int),
        "turn_forces": ([i] + [p] * 3, None),
        "within_bounds": ([i] + [p] * 4, ctypes.c_int),
    }
    for name, (args, result) in signatures.items():
        getattr(lib, name).argtypes = args
        getattr(lib, name).restype = result
    return lib


@functools.cache
def available() -> bool:
    """Whether the kernels build (a C compiler is there) and load; built at the first call,
    the answer kept for the process.

    Raises nothing: a machine without a compiler flies the numpy loops.
    """
    try:
        _library()
    except native.CompilerError:
        return False
    return True


class CompiledLoops:
    """A :class:`VelocityLoopController`'s :meth:`~VelocityLoopController.update`, compiled.

    It reads the controller's gains, model and allocation once and shares its integrators
    (``controller.integrators``), so :meth:`VelocityLoopController.reset` resets both; the
    result is the controller's own, bit for bit.

    Args:
        controller: The loops of n vehicles of one model.

    Raises:
        controllers.solvers.native.CompilerError: no C compiler, or the build failed.
    """

    def __init__(self, controller: VelocityLoopController) -> None:
        lib, n = _library(), controller.n
        self._allocator = controller.allocator
        self._JK_omega_T, self._J_T = controller.rate_matrices()
        self._A_rp_T, direct = self._allocator.direct_tables()
        k = direct.shape[1]
        params = np.ascontiguousarray(controller.constants(), dtype=float)
        direct = np.ascontiguousarray(direct, dtype=float)
        state = controller.integrators
        self._in = np.zeros((n, 20))
        self._R_d, self._E = np.zeros((n, 3, 3)), np.zeros((n, 3, 3))
        self._f, self._dw, self._t1, self._Jw = (np.zeros((n, 3)) for _ in range(4))
        self._a_cmd, self._limited = np.zeros((n, 3)), np.zeros(n)
        self._torque_out, self._thrust = np.zeros((n, 3)), np.zeros(n)
        self._u_rp, self._ctrl = np.zeros((n, k)), np.zeros((n, k))
        self._keep = (params, direct, state)  # the arrays the bound pointers name
        bind = functools.partial
        self._attitude = bind(
            lib.stage_attitude,
            n,
            *_pointers(params, self._in, state, self._R_d, self._f, self._a_cmd, self._limited),
        )
        self._rates = bind(lib.stage_rates, n, *_pointers(params, self._in, self._E, self._dw))
        self._torque = bind(
            lib.stage_torque,
            n,
            *_pointers(self._in, self._t1, self._Jw, self._f, self._torque_out, self._thrust),
        )
        self._allocate = bind(
            lib.stage_allocate,
            n,
            k,
            *_pointers(direct, self._torque_out, self._thrust, self._u_rp, self._ctrl),
        )

    def update(
        self,
        R: np.ndarray,
        v: np.ndarray,
        omega: np.ndarray,
        v_cmd: np.ndarray,
        psi_dot_cmd: np.ndarray,
    ) -> LoopOutput:
        """One inner-loop step; the arguments and the result of
        :meth:`VelocityLoopController.update` (new arrays), bit for bit."""
        x = self._in
        x[:, :9] = R.reshape(-1, 9)
        x[:, 9:12] = v
        x[:, 12:15] = omega
        x[:, 15:18] = v_cmd
        x[:, 18] = psi_dot_cmd
        np.arctan2(R[:, 1, 0], R[:, 0, 0], out=x[:, 19])  # yaw_of(R)
        self._attitude()
        np.matmul(self._R_d.transpose(0, 2, 1), R, out=self._E)
        self._rates()
        np.matmul(self._dw, self._JK_omega_T, out=self._t1)
        np.matmul(omega, self._J_T, out=self._Jw)
        self._torque()
        np.matmul(self._torque_out[:, :2], self._A_rp_T, out=self._u_rp)
        fits = self._allocate()
        torque, thrust = self._torque_out.copy(), self._thrust.copy()
        if fits:
            ones = np.ones_like(thrust)
            saturated = np.zeros(thrust.shape, dtype=bool)
            allocation = AllocationResult(self._ctrl.copy(), thrust, torque, ones, ones, saturated)
        else:  # the saturating allocation is the numpy allocator's own
            allocation = self._allocator.allocate(thrust, torque)
        return LoopOutput(
            ctrl=allocation.ctrl,
            a_cmd=self._a_cmd.copy(),
            accel_limited=self._limited != 0.0,
            allocation=allocation,
        )


class CompiledFleetChecks:
    """The plant's per-step force turn and per-period bounds check, in C, on MuJoCo's buffers.

    Both read and write the fleet's views of ``data`` (bound once; the views must outlive
    this): :meth:`turn_forces` is :func:`mjdmpc.sim.actuation.world_force` into
    ``qfrc_applied``, bit for bit; :meth:`within_bounds` is the test of the fleet's stability
    check (speeds, positions, tilt; NaN fails), without MuJoCo's warnings.

    Args:
        qpos: ``qpos`` as (n, 7); qvel: ``qvel`` as (n, 6); qfrc: ``qfrc_applied`` as (n, 6);
            xmat: the root bodies' ``xmat`` as (n, 3, 3) (views, C-contiguous).
        body: The body wrenches [force, torque] the turn reads, (n, 6) (N, N m).
        bounds: [v_max^2, omega_max^2, p_max, cos(tilt_max)] (m^2/s^2, rad^2/s^2, m, -).

    Raises:
        controllers.solvers.native.CompilerError: no C compiler, or the build failed.
    """

    def __init__(
        self,
        qpos: np.ndarray,
        qvel: np.ndarray,
        qfrc: np.ndarray,
        xmat: np.ndarray,
        body: np.ndarray,
        bounds: np.ndarray,
    ) -> None:
        lib, n = _library(), len(qpos)
        for name, array, shape in (
            ("qpos", qpos, (n, 7)),
            ("qvel", qvel, (n, 6)),
            ("qfrc", qfrc, (n, 6)),
            ("xmat", xmat, (n, 3, 3)),
            ("body", body, (n, 6)),
            ("bounds", bounds, (4,)),
        ):
            if array.shape != shape or array.dtype != float or not array.flags.c_contiguous:
                raise ValueError(f"{name} must be a C-contiguous float array {shape}")
        self._keep = (qpos, qvel, qfrc, xmat, body, bounds)
        self.turn_forces = functools.partial(lib.turn_forces, n, *_pointers(xmat, body, qfrc))
        """Write each body force turned to the world into ``qfrc``'s force columns."""
        self._within = functools.partial(lib.within_bounds, n, *_pointers(qpos, xmat, qvel, bounds))

    def within_bounds(self) -> bool:
        """Whether every vehicle's speed, angular speed, position and tilt are within bounds."""
        return self._within() != 0


def _pointers(*arrays: np.ndarray) -> tuple[int, ...]:
    """The data addresses of C-contiguous float arrays (which must outlive the calls)."""
    for a in arrays:
        if not a.flags.c_contiguous:
            raise ValueError("the compiled loops take C-contiguous arrays")
    return tuple(a.ctypes.data for a in arrays)


class CompiledCommand:
    """The loops' command at the plant's virtual state, in C, on the plant's own buffers.

    Args:
        angles: [phi_c, theta_c, psi] of each vehicle as rows, (3, n) (rad): read, and phi_c,
            theta_c advanced by one loop period.
        u_rows: The MPC's input [U, V, W, P, Q, R] as rows, (6, n) (m/s, rad/s).
        T: The loop period (s).

    Raises:
        controllers.solvers.native.CompilerError: no C compiler, or the build failed.
    """

    def __init__(self, angles: np.ndarray, u_rows: np.ndarray, T: float) -> None:
        n = angles.shape[1]
        for name, array, shape in (("angles", angles, (3, n)), ("u_rows", u_rows, (6, n))):
            if array.shape != shape or array.dtype != float or not array.flags.c_contiguous:
                raise ValueError(f"{name} must be a C-contiguous float array {shape}")
        self.v_cmd = np.zeros((n, 3))
        """The world velocity command of the last call, (n, 3) (m/s); overwritten by the next."""
        self.psi_dot = np.zeros(n)
        """The yaw-rate command of the last call, (n,) (rad/s); overwritten by the next."""
        self._keep = (angles, u_rows)
        pointers = (angles, u_rows, self.v_cmd, self.psi_dot)
        self._call = functools.partial(_library().command, n, T, *(a.ctypes.data for a in pointers))

    def __call__(self) -> None:
        """Evaluate the command into :attr:`v_cmd` and :attr:`psi_dot`; advance the angles."""
        self._call()
