/* The centralized problem, its derivatives and its interior-point solve, assembled from
   per-agent compiled pieces (controllers/team_problem.py documents the problem).

   Compiled at run time by controllers/native.py after three CasADi-generated functions of one
   agent's prediction (from controllers.mpc.formulation.predict, so the model is written once):

     tp_pos (x0, u)      -> p                  positions X_1..X_H, (3H,)
     tp_sens(x0, u)      -> p, dp/du           and their Jacobian, (3H, nm) column-major
     tp_hmu (x0, u, mu)  -> d^2 (mu^T p)/du^2  the Hessian of a weighted sum, (nm, nm)

   The terms (agent i, its inputs u_i of nm = 6 N_c values, pairs q = (i, j), i < j):

     f_T    = sum_i sum_{k < N_p} sum_c w_c (p_ikc - x_d,ic)^2              tracking (eq. 12)
     c_qk   = ||p_ik - p_jk - s_q||^2 - D_eff^2,  k < N_D                    collisions (eq. 13)

   and the Hessian of lam_f f_T + sum lam_qk c_qk. Every second derivative is one tp_hmu per
   agent (its weights mu gather the tracking residuals and the collision multipliers) plus
   products J^T J, so the cost grows with n and the pairs, never with the pairs' second
   derivatives. The smoothness term w_u sum_j ||u_ij - u_ij-1||^2 (u_i,-1 the last applied
   input) and the rate rows du -+ (u_ij - u_ij-1) >= 0 (j >= 1) are added here too; the rows
   of c are the rate rows (all "-" rows, then all "+" rows, each UAV-major), then the collisions
   (pair-major, k = 1..N_D).

   Layouts: x = u (n, nm), x0 (n, 6), goal (n, 3), s (P, 3), u_prev (n, 6), du (6,),
   pos (n, 3H), jac (n, nm, 3H) (each agent's Jacobian column-major), H (n nm, n nm) dense
   row-major. The solver's A holds each row's nonzeros (interior_point.c): a rate row's two
   (u_ij-1, u_ij), a collision row's 2 nm (u_i, then u_j); mjd_team_values returns it dense
   (m, n nm). dims = {n, nm, H, N_p, N_D, P}; consts = {w_x, w_y, w_z, D_eff^2, w_u}. */

#include <stdlib.h>
#include <string.h>
#ifdef _OPENMP
#include <omp.h>
#define MAX_THREADS omp_get_max_threads()
#else
#define MAX_THREADS 1
#endif

/* Agents from which a Hessian's second derivatives run on several threads. */
#define PARALLEL_MIN_AGENTS 12

typedef int (*tp_work_fn)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);
typedef int (*tp_eval_fn)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);

static int run_batch(tp_work_fn work, tp_eval_fn eval, int n, int n_in, const double **in,
                     const int *in_size, int n_out, double **out, const int *out_size,
                     int threads) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  int failed = 0;
#pragma omp parallel num_threads(threads < n ? threads : n) if (threads > 1 && n > 1)
  {
    const casadi_real **arg = malloc((size_t)(sz_arg + 1) * sizeof(casadi_real *));
    casadi_real **res = malloc((size_t)(sz_res + 1) * sizeof(casadi_real *));
    casadi_int *iw = malloc((size_t)(sz_iw + 1) * sizeof(casadi_int));
    casadi_real *w = malloc((size_t)(sz_w + 1) * sizeof(casadi_real));
    const int ready = arg && res && iw && w;
#pragma omp for schedule(static)
    for (int i = 0; i < n; ++i) {
      if (!ready) {
#pragma omp atomic write
        failed = 1;
        continue;
      }
      for (int a = 0; a < n_in; ++a) arg[a] = in[a] + (size_t)i * in_size[a];
      for (int r = 0; r < n_out; ++r) res[r] = out[r] + (size_t)i * out_size[r];
      if (eval(arg, res, iw, w, 0)) {
#pragma omp atomic write
        failed = 1;
      }
    }
    free(arg);
    free(res);
    free(iw);
    free(w);
  }
  return failed;
}

/* pos (and jac if not NULL) of all n agents. */
static int predict(int n, int nm, int h3, const double *x0, const double *u, double *pos,
                   double *jac) {
  const double *in[2] = {x0, u};
  const int in_size[2] = {6, nm};
  if (!jac) {
    double *out[1] = {pos};
    const int out_size[1] = {h3};
    return run_batch(tp_pos_work, tp_pos, n, 2, in, in_size, 1, out, out_size, 1);
  }
  double *out[2] = {pos, jac};
  const int out_size[2] = {h3, h3 * nm};
  return run_batch(tp_sens_work, tp_sens, n, 2, in, in_size, 2, out, out_size, 1);
}

/* d = p_ik - p_jk - s_q (3,) */
static void offset(const double *pos, int h3, int i, int j, int k, const double *s, double *d) {
  for (int c = 0; c < 3; ++c) d[c] = pos[i * h3 + 3 * k + c] - pos[j * h3 + 3 * k + c] - s[c];
}

/* f_T and the collision values c (P N_D,) at u; with jac != NULL also the gradient of f_T
   (n nm,) and the collisions' Jacobian A, each row's nonzeros (P N_D, 2 nm): d c / d u_i,
   then d c / d u_j. pos (and jac) are outputs too, for collision_hessian at the same u. */
static int collision_terms(const int *dims, const double *consts, const int *pi, const int *pj,
                 const double *x0, const double *goal, const double *s, const double *u,
                 double *pos, double *jac, double *f, double *grad, double *c, double *A) {
  const int n = dims[0], nm = dims[1], h3 = 3 * dims[2], N_p = dims[3], N_D = dims[4];
  const int P = dims[5], nx = n * nm;
  if (predict(n, nm, h3, x0, u, pos, jac)) return 1;
  double total = 0.0;
  if (jac) memset(grad, 0, (size_t)nx * sizeof(double));
  for (int i = 0; i < n; ++i) {
    const double *Ji = jac ? jac + (size_t)i * nm * h3 : NULL;
    for (int k = 0; k < N_p; ++k) {
      for (int cc = 0; cc < 3; ++cc) {
        const int r = 3 * k + cc;
        const double e = pos[i * h3 + r] - goal[3 * i + cc];
        total += consts[cc] * e * e;
        if (Ji) {
          const double g = 2.0 * consts[cc] * e;
          for (int m = 0; m < nm; ++m) grad[i * nm + m] += g * Ji[m * h3 + r];
        }
      }
    }
  }
  *f = total;
  for (int q = 0; q < P; ++q) {
    const int i = pi[q], j = pj[q];
    for (int k = 0; k < N_D; ++k) {
      double d[3];
      offset(pos, h3, i, j, k, s + 3 * q, d);
      const int row = q * N_D + k;
      c[row] = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] - consts[3];
      if (!jac) continue;
      const double *Ji = jac + (size_t)i * nm * h3, *Jj = jac + (size_t)j * nm * h3;
      double *a = A + (size_t)row * 2 * nm;
      for (int m = 0; m < nm; ++m) {
        double gi = 0.0, gj = 0.0;
        for (int cc = 0; cc < 3; ++cc) {
          gi += d[cc] * Ji[m * h3 + 3 * k + cc];
          gj += d[cc] * Jj[m * h3 + 3 * k + cc];
        }
        a[m] = 2.0 * gi;
        a[nm + m] = -2.0 * gj;
      }
    }
  }
  return 0;
}

/* out (nm, nm) += scale * sum_{rows r in [r0, r1)} wt[r - r0] J[:, r] J[:, r]^T-style products:
   out[m][l] += scale * sum_r wt_r Ja[m, r] Jb[l, r] (Ja, Jb column-major (3H, nm)). */
static void add_jtj(double *out, int stride, int nm, int h3, const double *Ja, const double *Jb,
                    int r0, int r1, const double *wt, double scale) {
  for (int m = 0; m < nm; ++m)
    for (int l = 0; l < nm; ++l) {
      double acc = 0.0;
      for (int r = r0; r < r1; ++r) acc += wt[r - r0] * Ja[m * h3 + r] * Jb[l * h3 + r];
      out[(size_t)m * stride + l] += scale * acc;
    }
}

/* H (n nm, n nm) = Hessian of lam_f f_T + sum lam_qk c_qk at the u of the last collision_terms
   with derivatives (pos, jac its outputs). With gauss_newton != 0 its Gauss-Newton model
   instead, lam_f sum_i J_i^T 2 W J_i: the second derivatives of the positions (tp_hmu) and the
   collision terms left out. For multipliers of c >= 0 (lam <= 0) the collision terms' J^T J
   part, 2 lam_qk (J_ik - J_jk)^T (J_ik - J_jk), is negative semi-definite, so the model is
   positive semi-definite where the exact Hessian is not. */
static int collision_hessian(const int *dims, const double *consts, const int *pi, const int *pj,
                    const double *x0, const double *goal, const double *s, const double *u,
                    const double *pos, const double *jac, double lam_f, const double *lam,
                    int gauss_newton, double *H) {
  const int n = dims[0], nm = dims[1], H_ = dims[2], h3 = 3 * H_, N_p = dims[3];
  const int N_D = dims[4], P = dims[5], nx = n * nm;
  double *mu = calloc((size_t)n * h3, sizeof(double));
  double *second = malloc((size_t)n * nm * nm * sizeof(double));
  /* wt: each agent's weights on its rows of J^T J (tracking, and the collision terms of all
     its pairs: one product per agent, not per pair); wq: one pair's. */
  double *wt = calloc((size_t)n * h3, sizeof(double));
  double *wq = malloc((size_t)h3 * sizeof(double));
  if (!mu || !second || !wt || !wq) {
    free(mu);
    free(second);
    free(wt);
    free(wq);
    return 1;
  }
  memset(H, 0, (size_t)nx * nx * sizeof(double));
  for (int i = 0; i < n; ++i)
    for (int k = 0; k < N_p; ++k)
      for (int cc = 0; cc < 3; ++cc) {
        const int r = 3 * k + cc;
        mu[i * h3 + r] = 2.0 * lam_f * consts[cc] * (pos[i * h3 + r] - goal[3 * i + cc]);
        wt[i * h3 + r] = 2.0 * lam_f * consts[cc];
      }
  for (int q = 0; q < P && !gauss_newton; ++q) {
    const int i = pi[q], j = pj[q];
    int any = 0;
    for (int k = 0; k < N_D; ++k) {
      const double l = lam[q * N_D + k];
      for (int cc = 0; cc < 3; ++cc) wq[3 * k + cc] = -2.0 * l;
      if (l == 0.0) continue;
      any = 1;
      double d[3];
      offset(pos, h3, i, j, k, s + 3 * q, d);
      for (int cc = 0; cc < 3; ++cc) {
        mu[i * h3 + 3 * k + cc] += 2.0 * l * d[cc];
        mu[j * h3 + 3 * k + cc] -= 2.0 * l * d[cc];
        wt[i * h3 + 3 * k + cc] += 2.0 * l;
        wt[j * h3 + 3 * k + cc] += 2.0 * l;
      }
    }
    if (!any) continue;
    const double *Ji = jac + (size_t)i * nm * h3, *Jj = jac + (size_t)j * nm * h3;
    add_jtj(H + (size_t)i * nm * nx + j * nm, nx, nm, h3, Ji, Jj, 0, 3 * N_D, wq, 1.0);
  }
  for (int i = 0; i < n; ++i) {
    const double *Ji = jac + (size_t)i * nm * h3;
    add_jtj(H + (size_t)i * nm * nx + i * nm, nx, nm, h3, Ji, Ji, 0, h3, wt + i * h3, 1.0);
  }
  for (int q = 0; q < P && !gauss_newton; ++q) { /* the lower block (j, i) mirrors (i, j) */
    const int i = pi[q], j = pj[q];
    for (int m = 0; m < nm; ++m)
      for (int l = 0; l < nm; ++l)
        H[(size_t)(j * nm + l) * nx + i * nm + m] = H[(size_t)(i * nm + m) * nx + j * nm + l];
  }
  const double *in[3] = {x0, u, mu};
  const int in_size[3] = {6, nm, h3};
  double *out[1] = {second};
  const int out_size[1] = {nm * nm};
  /* The second derivatives are most of a large team's Hessian: spread over the cores from
     PARALLEL_MIN_AGENTS on. Below it a parallel region costs more than it saves: its sleeping
     threads (OMP_WAIT_POLICY=passive, controllers/solvers/native.py) take longer to wake than
     a few agents' second derivatives take to compute. */
  const int threads = n >= PARALLEL_MIN_AGENTS ? MAX_THREADS : 1;
  int rc = 0;
  if (!gauss_newton)
    rc = run_batch(tp_hmu_work, tp_hmu, n, 3, in, in_size, 1, out, out_size, threads);
  if (rc == 0 && !gauss_newton)
    for (int i = 0; i < n; ++i)
      for (int m = 0; m < nm; ++m)
        for (int l = 0; l < nm; ++l)  /* tp_hmu is symmetric: its layout does not matter */
          H[(size_t)(i * nm + m) * nx + i * nm + l] += second[(size_t)i * nm * nm + m * nm + l];
  free(mu);
  free(second);
  free(wt);
  free(wq);
  return rc;
}

/* One step's problem: the data the entry points below receive, the work space and A's
   pattern (start, col: interior_point.c's layout). */
typedef struct {
  const int *dims, *pi, *pj;
  const double *consts, *x0, *goal, *s, *u_prev, *du;
  int n, nm, nx, n_rate, m;
  double *pos, *jac;
  int *start, *col;
} team;

static int team_open(team *t, const int *dims, const double *consts, const int *pi,
                     const int *pj, const double *x0, const double *goal, const double *s,
                     const double *u_prev, const double *du) {
  t->dims = dims, t->consts = consts, t->pi = pi, t->pj = pj, t->x0 = x0, t->goal = goal;
  t->s = s, t->u_prev = u_prev, t->du = du;
  t->n = dims[0], t->nm = dims[1], t->nx = t->n * t->nm;
  t->n_rate = 2 * t->n * (t->nm - 6);
  t->m = t->n_rate + dims[5] * dims[4];
  const size_t h3 = 3 * (size_t)dims[2];
  const int nm = t->nm, n_col = t->m - t->n_rate, nnz = 2 * t->n_rate + 2 * nm * n_col;
  t->pos = malloc((t->n * h3 + 1) * sizeof(double));
  t->jac = malloc((t->n * h3 * t->nm + 1) * sizeof(double));
  t->start = malloc(((size_t)t->m + 1) * sizeof(int));
  t->col = malloc(((size_t)nnz + 1) * sizeof(int));
  if (!t->pos || !t->jac || !t->start || !t->col) return 1;
  int p = 0, row = 0;
  for (int side = 0; side < 2; ++side) /* the "-" rate rows, then the "+" ones */
    for (int i = 0; i < t->n; ++i)
      for (int j = 1; j < nm / 6; ++j)
        for (int k = 0; k < 6; ++k) {
          const int at = i * nm + 6 * j + k;
          t->start[row++] = p;
          t->col[p++] = at - 6;
          t->col[p++] = at;
        }
  for (int q = 0; q < dims[5]; ++q)
    for (int k = 0; k < dims[4]; ++k) {
      t->start[row++] = p;
      for (int m = 0; m < nm; ++m) t->col[p++] = pi[q] * nm + m;
      for (int m = 0; m < nm; ++m) t->col[p++] = pj[q] * nm + m;
    }
  t->start[row] = p;
  return 0;
}

static void team_close(team *t) {
  free(t->pos);
  free(t->jac);
  free(t->start);
  free(t->col);
}

/* ipm_eval: f (tracking and smoothness), c (rate rows, collisions), and with derivatives the
   gradient and A's nonzeros (team_open's pattern). */
static int team_eval(void *ctx, const double *x, int derivatives, double *f, double *g,
                     double *c, double *A) {
  team *t = ctx;
  const int n = t->n, nm = t->nm, nr = t->n_rate / 2;
  double *A_col = derivatives ? A + 2 * (size_t)t->n_rate : NULL;
  if (collision_terms(t->dims, t->consts, t->pi, t->pj, t->x0, t->goal, t->s, x, t->pos,
                      derivatives ? t->jac : NULL, f, derivatives ? g : NULL, c + t->n_rate,
                      A_col))
    return 1;
  const double w_u = t->consts[4];
  int row = 0;
  for (int i = 0; i < n; ++i)
    for (int j = 0; j < nm / 6; ++j)
      for (int k = 0; k < 6; ++k) {
        const int at = i * nm + 6 * j + k;
        const double prev = j == 0 ? t->u_prev[6 * i + k] : x[at - 6];
        const double r = x[at] - prev;
        *f += w_u * r * r;
        if (derivatives) {
          g[at] += 2.0 * w_u * r;
          if (j > 0) g[at - 6] -= 2.0 * w_u * r;
        }
        if (j == 0) continue;
        c[row] = t->du[k] - r;
        c[nr + row] = t->du[k] + r;
        if (derivatives) { /* the pattern's (u_ij-1, u_ij) of each row */
          A[2 * (size_t)row] = 1.0, A[2 * (size_t)row + 1] = -1.0;
          A[2 * (size_t)(nr + row)] = -1.0, A[2 * (size_t)(nr + row) + 1] = 1.0;
        }
        ++row;
      }
  return 0;
}

/* The Hessian of lam_f f + sum lam_col c_col at the x of the last team_eval with
   derivatives (the rate rows are linear), or with gauss_newton != 0 its Gauss-Newton model
   (collision_hessian; the smoothness term is quadratic, the same in both). */
static int team_lagrangian_hessian(team *t, const double *x, double lam_f, const double *lam_col,
                                   int gauss_newton, double *H) {
  if (collision_hessian(t->dims, t->consts, t->pi, t->pj, t->x0, t->goal, t->s, x, t->pos,
                        t->jac, lam_f, lam_col, gauss_newton, H))
    return 1;
  const int nm = t->nm, nx = t->nx;
  const double h = 2.0 * lam_f * t->consts[4];
  for (int i = 0; i < t->n; ++i)
    for (int j = 0; j < nm / 6; ++j)
      for (int k = 0; k < 6; ++k) {
        const int at = i * nm + 6 * j + k;
        H[(size_t)at * nx + at] += h;
        if (j == 0) continue;
        H[(size_t)(at - 6) * nx + at - 6] += h;
        H[(size_t)at * nx + at - 6] -= h;
        H[(size_t)(at - 6) * nx + at] -= h;
      }
  return 0;
}

/* ipm_hess: the Hessian of lam_f f - z^T c (model 0) or its Gauss-Newton model (1). */
static int team_hess(void *ctx, const double *x, double lam_f, const double *z, int model,
                     double *H) {
  team *t = ctx;
  const int n_col = t->m - t->n_rate;
  double *lam = malloc(((size_t)n_col + 1) * sizeof(double));
  if (!lam) return 1;
  for (int r = 0; r < n_col; ++r) lam[r] = -z[t->n_rate + r];
  const int rc = team_lagrangian_hessian(t, x, lam_f, lam, model, H);
  free(lam);
  return rc;
}

#define TEAM_ARGS                                                                        \
  const int *dims, const double *consts, const int *pi, const int *pj, const double *x0, \
      const double *goal, const double *s, const double *u_prev, const double *du
#define TEAM_OPEN(t) team_open(&t, dims, consts, pi, pj, x0, goal, s, u_prev, du)

/* f and c at x; with derivatives != 0 also the gradient and the dense (m, n nm) A. 0, or 1
   (no memory). */
int mjd_team_values(TEAM_ARGS, const double *x, int derivatives, double *f, double *g,
                    double *c, double *A) {
  team t;
  int rc = TEAM_OPEN(t);
  double *nz = NULL;
  if (!rc && derivatives) {
    nz = malloc(((size_t)t.start[t.m] + 1) * sizeof(double));
    rc = !nz;
  }
  rc = rc || team_eval(&t, x, derivatives, f, g, c, nz);
  if (!rc && derivatives) {
    memset(A, 0, (size_t)t.m * t.nx * sizeof(double));
    for (int r = 0; r < t.m; ++r)
      for (int p = t.start[r]; p < t.start[r + 1]; ++p) A[(size_t)r * t.nx + t.col[p]] = nz[p];
  }
  free(nz);
  team_close(&t);
  return rc;
}

/* H = Hessian of lam_f f + sum lam_col c_col at x (IPOPT's convention; lam_col: the
   collision rows' multipliers), or with gauss_newton != 0 its Gauss-Newton model. 0, or 1
   (no memory). */
int mjd_team_hessian(TEAM_ARGS, const double *x, double lam_f, const double *lam_col,
                     int gauss_newton, double *H) {
  team t;
  int rc = TEAM_OPEN(t) || predict(t.n, t.nm, 3 * dims[2], x0, x, t.pos, t.jac) ||
           team_lagrangian_hessian(&t, x, lam_f, lam_col, gauss_newton, H);
  team_close(&t);
  return rc;
}

/* The interior-point solve from x (guess in, solution or last iterate out) within [lb, ub];
   settings: interior_point.InteriorPointSettings's fields in order. Returns an IPM_ status. */
int mjd_team_solve(TEAM_ARGS, const double *settings, const double *lb, const double *ub,
                   double elastic, double *x, int *iterations) {
  team t;
  *iterations = 0;
  if (TEAM_OPEN(t)) {
    team_close(&t);
    return IPM_NO_MEMORY;
  }
  /* elastic > 0: the collision rows relaxed at that price */
  const int e0 = elastic > 0.0 ? t.n_rate : t.m;
  const int rc = ipm_solve(t.nx, t.m, t.start, t.col, team_eval, team_hess, &t, settings, lb, ub,
                           e0, elastic, x, iterations);
  team_close(&t);
  return rc;
}
