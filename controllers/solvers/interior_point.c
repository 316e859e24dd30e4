/* A dense primal-dual interior-point method for small NLPs (controllers/interior_point.py
   documents the method and its settings; this is its implementation).

     minimise f(x)  subject to  lb <= x <= ub,  c(x) >= 0     (x: n values, c: m rows)

   or, in its elastic mode, with the rows from e0 on relaxed at the price W each:

     minimise f(x) + W sum_r t_r  subject to  lb <= x <= ub,  c_r(x) >= 0 (r < e0),
                                            c_r(x) + t_r >= 0, t_r >= 0 (r >= e0)

   (the l1 elastic problem; its slacks t are eliminated row by row, so the condensed system
   keeps its n unknowns).

   The problem comes as two callbacks: ipm_eval (f, c and, when asked, the gradient and the
   Jacobian A's nonzeros) and ipm_hess (the Hessian of lam_f f - z^T c at the x of the last
   ipm_eval with derivatives, dense; with model != 0 a positive semi-definite model of it). A
   is stored by rows: row r's nonzeros are A[start[r] .. start[r + 1]) in the columns
   col[start[r] ..], a pattern fixed for the solve (a collision row touches two UAVs' inputs, a
   rate row two values): every product with A and the condensed matrix's accumulation cost its
   nonzeros, not m n. */

#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef int (*ipm_eval_fn)(void *ctx, const double *x, int derivatives, double *f, double *g,
                           double *c, double *A);
typedef int (*ipm_hess_fn)(void *ctx, const double *x, double lam_f, const double *z,
                           int model, double *H);

enum { IPM_CONVERGED = 0, IPM_MAX_ITER = 1, IPM_LINE_SEARCH = 2, IPM_SINGULAR = 3,
       IPM_EVAL_FAILED = 4, IPM_NO_MEMORY = 5, IPM_SADDLE = 6 };

/* The elastic rows r >= from (from = m: none) at the price w (the objective's scale
   included), their relaxations t and the multipliers y of t >= 0, and c (every row). */
typedef struct {
  int from;
  double w;
  const double *t, *y, *c;
  double *q; /* condense's coef_r - z_r of each elastic row, kept for the step's recovery */
} elastic_rows;

/* The order of interior_point.InteriorPointSettings's fields. */
enum { S_TOL, S_MAX_ITER, S_TAU_MIN, S_ARMIJO, S_MIN_STEP, S_BOUND_PUSH, S_BOUND_FRAC,
       S_SLACK_PUSH, S_MU_INIT, S_DELTA_FIRST, S_KAPPA_SIGMA, S_RHO, S_SCALING_MAX_GRADIENT,
       S_S_MAX, S_GAUSS_NEWTON, S_COUNT };

/* With the Gauss-Newton model on, once a step has needed it the next ones take it at once,
   without first factorising with the exact Hessian (a factorisation is most of an iteration's
   time at 50 UAVs), the exact Hessian tried again after GN_RETRY_EXACT of them, then after
   twice as many each time (4, 8, 16, ...). Replayed on recorded swap-50 steps: 30 % less time
   for a retry every fourth step than for one at every step, the same local minima (costs
   within 3e-9); on the 1775 iterations of swap-50's first 15 steps the exact Hessian never
   factorised, and retrying after 4, 8, 16, ... instead of every fourth takes 10-15 % off an
   iteration. */
#define GN_RETRY_EXACT 4

static double dmin(double a, double b) { return a < b ? a : b; }

/* 1 if f and the k values all are finite. */
static int finite(double f, size_t k, const double *v) {
  if (!isfinite(f)) return 0;
  for (size_t i = 0; i < k; ++i)
    if (!isfinite(v[i])) return 0;
  return 1;
}
static double dmax(double a, double b) { return a > b ? a : b; }

/* The largest alpha in (0, 1] with v + alpha sign dv >= (1 - tau) v. */
static double max_step(int k, const double *v, const double *dv, double sign, double tau) {
  double alpha = 1.0;
  for (int i = 0; i < k; ++i) {
    const double d = sign * dv[i];
    if (d < 0) alpha = dmin(alpha, -tau * v[i] / d);
  }
  return alpha;
}

/* sum_k<len a[k] b[k], in four partial sums: independent chains the CPU overlaps (the
   Cholesky below is most of an iteration's time for a few hundred unknowns). */
static double dot(int len, const double *a, const double *b) {
  double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
  int k = 0;
  for (; k + 4 <= len; k += 4) {
    s0 += a[k] * b[k];
    s1 += a[k + 1] * b[k + 1];
    s2 += a[k + 2] * b[k + 2];
    s3 += a[k + 3] * b[k + 3];
  }
  for (; k < len; ++k) s0 += a[k] * b[k];
  return (s0 + s1) + (s2 + s3);
}

/* Four doubles: one vector register where the library is built for AVX2
   (controllers/solvers/native.py adds -mavx2 where the CPU has it), two without. */
typedef double v4d __attribute__((vector_size(32)));
#define LOAD4(v, p) memcpy(&(v), (p), sizeof(v4d))
#define INLINE static inline __attribute__((always_inline))

/* In-place lower Cholesky of the (n, n) row-major L, one row at a time; 0 if positive
   definite. Entry (i, j) is (L_ij - dot(j, L_i, L_j)) / L_jj. */
INLINE int cholesky_rows(int n, double *L) {
  for (int j = 0; j < n; ++j) {
    const double *Lj = L + (size_t)j * n;
    double d = Lj[j] - dot(j, Lj, Lj);
    if (!(d > 0.0) || !isfinite(d)) return 1;
    d = sqrt(d);
    L[(size_t)j * n + j] = d;
    for (int i = j + 1; i < n; ++i) {
      double *Li = L + (size_t)i * n;
      Li[j] = (Li[j] - dot(j, Li, Lj)) / d;
    }
  }
  return 0;
}

/* dot(j, Li, Lj) from sum, the four chains of its sum over k < J (J a multiple of 4): the
   chains go on over the whole blocks of four below column j, the rest goes to the first
   chain: dot's order, term for term. */
INLINE double dot_from(const double *Li, const double *Lj, int J, int j, v4d sum) {
  const int kb = j & ~3;
  for (int k = J; k < kb; k += 4) {
    v4d a, b;
    LOAD4(a, Li + k);
    LOAD4(b, Lj + k);
    sum += a * b;
  }
  double s0 = sum[0];
  for (int k = kb; k < j; ++k) s0 += Li[k] * Lj[k];
  return (s0 + sum[1]) + (sum[2] + sum[3]);
}

/* Row i's entries in the columns J .. J + w - 1, from acc[t]: the four chains of dot's sum
   for column J + t over k < J. */
INLINE int finish_row(int n, double *L, int J, int w, int i, const v4d *acc) {
  double *Li = L + (size_t)i * n;
  for (int t = 0; t < w; ++t) {
    const int j = J + t;
    const double *Lj = L + (size_t)j * n;
    const double d = dot_from(Li, Lj, J, j, acc[t]);
    if (i == j) {
      const double v = Li[j] - d;
      if (!(v > 0.0) || !isfinite(v)) return 1;
      Li[j] = sqrt(v);
    } else {
      Li[j] = (Li[j] - d) / Lj[j];
    }
  }
  return 0;
}

/* finish_row for the rows i0 .. i1 - 1 below the block (i0 >= J + w), column by column: the
   rows' chains of the block's columns (each entry waits on the row's last one) are
   independent of each other, and taken in turn the CPU overlaps them: the factor 1.4x faster at
   300 and 600 unknowns than the same blocks with each row finished before the next one's sums
   (docs/centralized.md). Row i's acc is acc + w (i - i0). */
INLINE void finish_rows(int n, double *L, int J, int w, int i0, int i1, const v4d *acc) {
  for (int t = 0; t < w; ++t) {
    const int j = J + t;
    const double *Lj = L + (size_t)j * n;
    const double djj = Lj[j];
    for (int i = i0; i < i1; ++i) {
      double *Li = L + (size_t)i * n;
      Li[j] = (Li[j] - dot_from(Li, Lj, J, j, acc[(size_t)w * (i - i0) + t])) / djj;
    }
  }
}

/* The same factor, bit for bit, eight columns at a time: each row's dots with the eight
   columns' rows are summed together, a vector of dot's four chains per column, so the row is
   read once for eight entries, and the rows below the block are finished eight at a time
   (finish_rows). At 600 unknowns, built for AVX2: about 2x faster than row by row
   (docs/centralized.md). Without AVX2 (the eight vectors do not fit the registers) and at a
   few dozen unknowns the rows one at a time are faster, and are taken. */
static int cholesky(int n, double *L) {
  enum { CB = 8, ROWS = 8 };
#ifndef __AVX2__
  return cholesky_rows(n, L);
#endif
  if (n < 96) return cholesky_rows(n, L);
  for (int J = 0; J < n; J += CB) {
    const int w = n - J < CB ? n - J : CB;
    const double *LJ = L + (size_t)J * n;
    for (int i = J; i < J + w; ++i) { /* the block's own rows */
      const double *Li = L + (size_t)i * n;
      const int ww = i - J + 1; /* the block's columns up to the diagonal */
      v4d acc[CB];
      for (int t = 0; t < ww; ++t) acc[t] = (v4d){0.0, 0.0, 0.0, 0.0};
      for (int k = 0; k < J; k += 4) {
        v4d x, y;
        LOAD4(x, Li + k);
        for (int t = 0; t < ww; ++t) {
          LOAD4(y, LJ + (size_t)t * n + k);
          acc[t] += x * y;
        }
      }
      if (finish_row(n, L, J, ww, i, acc)) return 1;
    }
    if (w < CB) break;
    /* the rows below, ROWS at a time: their sums over k < J, then their entries in the block
       column by column (finish_rows) */
    for (int i0 = J + CB; i0 < n; i0 += ROWS) {
      const int i1 = i0 + ROWS < n ? i0 + ROWS : n;
      v4d acc[ROWS * CB];
      for (int i = i0; i < i1; ++i) {
        const double *Li = L + (size_t)i * n;
        v4d a0 = {0.0, 0.0, 0.0, 0.0}, a1 = a0, a2 = a0, a3 = a0, a4 = a0, a5 = a0, a6 = a0,
            a7 = a0, x, y;
        for (int k = 0; k < J; k += 4) {
          LOAD4(x, Li + k);
#define TAP(a, t)                        \
  LOAD4(y, LJ + (size_t)(t) * n + k); \
  a += x * y;
          TAP(a0, 0) TAP(a1, 1) TAP(a2, 2) TAP(a3, 3) TAP(a4, 4) TAP(a5, 5) TAP(a6, 6) TAP(a7, 7)
#undef TAP
        }
        v4d *out = acc + (size_t)CB * (i - i0);
        out[0] = a0, out[1] = a1, out[2] = a2, out[3] = a3;
        out[4] = a4, out[5] = a5, out[6] = a6, out[7] = a7;
      }
      finish_rows(n, L, J, CB, i0, i1, acc);
    }
  }
  return 0;
}

static void chol_solve(int n, const double *L, double *b) {
  for (int i = 0; i < n; ++i) {
    double v = b[i];
    for (int k = 0; k < i; ++k) v -= L[i * n + k] * b[k];
    b[i] = v / L[i * n + i];
  }
  for (int i = n - 1; i >= 0; --i) {
    double v = b[i];
    for (int k = i + 1; k < n; ++k) v -= L[k * n + i] * b[k];
    b[i] = v / L[i * n + i];
  }
}

/* H *= scale (k values), copied to K unless NULL; 1 if every value is finite. One pass of
   vectors (a non-finite value makes its lane of the sum of v * 0 NaN), where the Hessians of
   600 unknowns took two scalar passes, the check one with a branch per value. */
static int scale_finite(size_t k, double *H, double scale, double *K) {
  const v4d sv = {scale, scale, scale, scale};
  v4d nan = {0.0, 0.0, 0.0, 0.0};
  size_t i = 0;
  for (; i + 4 <= k; i += 4) {
    v4d v;
    LOAD4(v, H + i);
    v *= sv;
    memcpy(H + i, &v, sizeof v);
    if (K) memcpy(K + i, &v, sizeof v);
    nan += v * 0.0;
  }
  double rest = 0.0;
  for (; i < k; ++i) {
    H[i] *= scale;
    if (K) K[i] = H[i];
    rest += H[i] * 0.0;
  }
  return isfinite(nan[0] + nan[1] + nan[2] + nan[3] + rest);
}

/* out = H v for the (n, n) row-major H, each row's sum taken term by term in order (the
   curvature's bits), four rows at a time: four independent sums where one waited on the last
   addition at each term. */
static void mat_vec(int n, const double *H, const double *v, double *out) {
  int i = 0;
  for (; i + 4 <= n; i += 4) {
    const double *h0 = H + (size_t)i * n, *h1 = h0 + n, *h2 = h1 + n, *h3 = h2 + n;
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    for (int j = 0; j < n; ++j) {
      s0 += h0[j] * v[j];
      s1 += h1[j] * v[j];
      s2 += h2[j] * v[j];
      s3 += h3[j] * v[j];
    }
    out[i] = s0, out[i + 1] = s1, out[i + 2] = s2, out[i + 3] = s3;
  }
  for (; i < n; ++i) {
    double s = 0.0;
    for (int j = 0; j < n; ++j) s += H[(size_t)i * n + j] * v[j];
    out[i] = s;
  }
}

/* The rows' terms of the condensed system: K += sum_r sig_r a_r a_r^T and rhs += sum_r coef_r
   a_r, sig_r = z_r / s_r. The rows come in groups of consecutive rows on the same columns
   (group: their first rows, n_groups + 1 of them; a collision pair's rows are one group): an
   entry of K is read once for its group, each of the group's terms added to it in row order,
   as row by row, so K is the same to the bit. sig, coef, ai: m values; row: n values.
   An elastic row's slack t and its multiplier y eliminated: sig_r = 1 / (t_r / y_r + s_r /
   z_r), coef_r = z_r + sig_r (mu / z_r - mu / y_r + t_r r_w / y_r - c_r), with r_w = w - z_r
   - y_r its t-stationarity residual. */
static void condense(int n, const int *start, const int *col, int n_groups, const int *group,
                     const double *A, const double *z, const double *s, const double *rp,
                     double mu, const elastic_rows *el, double *sig, double *coef, double *ai,
                     double *row, double *K, double *tmp) {
  for (int g = 0; g < n_groups; ++g) {
    const int r0 = group[g], r1 = group[g + 1], p0 = start[r0], len = start[r0 + 1] - p0;
    const int *c = col + p0;
    for (int r = r0; r < r1; ++r) {
      if (r < el->from) {
        sig[r] = z[r] / s[r];
        coef[r] = mu / s[r] - sig[r] * rp[r];
      } else {
        const double ty = el->t[r] / el->y[r], rw = el->w - z[r] - el->y[r];
        sig[r] = 1.0 / (ty + s[r] / z[r]);
        el->q[r] = sig[r] * (mu / z[r] - mu / el->y[r] + ty * rw - el->c[r]);
        coef[r] = z[r] + el->q[r];
      }
    }
    for (int a = 0; a < len; ++a) {
      const int i = c[a];
      double t = tmp[i];
      for (int r = r0; r < r1; ++r) {
        t += A[start[r] + a] * coef[r];
        ai[r] = sig[r] * A[start[r] + a];
      }
      tmp[i] = t;
      double *Ki = K + (size_t)i * n;
      for (int b = 0; b < len; ++b) row[b] = Ki[c[b]];
      /* sixteen of the row's entries at a time, held in registers through the group's rows:
         no entry goes through memory between two rows' terms */
      int b = 0;
      for (; b + 16 <= len; b += 16) {
        v4d x0, x1, x2, x3, y;
        LOAD4(x0, row + b);
        LOAD4(x1, row + b + 4);
        LOAD4(x2, row + b + 8);
        LOAD4(x3, row + b + 12);
        for (int r = r0; r < r1; ++r) {
          const double *Ar = A + start[r] + b;
          const v4d av = {ai[r], ai[r], ai[r], ai[r]};
          LOAD4(y, Ar);
          x0 += av * y;
          LOAD4(y, Ar + 4);
          x1 += av * y;
          LOAD4(y, Ar + 8);
          x2 += av * y;
          LOAD4(y, Ar + 12);
          x3 += av * y;
        }
        memcpy(row + b, &x0, sizeof x0);
        memcpy(row + b + 4, &x1, sizeof x1);
        memcpy(row + b + 8, &x2, sizeof x2);
        memcpy(row + b + 12, &x3, sizeof x3);
      }
      for (; b + 4 <= len; b += 4) {
        v4d x, y;
        LOAD4(x, row + b);
        for (int r = r0; r < r1; ++r) {
          const v4d av = {ai[r], ai[r], ai[r], ai[r]};
          LOAD4(y, A + start[r] + b);
          x += av * y;
        }
        memcpy(row + b, &x, sizeof x);
      }
      for (; b < len; ++b) {
        double x = row[b];
        for (int r = r0; r < r1; ++r) x += ai[r] * A[start[r] + b];
        row[b] = x;
      }
      for (int b = 0; b < len; ++b) Ki[c[b]] = row[b];
    }
  }
}

/* The groups of condense: consecutive rows with the same columns. Returns their count. */
static int row_groups(int m, const int *start, const int *col, int *group) {
  int count = 0;
  for (int r = 0; r < m; ++r) {
    const int len = start[r + 1] - start[r];
    if (r > 0 && len == start[r] - start[r - 1] &&
        !memcmp(col + start[r], col + start[r - 1], (size_t)len * sizeof(int)))
      continue;
    group[count++] = r;
  }
  group[count] = m;
  return count;
}

static double merit(int n, int m, double f, const double *x, const double *s, const double *c,
                    const double *lb, const double *ub, double mu, double nu, int e0, double w,
                    const double *t) {
  double barrier = 0.0, infeasibility = 0.0, price = 0.0;
  for (int r = 0; r < e0; ++r) {
    barrier += log(s[r]);
    infeasibility += fabs(c[r] - s[r]);
  }
  for (int r = e0; r < m; ++r) { /* elastic rows: c + t = s, t >= 0 at the price w */
    barrier += log(s[r]) + log(t[r]);
    infeasibility += fabs(c[r] - s[r] + t[r]);
    price += w * t[r];
  }
  for (int i = 0; i < n; ++i) barrier += log(x[i] - lb[i]) + log(ub[i] - x[i]);
  return f + price - mu * barrier + nu * infeasibility;  /* NaN outside the bounds: rejected */
}

/* Solves from x (the guess on entry, the last iterate on return), A's pattern in start
   (m + 1,) and col (start[m],). Rows from e0 on are elastic at the price per unit of
   relaxation (e0 = m: none). Returns an IPM_ status; *iterations gets the count. */
static int ipm_solve(int n, int m, const int *start, const int *col, ipm_eval_fn eval,
                     ipm_hess_fn hess, void *ctx, const double *st, const double *lb,
                     const double *ub, int e0, double price, double *x, int *iterations) {
  const double tol = st[S_TOL];
  const int max_iter = (int)st[S_MAX_ITER];
  const size_t nn = (size_t)n * n, mn = (size_t)start[m];
  double *buf = malloc((4 * nn + mn + 12 * (size_t)n + 18 * (size_t)m + 1) * sizeof(double));
  int *group = malloc(((size_t)m + 1) * sizeof(int));
  if (!buf || !group) {
    free(buf);
    free(group);
    return IPM_NO_MEMORY;
  }
  const int n_groups = row_groups(m, start, col, group);
  double *H = buf, *K = H + nn, *L = K + nn, *G = L + nn, *A = G + nn, *g = A + mn;
  double *xl = g + n, *xu = xl + n, *zl = xu + n, *zu = zl + n, *rd = zu + n, *dx = rd + n;
  double *dzl = dx + n, *dzu = dzl + n, *x_new = dzu + n, *tmp = x_new + n;
  double *c = tmp + n, *s = c + m, *z = s + m, *rp = z + m, *ds = rp + m, *dz = ds + m;
  double *s_new = dz + m, *c_new = s_new + m, *w = c_new + m, *sig = w + m, *coef = sig + m;
  double *ai = coef + m, *y = ai + m, *dt = y + m, *dy = dt + m, *t_new = dy + m;
  double *q = t_new + m, *t = q + m, *row = t + m; /* row: n values, a row holds at most n */
  double f, f_new;
  int status = IPM_MAX_ITER, it = 0;

  for (int i = 0; i < n; ++i) {
    const double width = ub[i] - lb[i];
    const double pl = dmin(st[S_BOUND_PUSH] * dmax(1.0, fabs(lb[i])), st[S_BOUND_FRAC] * width);
    const double pu = dmin(st[S_BOUND_PUSH] * dmax(1.0, fabs(ub[i])), st[S_BOUND_FRAC] * width);
    x[i] = dmin(dmax(x[i], lb[i] + pl), ub[i] - pu);
  }
  if (eval(ctx, x, 1, &f, g, c, A) || !finite(f, n, g) || !finite(0, m, c) || !finite(0, mn, A)) {
    status = IPM_EVAL_FAILED;
    goto done;
  }
  double gmax = 0.0;
  for (int i = 0; i < n; ++i) gmax = dmax(gmax, fabs(g[i]));
  const double scale = dmin(1.0, st[S_SCALING_MAX_GRADIENT] / dmax(gmax, 1e-300));
  f *= scale;
  for (int i = 0; i < n; ++i) g[i] *= scale;
  double mu = st[S_MU_INIT], nu = 1.0, last_delta = 0.0;
  int modelled = 0; /* iterations in a row that took the Gauss-Newton model */
  if (e0 > m || e0 < 0) e0 = m;
  const double ws = scale * price; /* the price in the scaled objective */
  const elastic_rows el = {e0, ws, t, y, c, q};
  for (int r = 0; r < e0; ++r) {
    s[r] = dmax(c[r], st[S_SLACK_PUSH] * dmax(1.0, fabs(c[r])));
    z[r] = mu / s[r];
  }
  for (int r = e0; r < m; ++r) {
    /* an elastic row: s - t = c, both pushed off zero as the hard rows' slacks; a row
       violated at the start takes z = y = ws / 2, the middle of the interval that z + y = ws
       leaves them (from z = mu / s the multiplier of a violated row has to grow to about ws
       in steps that the fraction to the boundary keeps short: on recorded swap-50 steps the
       method then crawled for hundreds of iterations, and converged in 80 to 134 from the
       middle) */
    const double push = st[S_SLACK_PUSH] * dmax(1.0, fabs(c[r]));
    s[r] = dmax(c[r], 0.0) + push;
    t[r] = s[r] - c[r];
    z[r] = c[r] < 0.0 ? 0.5 * ws : mu / s[r];
    y[r] = c[r] < 0.0 ? ws - z[r] : mu / t[r];
  }
  for (int i = 0; i < n; ++i) zl[i] = zu[i] = 1.0;
  const int n_products = m + 2 * n + (m - e0);

  for (;;) {
    /* Convergence: IPOPT's scaled KKT error. */
    double zsum = 0.0, err_d = 0.0, err_p = 0.0, compl = 0.0;
    for (int i = 0; i < n; ++i) {
      xl[i] = x[i] - lb[i];
      xu[i] = ub[i] - x[i];
      rd[i] = g[i] - zl[i] + zu[i];
      zsum += zl[i] + zu[i];
      compl = dmax(compl, dmax(xl[i] * zl[i], xu[i] * zu[i]));
    }
    for (int r = 0; r < m; ++r) {
      for (int p = start[r]; p < start[r + 1]; ++p) rd[col[p]] -= A[p] * z[r];
      rp[r] = c[r] - s[r];
      if (r >= e0) rp[r] += t[r]; /* an elastic row: c + t = s */
      zsum += z[r];
      err_p = dmax(err_p, fabs(rp[r]));
      compl = dmax(compl, s[r] * z[r]);
    }
    for (int r = e0; r < m; ++r) { /* elastic rows: w - z - y and t y */
      zsum += y[r];
      err_d = dmax(err_d, fabs(ws - z[r] - y[r]));
      compl = dmax(compl, t[r] * y[r]);
    }
    for (int i = 0; i < n; ++i) err_d = dmax(err_d, fabs(rd[i]));
    const double s_d = dmax(st[S_S_MAX], zsum / n_products) / st[S_S_MAX];
    const double error = dmax(dmax(err_d / s_d, err_p), compl / s_d);
    /* A KKT point is a minimum only if the condensed matrix there factorises without a
       regularisation: assembled below, then tested instead of taking a step. */
    const int stationary = error <= tol;
    if (!stationary) {
      if (!isfinite(error)) {
        status = IPM_EVAL_FAILED;
        break;
      }
      if (it >= max_iter) break;
      ++it;
    }

    /* The barrier parameter: LOQO's rule. */
    double sum = 0.0, smallest = INFINITY;
    for (int r = 0; r < m; ++r) {
      sum += s[r] * z[r];
      smallest = dmin(smallest, s[r] * z[r]);
    }
    for (int r = e0; r < m; ++r) {
      sum += t[r] * y[r];
      smallest = dmin(smallest, t[r] * y[r]);
    }
    for (int i = 0; i < n; ++i) {
      sum += xl[i] * zl[i] + xu[i] * zu[i];
      smallest = dmin(smallest, dmin(xl[i] * zl[i], xu[i] * zu[i]));
    }
    const double average = sum / n_products, spread = smallest / average;
    const double sigma = 0.1 * pow(dmin(0.05 * (1.0 - spread) / spread, 2.0), 3);
    mu = dmax(tol / 10, sigma * average);

    /* The condensed Newton system K dx = rhs. */
    for (int r = 0; r < m; ++r) w[r] = z[r] / scale;
    const int retry = modelled >= GN_RETRY_EXACT && !(modelled & (modelled - 1));
    const int gn_only = !stationary && modelled > 0 && !retry;
    if (hess(ctx, x, 1.0, w, gn_only, H) || !scale_finite(nn, H, scale, K)) {
      status = IPM_EVAL_FAILED;
      break;
    }
    for (int i = 0; i < n; ++i) {
      K[(size_t)i * n + i] += zl[i] / xl[i] + zu[i] / xu[i];
      tmp[i] = -g[i] + mu / xl[i] - mu / xu[i];
    }
    condense(n, start, col, n_groups, group, A, z, s, rp, mu, &el, sig, coef, ai, row, K, tmp);
    memcpy(L, K, nn * sizeof(double));
    if (stationary) {
      status = cholesky(n, L) ? IPM_SADDLE : IPM_CONVERGED;
      break;
    }
    int factorised = !cholesky(n, L);
    if (factorised) modelled = gn_only ? modelled + 1 : 0;
    if (!factorised && !gn_only && st[S_GAUSS_NEWTON] != 0.0) {
      /* Not positive definite: the step takes the Gauss-Newton model G of the Hessian in
         H's place (K - H + G is positive definite: G is positive semi-definite, the
         bounds' Sigma_x positive) instead of an inertia correction. */
      ++modelled;
      if (hess(ctx, x, 1.0, w, 1, G) || !scale_finite(nn, G, scale, NULL)) {
        status = IPM_EVAL_FAILED;
        break;
      }
      for (size_t k = 0; k < nn; ++k) K[k] += G[k] - H[k];
      memcpy(H, G, nn * sizeof(double));
      memcpy(L, K, nn * sizeof(double));
      factorised = !cholesky(n, L);
    }
    double delta = 0.0;
    if (!factorised) {
      const double first = st[S_DELTA_FIRST];
      delta = last_delta == 0.0 ? first : dmax(first * 1e-4, last_delta / 3);
      for (;;) {
        memcpy(L, K, nn * sizeof(double));
        for (int i = 0; i < n; ++i) L[(size_t)i * n + i] += delta;
        if (!cholesky(n, L)) break;
        delta *= 8.0;
        if (delta > 1e40) break;
      }
      if (delta > 1e40) {
        status = IPM_SINGULAR;
        break;
      }
      last_delta = delta;
    }
    memcpy(dx, tmp, (size_t)n * sizeof(double));
    chol_solve(n, L, dx);
    for (int r = 0; r < e0; ++r) {
      double v = rp[r];
      for (int p = start[r]; p < start[r + 1]; ++p) v += A[p] * dx[col[p]];
      ds[r] = v;
      dz[r] = mu / s[r] - z[r] - z[r] / s[r] * v;
    }
    for (int r = e0; r < m; ++r) { /* condense's elimination, undone */
      double v = 0.0;
      for (int p = start[r]; p < start[r + 1]; ++p) v += A[p] * dx[col[p]];
      dz[r] = q[r] - sig[r] * v;
      /* s and t from the primal row and the complementarity whose ratio is the smaller (the
         other would multiply dz's rounding by s / z or t / y, which grow without bound) */
      if (s[r] / z[r] <= t[r] / y[r]) { /* relaxed: t > 0, y -> 0 */
        ds[r] = mu / z[r] - s[r] - s[r] / z[r] * dz[r];
        dt[r] = ds[r] - v - rp[r];
        dy[r] = mu / t[r] - y[r] - y[r] / t[r] * dt[r];
      } else { /* held: s > 0 or both near 0 */
        dy[r] = ws - z[r] - y[r] - dz[r];
        dt[r] = mu / y[r] - t[r] - t[r] / y[r] * dy[r];
        ds[r] = v + rp[r] + dt[r];
      }
    }
    for (int i = 0; i < n; ++i) {
      dzl[i] = mu / xl[i] - zl[i] - zl[i] / xl[i] * dx[i];
      dzu[i] = mu / xu[i] - zu[i] + zu[i] / xu[i] * dx[i];
    }
    const double tau = dmax(st[S_TAU_MIN], 1.0 - mu);
    double alpha = dmin(max_step(m, s, ds, 1.0, tau),
                        dmin(max_step(n, xl, dx, 1.0, tau), max_step(n, xu, dx, -1.0, tau)));
    double alpha_d = dmin(max_step(m, z, dz, 1.0, tau),
                          dmin(max_step(n, zl, dzl, 1.0, tau), max_step(n, zu, dzu, 1.0, tau)));
    if (e0 < m) {
      alpha = dmin(alpha, max_step(m - e0, t + e0, dt + e0, 1.0, tau));
      alpha_d = dmin(alpha_d, max_step(m - e0, y + e0, dy + e0, 1.0, tau));
    }

    /* Merit penalty large enough for a descent direction (Nocedal & Wright, 18.36). */
    double infeasibility = 0.0, slope = 0.0, curvature = 0.0, dxdx = 0.0;
    for (int r = 0; r < m; ++r) {
      infeasibility += fabs(rp[r]);
      slope -= mu * ds[r] / s[r];
    }
    for (int r = e0; r < m; ++r) slope += ws * dt[r] - mu * dt[r] / t[r];
    mat_vec(n, H, dx, tmp); /* tmp is free once dx is solved for */
    for (int i = 0; i < n; ++i) {
      slope += g[i] * dx[i] - mu * (dx[i] / xl[i] - dx[i] / xu[i]);
      curvature += dx[i] * tmp[i];
      dxdx += dx[i] * dx[i];
    }
    if (infeasibility > 0.0) {
      const double c2 = dmax(0.0, 0.5 * curvature + 0.5 * delta * dxdx);
      const double needed = (slope + c2) / ((1.0 - st[S_RHO]) * infeasibility);
      if (needed > nu) nu = dmax(needed, 2.0 * nu);
    }
    slope -= nu * infeasibility;

    /* Backtracking on the merit function. */
    const double current = merit(n, m, f, x, s, c, lb, ub, mu, nu, e0, ws, t);
    int accepted = 0;
    while (alpha >= st[S_MIN_STEP]) {
      for (int i = 0; i < n; ++i) x_new[i] = x[i] + alpha * dx[i];
      for (int r = 0; r < m; ++r) s_new[r] = s[r] + alpha * ds[r];
      for (int r = e0; r < m; ++r) t_new[r] = t[r] + alpha * dt[r];
      if (eval(ctx, x_new, 0, &f_new, NULL, c_new, NULL)) {
        status = IPM_EVAL_FAILED;
        goto done;
      }
      const double trial =
          merit(n, m, scale * f_new, x_new, s_new, c_new, lb, ub, mu, nu, e0, ws, t_new);
      if (trial <= current + st[S_ARMIJO] * alpha * dmin(slope, 0.0) ||
          fabs(trial - current) <= 1e-14 * dmax(1.0, fabs(current))) {
        accepted = 1;
        break;
      }
      alpha *= 0.5;
    }
    if (!accepted) {
      status = IPM_LINE_SEARCH;
      break;
    }
    const double kappa = st[S_KAPPA_SIGMA];
    memcpy(x, x_new, (size_t)n * sizeof(double));
    for (int r = 0; r < e0; ++r) {
      s[r] = dmax(s_new[r], c_new[r]); /* a slack below its constraint only adds infeasibility */
      z[r] = dmin(dmax(z[r] + alpha_d * dz[r], mu / (kappa * s[r])), kappa * mu / s[r]);
    }
    for (int r = e0; r < m; ++r) {
      s[r] = dmax(s_new[r], c_new[r] + t_new[r]); /* as above, with the relaxation */
      t[r] = t_new[r];
      z[r] = dmin(dmax(z[r] + alpha_d * dz[r], mu / (kappa * s[r])), kappa * mu / s[r]);
      y[r] = dmin(dmax(y[r] + alpha_d * dy[r], mu / (kappa * t[r])), kappa * mu / t[r]);
    }
    for (int i = 0; i < n; ++i) {
      const double l = x[i] - lb[i], u = ub[i] - x[i];
      zl[i] = dmin(dmax(zl[i] + alpha_d * dzl[i], mu / (kappa * l)), kappa * mu / l);
      zu[i] = dmin(dmax(zu[i] + alpha_d * dzu[i], mu / (kappa * u)), kappa * mu / u);
    }
    if (eval(ctx, x, 1, &f, g, c, A) || !finite(f, n, g) || !finite(0, m, c) ||
        !finite(0, mn, A)) {
      status = IPM_EVAL_FAILED;
      break;
    }
    f *= scale;
    for (int i = 0; i < n; ++i) g[i] *= scale;
  }
done:
  *iterations = it;
  free(buf);
  free(group);
  return status;
}

/* How many settings ipm_solve reads (a check on the Python side's field order). */
int mjd_ipm_settings_count(void) { return S_COUNT; }

/* For the tests: the factorisation, eight columns at a time (tiled != 0, from 96 unknowns,
   built for AVX2) or row by row; 0 if positive definite. */
int mjd_ipm_cholesky(int n, double *L, int tiled) {
  return tiled ? cholesky(n, L) : cholesky_rows(n, L);
}

/* For the tests: condense's terms of the m rows (start, col, A) added to K (n, n) and rhs;
   1 if out of memory. */
int mjd_ipm_condense(int n, int m, const int *start, const int *col, const double *A,
                     const double *z, const double *s, const double *rp, double mu, double *K,
                     double *rhs) {
  int *group = malloc(((size_t)m + 1) * sizeof(int));
  double *buf = malloc((3 * (size_t)m + (size_t)n + 1) * sizeof(double));
  if (!group || !buf) {
    free(group);
    free(buf);
    return 1;
  }
  const int n_groups = row_groups(m, start, col, group);
  const elastic_rows hard = {m, 0.0, NULL, NULL, NULL, NULL};
  condense(n, start, col, n_groups, group, A, z, s, rp, mu, &hard, buf, buf + m, buf + 2 * m,
           buf + 3 * m, K, rhs);
  free(group);
  free(buf);
  return 0;
}
