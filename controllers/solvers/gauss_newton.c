/* The projected Gauss-Newton solver of controllers/gauss_newton.py, in C, for many agents.

   Compiled at run time by controllers/native.py after the CasADi-generated prediction
   functions of the agent problem (mjd_pred: positions X_1..X_H under a held move;
   mjd_pred_sens: the same and their Jacobian with respect to the move), so the model is written
   once, in Python, and only the least-squares assembly of eq. 18 is written here:

     r_T = sqrt(w) (X_k - x_d),                        k = 1..N_p     (tracking)
     r_u = sqrt(w_u) (u - u_prev)                                     (smoothness)
     r_D = sqrt(w_ij) max(0, D_eff - ||X_k - X_j,k||),  k = 1..N_D     (collision, per neighbour)
     r_A = sqrt(w_att) [phi_k, theta_k],                k = 1..N_p     (levelling, safe preset)
     r_W = [sqrt(w_omega) P, sqrt(w_omega) Q, sqrt(w_R,i) R]           (body rates, safe preset)
     r_G = sqrt(w_theta) max(0, |theta_k| - theta_max),  k = 1..H     (pitch guard, safe preset)

   With half_plane set (hard separation), each neighbour's row at step k also holds a plane
   (n, b), the constraint n'X_k >= b, with the augmented-Lagrangian hinge
   sqrt(rho) max(0, b + mu - n'X_k), mu = lambda / (2 rho), beside the collision term r_D:
   an outer loop (solve_one) updates the multipliers lambda, capped at w_slack (the exact
   penalty's price), until the constraints hold to sep_tol or the multipliers stop moving.

   The Gauss-Newton quantities f = ||r||^2, g = J^T r and H = J^T J are accumulated directly;
   the iteration (free set, projected Newton step, Armijo backtracking on the projection arc,
   Cauchy fallback, stopping tests) is line for line the one of BoxGaussNewton.solve, with the
   same constants, passed in from Python. Where it stops unconverged, the Python path hands
   over to IPOPT; here a finishing stage (semismooth Gauss-Newton, see finish()) runs first,
   then a second-order stage (Newton steps with the prediction's second derivatives, see
   second_order()), and IPOPT is left only what those cannot finish. In a crowd most neighbour
   terms are zero wherever a solve goes: assemble() evaluates only those that may not be (the
   others contribute nothing, so the numbers are the same). Agents are independent: they are
   solved in parallel with OpenMP when more than one thread is asked for. */

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define NU 6

typedef struct {
  int n_p, n_d, horizon;
  double sqrt_w[3], sqrt_wu, sqrt_wij, d_eff, distance_eps;
  double tol, ftol, armijo, regularisation, newton_min_step, cauchy_min_step;
  int max_iter, max_cauchy_steps, finish_max_iter;
  int half_plane, al_max_iter;
  double sqrt_watt, sqrt_womega, w_slack, sep_tol, sqrt_rho;
  double sqrt_wtheta, theta_max;
  int second_max_iter;
  double screen_radius;
} mjd_settings;

#define ROW 7 /* numbers per neighbour and step: a position (x, y, z), then a plane (n, b) */

typedef struct {
  const double *x0, *goal, *u_prev, *lb, *ub; /* (6,), (3,), (6,), (6,), (6,) */
  const double *others;                       /* (n_others, N_D, ROW) positions and planes */
  int n_others;
  const double *mu; /* (n_others, N_D) multiplier shifts of the half-plane hinges, or NULL */
  double sqrt_wr;   /* the agent's own yaw-rate weight, sqrt(w_R,i) */
} mjd_agent;

typedef struct {
  const mjd_settings *s;
  const mjd_agent *a;
  const double *arg[3];
  double *res[4];
  casadi_int *iw;
  double *w;
  double *pos, *dpos; /* (3 H,), (3 H x 6) column-major */
  double *att, *datt; /* (2 H,) roll and pitch, (2 H x 6) column-major */
  double *gx;   /* (5 H,) where set, J^T r in the positions, then the attitudes, is kept there */
  double *gbuf; /* (5 H,) the second-order stage's gx */
  /* The neighbour terms screened (assemble): the pairs (j N_D + k) that may be non-zero while
     every predicted position stays within screen_radius of ref (3 N_D,), the positions where
     they were listed, and (wide) those that may be while they stay within SCREEN_WIDE times
     that; n_cand < 0: no lists (each agent's solve starts without; the lists outlive the
     multiplier updates, see solve_one). */
  double *ref;
  int *cand, *wide, n_cand, n_wide, cand_cap;
  /* What pos and att (1), and dpos and datt too (2), hold: the prediction at the move
     predicted_at of the agent being solved (0: nothing yet, for this agent) */
  int predicted;
  double predicted_at[NU];
  /* Whether the agent's last full line-search step was rejected: the next full step is then
     evaluated without derivatives (most are rejected too, in a crowd) */
  int full_rejected;
} mjd_work;

static double now_s(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* One collision or plane residual r with gradient c (3,) in the position at one step: its
   Jacobian row c' dX_k/du into g and (the upper triangle of) h, or, with t non-NULL, r and
   the row into the finishing stage's 7 numbers t. dp_k: dX_k/du (3 rows of a column-major
   (rows x 6) matrix). */
static void add_term(double r, const double *c, const double *dp_k, int rows, double *g,
                     double *h, double *t, double *gx_k) {
  double jrow[NU];
  for (int i = 0; i < NU; i++)
    jrow[i] = c[0] * dp_k[i * rows] + c[1] * dp_k[i * rows + 1] + c[2] * dp_k[i * rows + 2];
  if (t) {
    t[0] = r;
    memcpy(t + 1, jrow, sizeof jrow);
    return;
  }
  for (int i = 0; i < NU; i++) {
    g[i] += jrow[i] * r;
    for (int jj = i; jj < NU; jj++) h[i * NU + jj] += jrow[i] * jrow[jj];
  }
  if (gx_k)
    for (int i = 0; i < 3; i++) gx_k[i] += r * c[i];
}

/* Far from a term's kink: beyond screen_radius, the slack of a collision or plane term at the
   reference point by which it stays zero while every predicted position stays within
   screen_radius of its own there, relative to the coordinates' size (the rounding of the
   term's value, about 1e-16 of them, is far below it). */
#define SCREEN_MARGIN 1e-9

/* The wide list's radius over screen_radius: a line search's trial moves the predictions
   further than the accepted steps do, and is screened by the wide list there instead of
   evaluating every term. */
#define SCREEN_WIDE 5.0

/* The collision term (and with half-planes the plane term) of neighbour j at step k into f, g,
   h (and with hinge non-NULL the finishing stage's 7 numbers at t), as assemble() describes;
   returns f. With far non-NULL, *far says how far both terms are from being non-zero: 2 where
   they are zero, and stay zero, wherever each predicted position is within SCREEN_WIDE *
   screen_radius of this one, 1 where within screen_radius only, else 0 (SCREEN_MARGIN). */
static double pair_terms(mjd_work *wk, int j, int k, double f, double *g, double *h, double *t,
                         double *gx, int *far) {
  const mjd_settings *s = wk->s;
  const mjd_agent *a = wk->a;
  const int rows = 3 * s->horizon;
  const double *o = a->others + ROW * (j * s->n_d + k);
  const double *pk = wk->pos + 3 * k, *dp = wk->dpos + 3 * k;
  /* Beyond this squared distance a collision term is zero (d >= D_eff after rounding, the
     margin covers sqrt's): its square root is skipped where the term's value is all it needs. */
  const double far2 = s->d_eff * s->d_eff * (1.0 + 1e-12);
  const double dx = pk[0] - o[0], dy = pk[1] - o[1], dz = pk[2] - o[2];
  const double d2 = dx * dx + dy * dy + dz * dz + s->distance_eps;
  if (t || d2 <= far2) { /* the collision term */
    const double d = sqrt(d2);
    const double r = s->sqrt_wij * (s->d_eff - d);
    if (r > 0.0) f += r * r;
    if (g && (r > 0.0 || t)) {
      const double c[3] = {-s->sqrt_wij * dx / d, -s->sqrt_wij * dy / d, -s->sqrt_wij * dz / d};
      add_term(r, c, dp, rows, g, h, t, gx ? gx + 3 * k : NULL);
    }
  }
  const double margin = far ? SCREEN_MARGIN * (1.0 + fabs(pk[0]) + fabs(pk[1]) + fabs(pk[2])) : 0.0;
  if (far) {
    const double clear = s->d_eff + s->screen_radius + margin;
    const double wide = s->d_eff + SCREEN_WIDE * s->screen_radius + margin;
    *far = d2 >= wide * wide ? 2 : d2 >= clear * clear;
  }
  if (s->half_plane) { /* the plane o[3..6] */
    const double r = s->sqrt_rho * (o[6] + a->mu[j * s->n_d + k] - o[3] * pk[0] -
                                     o[4] * pk[1] - o[5] * pk[2]);
    if (r > 0.0) f += r * r;
    if (g && (r > 0.0 || t)) {
      const double c[3] = {-s->sqrt_rho * o[3], -s->sqrt_rho * o[4], -s->sqrt_rho * o[5]};
      add_term(r, c, dp, rows, g, h, t ? t + 7 : NULL, gx ? gx + 3 * k : NULL);
    }
    if (far && *far) { /* n'X - b - mu >= |n| radius: held wherever X is that near */
      const double v = o[3] * pk[0] + o[4] * pk[1] + o[5] * pk[2] - o[6] - a->mu[j * s->n_d + k];
      const double nr = sqrt(o[3] * o[3] + o[4] * o[4] + o[5] * o[5]) * s->screen_radius;
      const int level = v >= SCREEN_WIDE * nr + margin ? 2 : v >= nr + margin;
      if (level < *far) *far = level;
    }
  }
  return f;
}

/* Which of the screened lists holds at the predicted positions: 1 the candidates (every step
   within screen_radius of where they were listed), 2 the wide list (within SCREEN_WIDE times
   that), 0 neither (or no lists). */
static int screened(const mjd_work *wk) {
  const mjd_settings *s = wk->s;
  if (wk->n_cand < 0) return 0;
  double worst = 0.0;
  for (int k = 0; k < s->n_d; k++) {
    const double ex = wk->pos[3 * k] - wk->ref[3 * k], ey = wk->pos[3 * k + 1] - wk->ref[3 * k + 1];
    const double ez = wk->pos[3 * k + 2] - wk->ref[3 * k + 2];
    worst = fmax(worst, ex * ex + ey * ey + ez * ez);
  }
  const double r = s->screen_radius;
  return worst <= r * r ? 1 : (worst <= SCREEN_WIDE * SCREEN_WIDE * r * r ? 2 : 0);
}

/* f = ||r(u)||^2 from the predicted positions; with g and h non-NULL also J^T r and J^T J.
   With hinge non-NULL, every collision term k of every neighbour (active or not) is written
   there as 7 numbers, its pre-hinge residual a = sqrt(w_ij) (D_eff - d) and gradient b = da/du,
   and g, h get the other terms only (tracking, smoothness, levelling and the pitch guard where
   it is active at u); f is always the whole cost. */
static double assemble(mjd_work *wk, const double *u, double *g, double *h, double *hinge) {
  const mjd_settings *s = wk->s;
  const mjd_agent *a = wk->a;
  const int rows = 3 * s->horizon;
  const double *pos = wk->pos, *dp = wk->dpos;
  double f = 0.0, jrow[NU];
  double *gx = g ? wk->gx : NULL, *ga = gx ? gx + rows : NULL;
  if (g) {
    memset(g, 0, NU * sizeof(double));
    memset(h, 0, NU * NU * sizeof(double));
  }
  if (gx) memset(gx, 0, 5 * (size_t)s->horizon * sizeof(double));
  for (int k = 0; k < s->n_p; k++) {
    for (int c = 0; c < 3; c++) {
      const int row = 3 * k + c;
      const double r = s->sqrt_w[c] * (pos[row] - a->goal[c]);
      f += r * r;
      if (!g) continue;
      for (int i = 0; i < NU; i++) jrow[i] = s->sqrt_w[c] * dp[i * rows + row];
      for (int i = 0; i < NU; i++) {
        g[i] += jrow[i] * r;
        for (int j = i; j < NU; j++) h[i * NU + j] += jrow[i] * jrow[j];
      }
      if (gx) gx[row] += r * s->sqrt_w[c];
    }
  }
  for (int i = 0; i < NU; i++) {
    const double r = s->sqrt_wu * (u[i] - a->u_prev[i]);
    f += r * r;
    if (!g) continue;
    g[i] += s->sqrt_wu * r;
    h[i * NU + i] += s->sqrt_wu * s->sqrt_wu;
  }
  if (s->sqrt_watt > 0.0) {
    const int arows = 2 * s->horizon;
    for (int row = 0; row < 2 * s->n_p; row++) {
      const double r = s->sqrt_watt * wk->att[row];
      f += r * r;
      if (!g) continue;
      for (int i = 0; i < NU; i++) jrow[i] = s->sqrt_watt * wk->datt[i * arows + row];
      for (int i = 0; i < NU; i++) {
        g[i] += jrow[i] * r;
        for (int j = i; j < NU; j++) h[i * NU + j] += jrow[i] * jrow[j];
      }
      if (ga) ga[row] += r * s->sqrt_watt;
    }
  }
  if (s->sqrt_wtheta > 0.0) { /* the pitch guard: zero (and skipped) below theta_max */
    const int arows = 2 * s->horizon;
    for (int k = 0; k < s->horizon; k++) {
      const double theta = wk->att[2 * k + 1];
      const double r = s->sqrt_wtheta * (fabs(theta) - s->theta_max);
      if (r <= 0.0) continue;
      f += r * r;
      if (!g) continue;
      const double sw = theta > 0.0 ? s->sqrt_wtheta : -s->sqrt_wtheta;
      for (int i = 0; i < NU; i++) jrow[i] = sw * wk->datt[i * arows + 2 * k + 1];
      for (int i = 0; i < NU; i++) {
        g[i] += jrow[i] * r;
        for (int j = i; j < NU; j++) h[i * NU + j] += jrow[i] * jrow[j];
      }
      if (ga) ga[2 * k + 1] += r * sw;
    }
  }
  for (int i = 3; i < NU; i++) {
    const double sw = i < 5 ? s->sqrt_womega : a->sqrt_wr;
    if (sw <= 0.0) continue;
    const double r = sw * u[i];
    f += r * r;
    if (!g) continue;
    g[i] += sw * r;
    h[i * NU + i] += sw * sw;
  }
  const int terms = s->half_plane ? 2 : 1; /* per neighbour and step */
  const double *ref = wk->ref;
  /* which list holds: 1 the candidates (every step within screen_radius of the reference),
     2 the wide list (within SCREEN_WIDE times that), 0 none */
  const int listed = hinge ? 0 : screened(wk);
  if (listed) {
    const int *list = listed == 1 ? wk->cand : wk->wide;
    const int n_list = listed == 1 ? wk->n_cand : wk->n_wide;
    for (int q = 0; q < n_list; q++)
      f = pair_terms(wk, list[q] / s->n_d, list[q] % s->n_d, f, g, h, NULL, gx, NULL);
  } else {
    const int screen = !hinge && wk->cand && s->screen_radius > 0.0;
    if (screen) {
      memcpy(wk->ref, pos, 3 * (size_t)s->n_d * sizeof(double));
      wk->n_cand = wk->n_wide = 0;
    }
    for (int j = 0; j < a->n_others; j++) {
      for (int k = 0; k < s->n_d; k++) {
        double *t = hinge ? hinge + 7 * (terms * (j * s->n_d + k)) : NULL;
        int far = 0;
        f = pair_terms(wk, j, k, f, g, h, t, gx, screen ? &far : NULL);
        if (screen && far < 2) wk->wide[wk->n_wide++] = j * s->n_d + k;
        if (screen && !far) wk->cand[wk->n_cand++] = j * s->n_d + k;
      }
    }
  }
  if (g) /* J^T J is symmetric: its lower triangle is the upper one's (the same products) */
    for (int i = 1; i < NU; i++)
      for (int j = 0; j < i; j++) h[i * NU + j] = h[j * NU + i];
  return f;
}

/* The cost at u (assemble), from the prediction at u: computed unless pos and att (and, for
   g, their derivatives) already hold it. The solves come back to the same move (the multiplier
   updates' check at a solve's end, the next solve's start, the cost without the multipliers'
   shifts), and both generated functions give the same positions and attitudes to the bit. */
static double evaluate(mjd_work *wk, const double *u, double *g, double *h, double *hinge) {
  const int need = g ? 2 : 1;
  if (wk->predicted < need || memcmp(wk->predicted_at, u, sizeof wk->predicted_at)) {
    wk->arg[0] = wk->a->x0;
    wk->arg[1] = u;
    wk->res[0] = wk->pos;
    if (g) {
      wk->res[1] = wk->dpos;
      wk->res[2] = wk->att;
      wk->res[3] = wk->datt;
      mjd_pred_sens(wk->arg, wk->res, wk->iw, wk->w, 0);
    } else {
      wk->res[1] = wk->att;
      mjd_pred(wk->arg, wk->res, wk->iw, wk->w, 0);
    }
    wk->predicted = need;
    memcpy(wk->predicted_at, u, sizeof wk->predicted_at);
  }
  return assemble(wk, u, g, h, hinge);
}

static void clip(const double *x, const double *lb, const double *ub, double *out) {
  for (int i = 0; i < NU; i++) out[i] = x[i] < lb[i] ? lb[i] : (x[i] > ub[i] ? ub[i] : x[i]);
}

/* max_i |x_i - clip(x_i - g_i)|: the projected gradient's size, the stopping test's. */
static double projected_gradient(const double *x, const double *g, const double *lb,
                                 const double *ub) {
  double proj = 0.0;
  for (int i = 0; i < NU; i++) {
    double t = x[i] - g[i];
    t = t < lb[i] ? lb[i] : (t > ub[i] ? ub[i] : t);
    proj = fmax(proj, fabs(x[i] - t));
  }
  return proj;
}

/* Backtracking (Armijo) along the projection arc; 1 and (xn, fn, gn, hn) on success. */
static int line_search(mjd_work *wk, const double *x, double f, const double *g,
                       const double *dir, double min_step, double *xn, double *fn, double *gn,
                       double *hn) {
  const mjd_settings *s = wk->s;
  double trial[NU];
  for (double step = 1.0; step >= min_step; step *= 0.5) {
    for (int i = 0; i < NU; i++) trial[i] = x[i] + step * dir[i];
    clip(trial, wk->a->lb, wk->a->ub, xn);
    /* the full step is evaluated with its derivatives, which the next iteration needs where
       it is accepted, unless the agent's last full step was rejected; a shorter step gets
       them once accepted (docs/performance.md: the same results either way) */
    const int full = step == 1.0 && !wk->full_rejected;
    const double ft = full ? evaluate(wk, xn, gn, hn, NULL) : evaluate(wk, xn, NULL, NULL, NULL);
    double slope = 0.0;
    for (int i = 0; i < NU; i++) slope += g[i] * (xn[i] - x[i]);
    const int accepted = ft < f && ft <= f + 2.0 * s->armijo * slope;
    if (step == 1.0) wk->full_rejected = !accepted;
    if (accepted) {
      *fn = full ? ft : evaluate(wk, xn, gn, hn, NULL);
      return 1;
    }
  }
  return 0;
}

/* Moves the iterate (x, f, g, h) to the accepted point (xn, fn, gn, hn); 1 where the step
   or the decrease it made is within the stopping tests (TOL, FTOL): converged. */
static int take_step(const mjd_settings *s, double *x, double *f, double *g, double *h,
                     const double *xn, double fn, const double *gn, const double *hn) {
  double moved = 0.0;
  for (int i = 0; i < NU; i++) moved = fmax(moved, fabs(xn[i] - x[i]));
  const double decrease = *f - fn;
  memcpy(x, xn, NU * sizeof(double));
  memcpy(g, gn, NU * sizeof(double));
  memcpy(h, hn, NU * NU * sizeof(double));
  *f = fn;
  return moved <= s->tol || decrease <= s->ftol * fmax(1.0, *f);
}

/* Solves h[free, free] z = -g[free] by Cholesky (h is J^T J plus a regularised diagonal). */
static int newton_step(const double *h, const double *g, const int *free_, double *out) {
  int idx[NU], m = 0;
  double l[NU * NU], z[NU];
  for (int i = 0; i < NU; i++) {
    out[i] = 0.0;
    if (free_[i]) idx[m++] = i;
  }
  for (int i = 0; i < m; i++) {
    for (int j = 0; j <= i; j++) {
      double v = h[idx[i] * NU + idx[j]];
      for (int k = 0; k < j; k++) v -= l[i * NU + k] * l[j * NU + k];
      if (i == j) {
        if (v <= 0.0) return 0;
        l[i * NU + i] = sqrt(v);
      } else {
        l[i * NU + j] = v / l[j * NU + j];
      }
    }
  }
  for (int i = 0; i < m; i++) {
    double v = -g[idx[i]];
    for (int k = 0; k < i; k++) v -= l[i * NU + k] * z[k];
    z[i] = v / l[i * NU + i];
  }
  for (int i = m - 1; i >= 0; i--) {
    double v = z[i];
    for (int k = i + 1; k < m; k++) v -= l[k * NU + i] * z[k];
    z[i] = v / l[i * NU + i];
  }
  for (int i = 0; i < m; i++) out[idx[i]] = z[i];
  return 1;
}

/* Whether |delta_i| <= reach for every i. */
static int within_reach(const double *delta, double reach) {
  for (int i = 0; i < NU; i++)
    if (!(fabs(delta[i]) <= reach)) return 0;
  return 1;
}

/* The Gauss-Newton model of the finishing stage at x + delta: the smooth terms' quadratic
   f_s + 2 g_s.delta + delta' h_s delta plus every collision term as max(0, a + b.delta)^2
   (those of terms, nt of them, or with terms NULL the first nt). */
static double model(const double *fs_gs_hs, const double *hinge, const int *terms, int nt,
                    const double *delta) {
  const double *gs = fs_gs_hs + 1, *hs = fs_gs_hs + 1 + NU;
  double m = fs_gs_hs[0];
  for (int i = 0; i < NU; i++) {
    m += 2.0 * gs[i] * delta[i];
    for (int k = 0; k < NU; k++) m += delta[i] * hs[i * NU + k] * delta[k];
  }
  for (int q = 0; q < nt; q++) {
    const int j = terms ? terms[q] : q;
    double v = hinge[7 * j];
    for (int i = 0; i < NU; i++) v += hinge[7 * j + 1 + i] * delta[i];
    if (v > 0.0) m += v * v;
  }
  return m;
}

/* The finishing stage (C only): where Gauss-Newton stopped unconverged, a collision term was
   about to switch on, which its model cannot see (the term and its Jacobian are zero). This
   stage keeps every collision term in the model as max(0, a + b delta)^2, so the model is a
   convex piecewise quadratic; its minimiser over the free variables is found by semismooth
   Newton steps with backtracking on the model, and the true cost is then searched along the
   projection arc as before. The cost is C^1, so it stops on the projected gradient, or where
   the model promises less than FTOL of the cost (rounding). 1 when converged. */
static int finish(mjd_work *wk, double *x, int *iterations, double *cost) {
  const mjd_settings *s = wk->s;
  const double *lb = wk->a->lb, *ub = wk->a->ub;
  const int nt = wk->a->n_others * s->n_d * (s->half_plane ? 2 : 1);
  double quad[1 + NU + NU * NU], g[NU], h[NU * NU], gm[NU], delta[NU], dn[NU], xn[NU];
  double trial[NU];
  double *gs = quad + 1, *hs = quad + 1 + NU;
  int free_[NU], ok = 0;
  double *hinge = malloc((size_t)(7 * nt + 1) * sizeof(double));
  int *near = malloc((size_t)(nt + 1) * sizeof(int));
  if (!hinge || !near) {
    free(hinge);
    free(near);
    return 0;
  }
  /* The terms a step of the model within reach (|delta|_inf <= reach, the move box's widest
     side) can switch on: a + |b|_1 reach > 0, less a margin for the rounding of a + b'delta.
     The others stay zero there and are left out of the model; a step beyond reach takes them
     all (the same numbers either way). */
  double reach = 0.0;
  for (int i = 0; i < NU; i++) reach = fmax(reach, ub[i] - lb[i]);
  int n_near = 0;
  double f = evaluate(wk, x, gs, hs, hinge);
  for (int it = 0; it < s->finish_max_iter; it++) {
    (*iterations)++;
    n_near = 0;
    for (int j = 0; j < nt; j++) {
      double b1 = 0.0;
      for (int i = 0; i < NU; i++) b1 += fabs(hinge[7 * j + 1 + i]);
      const double a = hinge[7 * j], top = a + b1 * reach;
      if (top > -1e-9 * (fabs(a) + b1 * reach)) near[n_near++] = j;
    }
    quad[0] = f;
    memcpy(g, gs, NU * sizeof(double));
    for (int q = 0; q < n_near; q++) {
      const int j = near[q];
      const double a = hinge[7 * j];
      if (a > 0.0) {
        quad[0] -= a * a;
        for (int i = 0; i < NU; i++) g[i] += a * hinge[7 * j + 1 + i];
      }
    }
    const double proj = projected_gradient(x, g, lb, ub);
    for (int i = 0; i < NU; i++)
      free_[i] = !((x[i] <= lb[i] && g[i] > 0) || (x[i] >= ub[i] && g[i] < 0));
    if (proj <= s->tol * fmax(1.0, f)) {
      ok = 1;
      break;
    }
    /* Minimise the model over the free variables: semismooth Newton with backtracking. */
    memset(delta, 0, sizeof delta);
    double m = f;
    for (int round = 0; round < 20; round++) {
      memcpy(h, hs, sizeof h);
      for (int i = 0; i < NU; i++) gm[i] = gs[i];
      for (int i = 0; i < NU; i++)
        for (int k = 0; k < NU; k++) gm[i] += hs[i * NU + k] * delta[k];
      const int within = within_reach(delta, reach);
      for (int q = 0; q < (within ? n_near : nt); q++) {
        const double *t = hinge + 7 * (within ? near[q] : q);
        double v = t[0];
        for (int i = 0; i < NU; i++) v += t[1 + i] * delta[i];
        if (v <= 0.0) continue;
        for (int i = 0; i < NU; i++) {
          gm[i] += v * t[1 + i];
          for (int k = 0; k < NU; k++) h[i * NU + k] += t[1 + i] * t[1 + k];
        }
      }
      double diag = 0.0, slope = 0.0;
      for (int i = 0; i < NU; i++) diag = fmax(diag, h[i * NU + i]);
      for (int i = 0; i < NU; i++) h[i * NU + i] += s->regularisation * fmax(1.0, diag);
      if (!newton_step(h, gm, free_, dn)) break;
      for (int i = 0; i < NU; i++) slope += 2.0 * gm[i] * dn[i];
      if (-slope <= s->ftol * fmax(1.0, f)) break; /* the model is minimised */
      int moved = 0;
      for (double step = 1.0; step >= s->cauchy_min_step; step *= 0.5) {
        for (int i = 0; i < NU; i++) trial[i] = delta[i] + step * dn[i];
        const int close = within_reach(trial, reach);
        const double mt = model(quad, hinge, close ? near : NULL, close ? n_near : nt, trial);
        if (mt <= m + s->armijo * step * slope) {
          memcpy(delta, trial, sizeof trial);
          m = mt;
          moved = 1;
          break;
        }
      }
      if (!moved) break;
    }
    double promised = 0.0;
    for (int i = 0; i < NU; i++) promised -= g[i] * delta[i];
    if (promised <= s->ftol * fmax(1.0, f)) { /* nothing left to gain: rounding */
      ok = 1;
      break;
    }
    int found = 0;
    for (double step = 1.0; step >= s->cauchy_min_step && !found; step *= 0.5) {
      for (int i = 0; i < NU; i++) trial[i] = x[i] + step * delta[i];
      clip(trial, lb, ub, xn);
      const double ft = evaluate(wk, xn, NULL, NULL, NULL);
      double slope = 0.0;
      for (int i = 0; i < NU; i++) slope += g[i] * (xn[i] - x[i]);
      found = ft < f && ft <= f + 2.0 * s->armijo * slope;
    }
    if (!found) break; /* no descent: left to the reference solver */
    double moved = 0.0;
    for (int i = 0; i < NU; i++) moved = fmax(moved, fabs(xn[i] - x[i]));
    memcpy(x, xn, sizeof xn);
    f = evaluate(wk, x, gs, hs, hinge);
    if (moved <= s->tol) {
      ok = 1;
      break;
    }
  }
  *cost = f;
  free(hinge);
  free(near);
  return ok;
}

/* The step d minimising g'd + d'h d / 2 subject to lb <= x + d <= ub (x within them): a
   primal active-set method from d = 0 with the bounds that x holds and g presses on held, each
   round the minimiser on the free variables cut at the first bound it crosses (that bound then
   held), or, where none is crossed, the held bound whose multiplier has the wrong sign let go.
   1 when d solves it; 0 where h does not factorise on a round's free variables (the model is
   not convex there) or the rounds run out. */
static int box_step(const double *h, const double *g, const double *x, const double *lb,
                    const double *ub, double *d) {
  int held[NU], free_[NU]; /* held: -1 at lb, 1 at ub, 0 free */
  double rhs[NU], z[NU];
  for (int i = 0; i < NU; i++) {
    d[i] = 0.0;
    held[i] = (x[i] <= lb[i] && g[i] > 0.0) ? -1 : ((x[i] >= ub[i] && g[i] < 0.0) ? 1 : 0);
  }
  for (int round = 0; round < 8 * NU; round++) {
    for (int i = 0; i < NU; i++) {
      free_[i] = held[i] == 0;
      rhs[i] = g[i];
      for (int j = 0; j < NU; j++)
        if (held[j]) rhs[i] += h[i * NU + j] * d[j];
    }
    if (!newton_step(h, rhs, free_, z)) return 0;
    double alpha = 1.0;
    int blocking = -1;
    for (int i = 0; i < NU; i++) {
      if (!free_[i]) continue;
      const double p = z[i] - d[i], to = x[i] + z[i];
      if (to < lb[i] && p < 0.0) {
        const double a = (lb[i] - x[i] - d[i]) / p;
        if (a < alpha) alpha = a, blocking = i;
      } else if (to > ub[i] && p > 0.0) {
        const double a = (ub[i] - x[i] - d[i]) / p;
        if (a < alpha) alpha = a, blocking = i;
      }
    }
    for (int i = 0; i < NU; i++)
      if (free_[i]) d[i] += (alpha < 0.0 ? 0.0 : alpha) * (z[i] - d[i]);
    if (blocking >= 0) {
      held[blocking] = x[blocking] + z[blocking] < lb[blocking] ? -1 : 1;
      d[blocking] = (held[blocking] < 0 ? lb[blocking] : ub[blocking]) - x[blocking];
      continue;
    }
    /* The minimiser on the free variables: let go of the held bound whose multiplier is
       most wrong (the model's gradient pointing into the box), or stop. */
    int release = -1;
    double worst = 0.0;
    for (int i = 0; i < NU; i++) {
      if (!held[i]) continue;
      double q = g[i];
      for (int j = 0; j < NU; j++) q += h[i * NU + j] * d[j];
      const double wrong = held[i] < 0 ? -q : q; /* > 0: the model descends into the box */
      if (wrong > worst) worst = wrong, release = i;
    }
    if (release < 0) return 1;
    held[release] = 0;
  }
  return 0;
}

/* The second-order stage (C only): where the finishing stage stops unconverged, Newton steps
   on the cost itself, with J^T J plus sum_i r_i d2r_i/du2: for the residuals of the predicted
   positions and attitudes y(u), sum_m (J^T r in y)_m d2y_m/du2 (wk->gx, kept by evaluate) from
   the prediction's second derivatives (mjd_pred_hess); a collision term's own curvature in the
   position, -sqrt(w_ij) r (I - e e') / d, negative semi-definite, is left out. The step
   minimises that quadratic model within the move box (box_step), a multiple of the identity
   added to the Hessian until the model is convex where it needs to be; Armijo backtracking
   along it; the stopping tests of Gauss-Newton, the finishing stage's where the step promises
   less than FTOL of the cost, and convergence where no step length descends and the step
   promises less than 16 rounding units of the cost (no decrease could show). Traced on the
   solves the finishing stage left to IPOPT: Gauss-Newton, blind to the curvature the attitude
   adds to the prediction, steps to and fro across the minimum where the tracking residuals are
   large; these steps converge there in a few iterations. 1 when converged. */
static int second_order(mjd_work *wk, double *x, int *iterations, double *cost) {
  const mjd_settings *s = wk->s;
  const double *lb = wk->a->lb, *ub = wk->a->ub;
  double g[NU], h[NU * NU], hs[NU * NU], s2[NU * NU], dir[NU], xn[NU], gn[NU], hn[NU * NU];
  int ok = 0;
  wk->gx = wk->gbuf;
  double f = evaluate(wk, x, g, h, NULL);
  for (int it = 0; it < s->second_max_iter; it++) {
    (*iterations)++;
    const double proj = projected_gradient(x, g, lb, ub);
    double diag = 0.0;
    if (proj <= s->tol * fmax(1.0, f)) {
      ok = 1;
      break;
    }
    const double *arg[3] = {wk->a->x0, x, wk->gx};
    double *res[1] = {s2};
    mjd_pred_hess(arg, res, wk->iw, wk->w, 0);
    for (int i = 0; i < NU * NU; i++) s2[i] += h[i];
    for (int i = 0; i < NU; i++) diag = fmax(diag, fabs(s2[i * NU + i]));
    const double first = s->regularisation * fmax(1.0, diag), top = 1e3 * fmax(1.0, diag);
    int factored = 0, tries = 0;
    for (double shift = first; shift <= top && !factored; shift *= 100.0) {
      memcpy(hs, s2, sizeof hs);
      for (int i = 0; i < NU; i++) hs[i * NU + i] += shift;
      factored = box_step(hs, g, x, lb, ub, dir);
      tries++;
    }
    if (!factored) break;
    /* The rounding exits below hold only for the Newton step itself: a step shortened by a
       larger shift promises little without the point being stationary. */
    const int newton = tries == 1;
    double promised = 0.0;
    for (int i = 0; i < NU; i++) promised -= g[i] * dir[i];
    if (promised <= s->ftol * fmax(1.0, f)) { /* nothing left to gain: rounding */
      ok = newton;
      break;
    }
    double fn;
    if (!line_search(wk, x, f, g, dir, s->cauchy_min_step, xn, &fn, gn, hn)) {
      /* converged where the step promises less than the cost's rounding shows */
      ok = newton && promised <= 16.0 * DBL_EPSILON * fmax(1.0, f);
      break;
    }
    if (take_step(s, x, &f, g, h, xn, fn, gn, hn)) {
      ok = 1;
      break;
    }
  }
  wk->gx = NULL;
  *cost = f;
  return ok;
}

static void solve_inner(mjd_work *wk, const double *guess, double *x, int *success,
                        int *iterations, double *cost) {
  const mjd_settings *s = wk->s;
  const double *lb = wk->a->lb, *ub = wk->a->ub;
  double g[NU], h[NU * NU], xn[NU], gn[NU], hn[NU * NU], dir[NU], fn;
  int free_[NU], it = 0, cauchy_steps = 0, ok = 0;
  clip(guess, lb, ub, x);
  double f = evaluate(wk, x, g, h, NULL);
  while (it < s->max_iter) {
    it++;
    const double proj = projected_gradient(x, g, lb, ub);
    double diag = 0.0;
    if (proj <= s->tol * fmax(1.0, f)) {
      ok = 1;
      break;
    }
    for (int i = 0; i < NU; i++) {
      free_[i] = !((x[i] <= lb[i] && g[i] > 0) || (x[i] >= ub[i] && g[i] < 0));
      diag = fmax(diag, h[i * NU + i]);
    }
    for (int i = 0; i < NU; i++) h[i * NU + i] += s->regularisation * fmax(1.0, diag);
    int found = newton_step(h, g, free_, dir) &&
                line_search(wk, x, f, g, dir, s->newton_min_step, xn, &fn, gn, hn);
    cauchy_steps = found ? 0 : cauchy_steps + 1;
    if (cauchy_steps > s->max_cauchy_steps) break; /* crawling along a kink: unconverged */
    if (!found) {
      double dd = 0.0, curvature = 0.0;
      for (int i = 0; i < NU; i++) {
        dir[i] = free_[i] ? -g[i] : 0.0;
        dd += dir[i] * dir[i];
      }
      for (int i = 0; i < NU; i++)
        for (int j = 0; j < NU; j++) curvature += dir[i] * h[i * NU + j] * dir[j];
      const double t = curvature > 0.0 ? dd / curvature : 1.0;
      for (int i = 0; i < NU; i++) dir[i] *= t;
      found = line_search(wk, x, f, g, dir, s->cauchy_min_step, xn, &fn, gn, hn);
    }
    if (!found) { /* no descent along either direction: a kink at a minimum */
      ok = 1;
      break;
    }
    if (take_step(s, x, &f, g, h, xn, fn, gn, hn)) {
      ok = 1;
      break;
    }
  }
  *iterations = it;
  *cost = f;
  if (!ok && s->finish_max_iter > 0) ok = finish(wk, x, iterations, cost);
  if (!ok && s->second_max_iter > 0) ok = second_order(wk, x, iterations, cost);
  *success = ok;
}

/* One agent's solve. Without half-plane constraints, solve_inner. With them, the
   augmented-Lagrangian loop: solve with the hinges shifted by mu = lambda / (2 w_ij), then
   lambda <- min(w_slack, max(0, lambda - 2 w_ij c)), c = n'X_k - b, until every multiplier
   moves by less than 2 w_ij sep_tol (then min(c, mu) is within sep_tol: feasible and
   complementary, or held at the price w_slack where the constraints cannot be met), or for
   al_max_iter updates: a solve whose inner problems all converged is returned as converged,
   with *violation, the largest constraint violation at x [m], saying whether the slack was
   used (the caller counts it as relaxed). */
static void solve_one(mjd_work *wk, mjd_agent *a, const double *guess, double *x, int *success,
                      int *iterations, double *cost, double *violation) {
  const mjd_settings *s = wk->s;
  const int nt = a->n_others * s->n_d;
  *violation = 0.0;
  wk->n_cand = -1; /* another agent: no list yet, and no prediction */
  wk->predicted = 0;
  wk->full_rejected = 0;
  if (nt > wk->cand_cap) { /* without the room, no screening: every term is evaluated */
    free(wk->cand);
    wk->cand = malloc((size_t)(2 * nt) * sizeof(int));
    wk->wide = wk->cand ? wk->cand + nt : NULL;
    wk->cand_cap = wk->cand ? nt : 0;
  }
  if (!s->half_plane || nt == 0) {
    a->mu = NULL;
    solve_inner(wk, guess, x, success, iterations, cost);
    return;
  }
  double *lam = calloc((size_t)(2 * nt), sizeof(double));
  double start[NU];
  if (!lam) {
    *success = 0;
    *iterations = 0;
    *cost = NAN;
    return;
  }
  double *mu = lam + nt;
  const double two_rho = 2.0 * s->sqrt_rho * s->sqrt_rho;
  a->mu = mu;
  memcpy(start, guess, sizeof start);
  int total = 0, ok = 0;
  for (int outer = 0; outer < s->al_max_iter; outer++) {
    int it = 0, inner_ok = 0;
    for (int t = 0; t < nt; t++) mu[t] = lam[t] / two_rho;
    solve_inner(wk, start, x, &inner_ok, &it, cost);
    total += it;
    ok = inner_ok;
    if (!inner_ok) break; /* left to the reference solver */
    evaluate(wk, x, NULL, NULL, NULL);
    double moved = 0.0, worst = 0.0;
    for (int j = 0; j < a->n_others; j++) {
      for (int k = 0; k < s->n_d; k++) {
        const double *o = a->others + ROW * (j * s->n_d + k);
        const double c = o[3] * wk->pos[3 * k] + o[4] * wk->pos[3 * k + 1] +
                         o[5] * wk->pos[3 * k + 2] - o[6];
        const int t = j * s->n_d + k;
        double next = lam[t] - two_rho * c;
        next = next < 0.0 ? 0.0 : (next > s->w_slack ? s->w_slack : next);
        moved = fmax(moved, fabs(next - lam[t]));
        worst = fmax(worst, -c);
        lam[t] = next;
      }
    }
    *violation = worst;
    /* The screened lists hold on where the positions are within screen_radius of where they
       were listed: a term either list leaves out is zero there, so c > 0 and its multiplier
       can only fall (mu with it), which keeps the term zero (the rounding of b + mu - n'X is
       monotone in mu). Further out, the next solve lists anew. */
    if (screened(wk) != 1) wk->n_cand = -1;
    memcpy(start, x, sizeof start);
    if (moved <= two_rho * s->sep_tol) break;
  }
  if (ok) { /* the cost of the problem itself: without the multipliers' shifts */
    for (int t = 0; t < nt; t++) mu[t] = 0.0;
    *cost = evaluate(wk, x, NULL, NULL, NULL);
  }
  a->mu = NULL;
  free(lam);
  *iterations = total;
  *success = ok;
}

static int work_init(mjd_work *wk, const mjd_settings *s) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, a2, r2, iw2, w2;
  wk->predicted = 0;
  wk->full_rejected = 0;
  mjd_pred_sens_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  mjd_pred_work(&a2, &r2, &iw2, &w2);
  if (iw2 > sz_iw) sz_iw = iw2;
  if (w2 > sz_w) sz_w = w2;
  mjd_pred_hess_work(&a2, &r2, &iw2, &w2);
  if (iw2 > sz_iw) sz_iw = iw2;
  if (w2 > sz_w) sz_w = w2;
  wk->s = s;
  wk->iw = malloc((size_t)(sz_iw + 1) * sizeof(casadi_int));
  wk->w = malloc((size_t)(sz_w + 1) * sizeof(double));
  wk->pos = malloc((size_t)(3 * s->horizon) * sizeof(double));
  wk->dpos = malloc((size_t)(3 * s->horizon * NU) * sizeof(double));
  wk->att = malloc((size_t)(2 * s->horizon) * sizeof(double));
  wk->datt = malloc((size_t)(2 * s->horizon * NU) * sizeof(double));
  wk->gx = NULL;
  wk->gbuf = malloc((size_t)(5 * s->horizon) * sizeof(double));
  wk->ref = malloc((size_t)(3 * s->horizon) * sizeof(double));
  wk->cand = wk->wide = NULL;
  wk->n_cand = wk->n_wide = -1;
  wk->cand_cap = 0;
  return wk->iw && wk->w && wk->pos && wk->dpos && wk->att && wk->datt && wk->gbuf && wk->ref;
}

static void work_free(mjd_work *wk) {
  free(wk->iw);
  free(wk->w);
  free(wk->pos);
  free(wk->dpos);
  free(wk->att);
  free(wk->datt);
  free(wk->gbuf);
  free(wk->ref);
  free(wk->cand);
}

/* Solves n agents' problems. Per agent i: x0, u_prev, lb, ub, guess (6 each), goal (3), its
   neighbours' rows others[offsets[i] .. offsets[i+1]) of (N_D, ROW) positions and planes.
   sqrt_wr (n,): each agent's sqrt(w_R,i). Writes the solution x (6), success, iterations,
   cost, the largest half-plane violation [m]
   and the solve's wall time [s]. Returns 0, or -1 when memory ran out. */
int mjd_solve(int n, const mjd_settings *s, const double *x0, const double *goal,
              const double *u_prev, const double *lb, const double *ub, const double *guess,
              const double *sqrt_wr, const int *offsets, const double *others, double *x,
              int *success, int *iterations, double *cost, double *violation, double *time_s,
              int threads) {
  int failed = 0;
#pragma omp parallel num_threads(threads) if (threads > 1 && n > 1)
  {
    mjd_work wk;
    const int ready = work_init(&wk, s);
    if (!ready) {
#pragma omp atomic write
      failed = 1;
    }
    /* Every thread of the team reaches the loop (OpenMP's rule for a shared loop); one
       without its work space solves nothing, and the call fails. */
#pragma omp for schedule(dynamic, 1)
    for (int i = 0; i < n; i++) {
      if (!ready) {
        success[i] = 0;
        continue;
      }
      const double t0 = now_s();
      mjd_agent a = {x0 + NU * i, goal + 3 * i, u_prev + NU * i, lb + NU * i, ub + NU * i,
                     others + ROW * (size_t)s->n_d * offsets[i], offsets[i + 1] - offsets[i],
                     NULL, sqrt_wr[i]};
      wk.a = &a;
      solve_one(&wk, &a, guess + NU * i, x + NU * i, success + i, iterations + i, cost + i,
                violation + i);
      time_s[i] = now_s() - t0;
    }
    work_free(&wk);
  }
  return failed ? -1 : 0;
}

/* Positions (n, H, 3) predicted for n agents under their held moves (n, 6). */
int mjd_predict(int n, int horizon, const double *x0, const double *u, double *pos) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  mjd_pred_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  casadi_int *iw = malloc((size_t)(sz_iw + 1) * sizeof(casadi_int));
  double *w = malloc((size_t)(sz_w + 1) * sizeof(double));
  if (!iw || !w) {
    free(iw);
    free(w);
    return -1;
  }
  for (int i = 0; i < n; i++) {
    const double *arg[2] = {x0 + NU * i, u + NU * i};
    double *res[2] = {pos + 3 * (size_t)horizon * i, NULL};
    mjd_pred(arg, res, iw, w, 0);
  }
  free(iw);
  free(w);
  return 0;
}
