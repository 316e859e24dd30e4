/* Batched per-agent derivatives of the centralized problem (controllers/centralized_hessian.py).

   Compiled at run time by controllers/native.py after two CasADi-generated functions of one
   agent's prediction (from controllers.formulation.predict, so the model is written once):

     tp_sens(x0, u)      -> p, dp/du           positions X_1..X_H (3H,) and their Jacobian,
                                               (3H, 6 N_c) column-major
     tp_hmu (x0, u, mu)  -> d^2 (mu^T p)/du^2  the Hessian of a weighted sum, (6 N_c, 6 N_c)

   Each entry point below calls one of them for n agents in a row. Every second derivative
   the team's Lagrangian needs is one tp_hmu per agent (the weights mu gather the tracking
   residuals and the collision multipliers), so the cost grows with n, not with the pairs. */

#include <stdlib.h>

typedef int (*tp_work_fn)(casadi_int *, casadi_int *, casadi_int *, casadi_int *);
typedef int (*tp_eval_fn)(const casadi_real **, casadi_real **, casadi_int *, casadi_real *, int);

static int run_batch(tp_work_fn work, tp_eval_fn eval, int n, int n_in, const double **in,
                     const int *in_size, int n_out, double **out, const int *out_size) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real **arg = malloc((size_t)(sz_arg + 1) * sizeof(casadi_real *));
  casadi_real **res = malloc((size_t)(sz_res + 1) * sizeof(casadi_real *));
  casadi_int *iw = malloc((size_t)(sz_iw + 1) * sizeof(casadi_int));
  casadi_real *w = malloc((size_t)(sz_w + 1) * sizeof(casadi_real));
  int rc = (arg && res && iw && w) ? 0 : 1;
  for (int i = 0; i < n && rc == 0; ++i) {
    for (int a = 0; a < n_in; ++a) arg[a] = in[a] + (size_t)i * in_size[a];
    for (int r = 0; r < n_out; ++r) res[r] = out[r] + (size_t)i * out_size[r];
    rc = eval(arg, res, iw, w, 0);
  }
  free(arg);
  free(res);
  free(iw);
  free(w);
  return rc;
}

/* x0: (n, 6); u: (n, nm); p: (n, 3H); jac: (n, nm, 3H) (each agent's Jacobian column-major). */
int mjd_team_sens(int n, int nm, int h3, const double *x0, const double *u, double *p,
                  double *jac) {
  const double *in[2] = {x0, u};
  const int in_size[2] = {6, nm};
  double *out[2] = {p, jac};
  const int out_size[2] = {h3, h3 * nm};
  return run_batch(tp_sens_work, tp_sens, n, 2, in, in_size, 2, out, out_size);
}

/* mu: (n, 3H) weights; hess: (n, nm, nm). */
int mjd_team_hmu(int n, int nm, int h3, const double *x0, const double *u, const double *mu,
                 double *hess) {
  const double *in[3] = {x0, u, mu};
  const int in_size[3] = {6, nm, h3};
  double *out[1] = {hess};
  const int out_size[1] = {nm * nm};
  return run_batch(tp_hmu_work, tp_hmu, n, 3, in, in_size, 1, out, out_size);
}
