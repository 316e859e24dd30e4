"""The plant's loop-rate work compiled to C: the command at the virtual state, the velocity
cascade and the control allocation, one call each per loop period.

With a handful of vehicles the numpy loops (:class:`controllers.vehicle.velocity_loops.
VelocityLoopController`) spend their time in about a hundred small-array calls per step, not in
arithmetic; :class:`CompiledLoops` runs the same cascade and the same allocation vehicle by
vehicle in C (built once with the machine's compiler and cached,
:mod:`controllers.solvers.native`), on the controller's own constants, allocation tables and
integrators; :class:`CompiledCommand` evaluates the kinematic model's derivative at the plant's
virtual state (:mod:`mjdmpc.sim.mujoco_plant`) with the same products in the same order as
:func:`controllers.kinematics.derivative_entries` and the C library's sine and cosine, which are
numpy's here: the tests hold it to numpy's bit for bit (the yaw's ``arctan2`` stays numpy's).
The numpy controller stays the reference the tests hold the cascade to: the
operations are the same and in the same order, so the two agree to float rounding (numpy's small
matrix products go through BLAS, and its ``arctan2`` and ``hypot`` are its own; C sums the
products in order and calls the C library).

Like the numpy allocation, the kernel takes the saturating path for every vehicle when any one
vehicle's demand does not fit (the path rounds differently from the direct one). Where the
saturating allocation sits on one of its thresholds (a slope of 1e-12 between two actuators, a
control exactly at its limit) a rounding difference can take the other branch; the demands of
flight (body rates of a few rad/s) sit far from them.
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

/* P: K_v[3] K_i[3] K_R[3] omega_max[3] v_int_max[3] JK_T[9] J_T[9]
      a_max_z a_max_xy tan_tilt_max psi_err_max g T m pi
   A: a[k] A_rp_T[2k] a_yaw[k] lo[k] hi[k] M[4k] a_c[c] alpha[c] gamma[c] room[c c]
   in (n, 19): R[9] v[3] omega[3] v_cmd[3] psi_dot_cmd
   state (n, 4): v_int[3] psi_ref
   out (n, k + 13): ctrl[k] a_cmd[3] limited thrust torque[3] s_rp s_yaw saturated
   scratch (n, 2k): u_rp[k] u_yaw[k]
   returns 1 where the saturating path was taken */

static double max_scale(int k, int nc, int ni, const int *ci, const int *ii, const double *A,
                        const double *base, const double *d) {
    const double *lo = A + 4 * k, *hi = A + 5 * k;
    const double *a_c = A + 10 * k, *room0 = a_c + 3 * nc;
    double bb[64], bd[64];
    double s = INFINITY;
    for (int c = 0; c < nc; c++) {
        bb[c] = base[ci[c]] / a_c[c];
        bd[c] = d[ci[c]] / a_c[c];
    }
    for (int i = 0; i < nc; i++)
        for (int j = 0; j < nc; j++) {
            double slope = bd[j] - bd[i];
            double room = room0[i * nc + j] - (bb[j] - bb[i]);
            double ratio = slope > 1e-12 ? room / slope : INFINITY;
            s = mn(s, ratio);
        }
    s = mn(s, 1.0);
    if (ni) {
        double b = INFINITY;
        for (int q = 0; q < ni; q++) {
            int a = ii[q];
            double limit = d[a] > 0.0 ? hi[a] - base[a] : lo[a] - base[a];
            double bound = fabs(d[a]) > 1e-12 ? limit / d[a] : INFINITY;
            b = mn(b, bound);
        }
        s = mn(s, b);
    }
    return mx(s, 0.0);
}

int loops_update(int n, int k, int nc, int ni, const int *ci, const int *ii, const double *P,
                 const double *A, const double *in, double *state, double *out,
                 double *scratch) {
    const double *K_v = P, *K_i = P + 3, *K_R = P + 6, *w_max = P + 9, *vi_max = P + 12;
    const double *JK_T = P + 15, *J_T = P + 24;
    const double a_max_z = P[33], a_max_xy = P[34], tan_tilt = P[35], psi_max = P[36];
    const double g = P[37], T = P[38], m = P[39], pi = P[40];
    const double *a = A, *A_rp_T = A + k, *a_yaw = A + 3 * k, *lo = A + 4 * k,
                 *hi = A + 5 * k, *M = A + 6 * k;
    const double *a_c = A + 10 * k, *alpha = a_c + nc, *gamma = a_c + 2 * nc;
    const int w = k + 13;
    int fits = 1;
    for (int i = 0; i < n; i++) {
        const double *R = in + 19 * i, *v = R + 9, *om = R + 12, *vc = R + 15;
        const double psi_dot = R[18];
        double *vi = state + 4 * i, *o = out + w * i;
        double e[3], ap[3], f[3], b3[3], b2[3], b1[3], Rd[9], E[9], eR[3], wd[3], dw[3], Jw[3];
        for (int c = 0; c < 3; c++) {
            e[c] = vc[c] - v[c];
            ap[c] = K_v[c] * e[c] + K_i[c] * vi[c];
        }
        double az = mn(mx(ap[2], -a_max_z), a_max_z);
        double axy_max = mn((g + az) * tan_tilt, a_max_xy);
        double xy = mn(axy_max / mx(hypot(ap[0], ap[1]), 1e-12), 1.0);
        double *acmd = o + k;
        acmd[0] = ap[0] * xy;
        acmd[1] = ap[1] * xy;
        acmd[2] = az;
        int lim_xy = xy < 1.0, lim_z = az != ap[2];
        for (int c = 0; c < 3; c++) e[c] *= T;
        if (lim_xy) e[0] = e[1] = 0.0;
        if (lim_z) e[2] = 0.0;
        for (int c = 0; c < 3; c++) {
            vi[c] += e[c];
            vi[c] = mn(mx(vi[c], -vi_max[c]), vi_max[c]);
        }
        for (int c = 0; c < 3; c++) f[c] = m * acmd[c];
        f[2] += m * g;
        double nf = sqrt(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]);
        for (int c = 0; c < 3; c++) b3[c] = f[c] / nf;

        double psi = atan2(R[3], R[0]);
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
            Rd[3 * r] = b1[r];
            Rd[3 * r + 1] = b2[r];
            Rd[3 * r + 2] = b3[r];
        }
        for (int p = 0; p < 3; p++)
            for (int q = 0; q < 3; q++)
                E[3 * p + q] = Rd[p] * R[q] + Rd[3 + p] * R[3 + q] + Rd[6 + p] * R[6 + q];
        eR[0] = 0.5 * (E[7] - E[5]);
        eR[1] = 0.5 * (E[2] - E[6]);
        eR[2] = 0.5 * (E[3] - E[1]);
        for (int c = 0; c < 3; c++) {
            wd[c] = psi_dot * R[6 + c] - K_R[c] * eR[c];
            wd[c] = mn(mx(wd[c], -w_max[c]), w_max[c]);
            dw[c] = wd[c] - om[c];
        }
        for (int c = 0; c < 3; c++)
            Jw[c] = om[0] * J_T[c] + om[1] * J_T[3 + c] + om[2] * J_T[6 + c];
        double *torque = o + k + 5;
        for (int c = 0; c < 3; c++)
            torque[c] = (dw[0] * JK_T[c] + dw[1] * JK_T[3 + c] + dw[2] * JK_T[6 + c])
                        + (om[NXT[c]] * Jw[PRV[c]] - om[PRV[c]] * Jw[NXT[c]]);
        double thrust = mx(f[0] * R[2] + f[1] * R[5] + f[2] * R[8], 0.0);
        o[k + 3] = (double)(lim_xy | lim_z);
        o[k + 4] = thrust;

        double *u_rp = scratch + 2 * k * i, *u_yaw = u_rp + k;
        for (int q = 0; q < k; q++) {
            u_rp[q] = torque[0] * A_rp_T[q] + torque[1] * A_rp_T[k + q];
            u_yaw[q] = torque[2] * a_yaw[q];
            o[q] = thrust * a[q] + u_rp[q] + u_yaw[q];
            if (!(o[q] >= lo[q] && o[q] <= hi[q])) fits = 0;
        }
    }
    for (int i = 0; i < n; i++) {
        double *o = out + w * i;
        if (fits) {
            o[k + 8] = o[k + 9] = 1.0;
            o[k + 10] = 0.0;
            continue;
        }
        double *u_rp = scratch + 2 * k * i, *u_yaw = u_rp + k;
        double base[64], zero[64];
        for (int q = 0; q < k; q++) zero[q] = 0.0;
        double s_rp = max_scale(k, nc, ni, ci, ii, A, zero, u_rp);
        for (int q = 0; q < k; q++) base[q] = s_rp * u_rp[q];
        double s_yaw = max_scale(k, nc, ni, ci, ii, A, base, u_yaw);
        for (int q = 0; q < k; q++) base[q] += s_yaw * u_yaw[q];
        double t_lo = -INFINITY, t_hi = INFINITY;
        for (int c = 0; c < nc; c++) {
            double beta = base[ci[c]] / a_c[c];
            t_lo = c ? mx(t_lo, alpha[c] - beta) : alpha[c] - beta;
            t_hi = c ? mn(t_hi, gamma[c] - beta) : gamma[c] - beta;
        }
        double thrust = o[k + 4];
        double Tn = mn(mx(thrust, t_lo), t_hi);
        for (int q = 0; q < k; q++) o[q] = mn(mx(base[q] + Tn * a[q], lo[q]), hi[q]);
        double ach[4];
        for (int r = 0; r < 4; r++) {
            double acc = o[0] * M[r * k];
            for (int q = 1; q < k; q++) acc += o[q] * M[r * k + q];
            ach[r] = acc;
        }
        int cut = fabs(Tn - thrust) > 1e-9 * (1.0 + fabs(thrust));
        o[k + 4] = ach[0];
        o[k + 5] = ach[1];
        o[k + 6] = ach[2];
        o[k + 7] = ach[3];
        o[k + 8] = s_rp;
        o[k + 9] = s_yaw;
        o[k + 10] = (double)(s_rp < 1.0 || s_yaw < 1.0 || cut);
    }
    return !fits;
}
"""

MAX_ACTUATORS = 64
"""The most actuators per vehicle the kernel's stack buffers hold."""


@functools.cache
def _library() -> ctypes.CDLL:
    lib = native.load("velocity_loops", _SOURCE)
    lib.loops_update.argtypes = [ctypes.c_int] * 4 + [ctypes.c_void_p] * 8
    lib.loops_update.restype = ctypes.c_int
    lib.command.argtypes = [ctypes.c_int, ctypes.c_double] + [ctypes.c_void_p] * 4
    lib.command.restype = None
    return lib


@functools.cache
def available() -> bool:
    """Whether the kernel builds (a C compiler is there) and loads; built at the first call,
    the answer kept for the process.

    Raises nothing: a machine without a compiler flies the numpy loops.
    """
    try:
        _library()
    except native.CompilerError:
        return False
    return True


class CompiledLoops:
    """A :class:`VelocityLoopController`'s cascade compiled: its :meth:`update`, in C.

    It reads the controller's gains, model and allocation once and shares its integrators
    (``controller.integrators``), so :meth:`VelocityLoopController.reset` resets both.

    Args:
        controller: The loops of k vehicles of one model.

    Raises:
        controllers.solvers.native.CompilerError: no C compiler, or the build failed.
        ValueError: more actuators than :data:`MAX_ACTUATORS`.
    """

    def __init__(self, controller: VelocityLoopController) -> None:
        carrying, idle, tables = controller.allocator.tables()
        k = len(carrying) + len(idle)
        if k > MAX_ACTUATORS:
            raise ValueError(f"the compiled loops take {MAX_ACTUATORS} actuators, got {k}")
        fn = _library().loops_update
        state = controller.integrators
        n = state.shape[0]
        params = np.ascontiguousarray(controller.constants(), dtype=float)
        tables = np.ascontiguousarray(tables, dtype=float)
        ci = np.ascontiguousarray(carrying, dtype=np.intc)
        ii = np.ascontiguousarray(idle if len(idle) else [0], dtype=np.intc)
        self._in = np.zeros((n, 19))
        self._out = np.zeros((n, k + 13))
        scratch = np.zeros((n, 2 * k))
        self._keep = (params, tables, ci, ii, state, scratch)  # the arrays the pointers name
        args = (n, k, len(carrying), len(idle))
        pointers = (ci, ii, params, tables, self._in, state, self._out, scratch)
        self._call = functools.partial(fn, *args, *(a.ctypes.data for a in pointers))
        self._k = k

    def update(
        self,
        R: np.ndarray,
        v: np.ndarray,
        omega: np.ndarray,
        v_cmd: np.ndarray,
        psi_dot_cmd: np.ndarray,
    ) -> LoopOutput:
        """One inner-loop step; the arguments and the result of
        :meth:`VelocityLoopController.update` (new arrays)."""
        x = self._in
        x[:, :9] = R.reshape(-1, 9)
        x[:, 9:12] = v
        x[:, 12:15] = omega
        x[:, 15:18] = v_cmd
        x[:, 18] = psi_dot_cmd
        self._call()
        o, k = self._out.copy(), self._k
        allocation = AllocationResult(
            ctrl=o[:, :k],
            thrust=o[:, k + 4],
            torque=o[:, k + 5 : k + 8],
            s_rp=o[:, k + 8],
            s_yaw=o[:, k + 9],
            saturated=o[:, k + 10] != 0.0,
        )
        return LoopOutput(
            ctrl=o[:, :k],
            a_cmd=o[:, k : k + 3],
            accel_limited=o[:, k + 3] != 0.0,
            allocation=allocation,
        )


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
