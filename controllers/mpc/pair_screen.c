/* The pair screen of a distributed team's Jacobi iteration (controllers/mpc/neighbours.py,
   screen_pairs): for every pair (i, j) of agents within the pruning radius, from their last
   shared positions X (n, H, 3), how their distance changes over the look-ahead and whether
   they come within agent i's radius at some step. One pass over the pairs, no temporaries:
   the numpy version built (M, N_D, 3) arrays for M pairs, most of them left out at once.

   change: -1 where d(N_D) - d(1) < -band (closing in), +1 where > band (opening), else 0.
   near:   1 where min_k ||X_i,k - X_j,k|| < radius[i], k = 1..N_D.
   Each pair on its own: the pairs are shared among `threads` threads. */

#include <math.h>
#include <stddef.h>
#include <string.h>

void mjd_screen_pairs(long m, int horizon, int n_d, const double *x, const long *mine,
                      const long *theirs, double band, const double *radius,
                      signed char *change, unsigned char *near, int threads) {
#pragma omp parallel for num_threads(threads) schedule(static) if (threads > 1)
  for (long p = 0; p < m; p++) {
    const double *a = x + 3 * (size_t)horizon * mine[p];
    const double *b = x + 3 * (size_t)horizon * theirs[p];
    double closest = INFINITY, ends[2];
    for (int k = 0; k < n_d; k++) {
      const double rx = a[3 * k] - b[3 * k], ry = a[3 * k + 1] - b[3 * k + 1],
                   rz = a[3 * k + 2] - b[3 * k + 2];
      const double d2 = rx * rx + ry * ry + rz * rz;
      if (d2 < closest) closest = d2;
      if (k == 0) ends[0] = sqrt(d2);
      if (k == n_d - 1) ends[1] = sqrt(d2);
    }
    const double c = ends[1] - ends[0];
    change[p] = c < -band ? -1 : (c > band ? 1 : 0);
    near[p] = sqrt(closest) < radius[mine[p]];
  }
}

/* What a team takes from the screen, agent by agent (neighbours.gather_pairs): for agent i,
   its pairs offsets[i] .. offsets[i+1]-1, holding[i] = some pair's change is 0, closes[i] =
   some pair's change is -1, and the pairs that came near, in order, gathered as (agent,
   neighbour, change) into at, theirs_near, change_near; returns how many. One pass over the
   bytes the screen wrote, instead of numpy's weighted counts and index arrays. */
long mjd_gather_pairs(long n, const long *offsets, const long *theirs, const signed char *change,
                      const unsigned char *near, unsigned char *holding, unsigned char *closes,
                      long *at, long *theirs_near, signed char *change_near) {
  long k = 0;
  for (long i = 0; i < n; i++) {
    unsigned char hold = 0, close = 0;
    for (long p = offsets[i]; p < offsets[i + 1]; p++) {
      hold |= change[p] == 0;
      close |= change[p] < 0;
      if (near[p]) {
        at[k] = i;
        theirs_near[k] = theirs[p];
        change_near[k] = change[p];
        k++;
      }
    }
    holding[i] = hold;
    closes[i] = close;
  }
  return k;
}

/* The rows of the m screened pairs (formulation.pair_planes, then the shift, in the same
   operations in the same order as the numpy version, so the same numbers): for pair p of
   agent i = at[p] and neighbour j = theirs[p], at step k,
     rows[p, k] = (X_j,k + shift_i, n, b),  n = (rel + bias) / |rel + bias|, rel = X_i,k - X_j,k,
     bias = right_hand / 2 (left_j - left_i) where the pair closes in (0 otherwise),
     b = n'(X_i,k + X_j,k) / 2 + D_s / 2,
   and keep[p]: whether some move within reach[i] of i's path can enter the plane or the
   collision term at some step (distributed.py, _can_matter). The kept pairs' rows are written
   one after the other from rows[0] (pair order kept; rows has room for all m); returns how
   many were kept. On several threads each takes a contiguous share of the pairs, writes its
   kept rows from its share's first row, and the shares are closed up after: the same rows. */
long mjd_pair_rows(long m, int horizon, int n_d, const double *x, const long *at,
                   const long *theirs, const double *shift, const double *left,
                   const signed char *closes, double right_hand, double half_d_s, double d_eff,
                   const double *reach, double *rows, unsigned char *keep, int threads) {
  const double half_rh = 0.5 * right_hand;
  const size_t stride = 7 * (size_t)n_d; /* numbers per pair */
  if (threads < 1) threads = 1;
  if (threads > 64) threads = 64;
  long kept_by[64] = {0}, from[65];
  for (int t = 0; t <= threads; t++) from[t] = m * t / threads;
#pragma omp parallel for num_threads(threads) schedule(static, 1) if (threads > 1)
  for (int t = 0; t < threads; t++) {
    long kept = from[t];
    for (long p = from[t]; p < from[t + 1]; p++) {
      const long i = at[p], j = theirs[p];
      const double *a = x + 3 * (size_t)horizon * i, *b = x + 3 * (size_t)horizon * j;
      const int tilt = right_hand > 0.0;
      const double on = closes[p] < 0 ? 1.0 : 0.0;
      const double bias0 = tilt ? half_rh * (left[3 * j] - left[3 * i]) * on : 0.0;
      const double bias1 = tilt ? half_rh * (left[3 * j + 1] - left[3 * i + 1]) * on : 0.0;
      const double bias2 = tilt ? half_rh * (left[3 * j + 2] - left[3 * i + 2]) * on : 0.0;
      const double s0 = shift[3 * i], s1 = shift[3 * i + 1], s2 = shift[3 * i + 2];
      int matters = 0;
      /* each number a scalar of its own: written into small arrays, they were stored and
         loaded back two at a time, which the store forwarding could not serve */
      for (int k = 0; k < n_d; k++) {
        const double *xi = a + 3 * k, *xj = b + 3 * k;
        double *out = rows + stride * kept + 7 * k; /* overwritten unless kept */
        double r0 = xi[0] - xj[0], r1 = xi[1] - xj[1], r2 = xi[2] - xj[2];
        if (tilt) {
          r0 = r0 + bias0;
          r1 = r1 + bias1;
          r2 = r2 + bias2;
        }
        const double norm = sqrt(r0 * r0 + r1 * r1 + r2 * r2);
        const int apart = norm > 1e-9;
        const double n0 = apart ? r0 / norm : 0.0, n1 = apart ? r1 / norm : 0.0,
                     n2 = apart ? r2 / norm : 1.0;
        double plane_b = 0.0;
        plane_b += n0 * (0.5 * (xi[0] + xj[0]));
        plane_b += n1 * (0.5 * (xi[1] + xj[1]));
        plane_b += n2 * (0.5 * (xi[2] + xj[2]));
        plane_b = plane_b + half_d_s;
        const double o0 = xj[0] + s0, o1 = xj[1] + s1, o2 = xj[2] + s2;
        out[0] = o0;
        out[1] = o1;
        out[2] = o2;
        out[3] = n0;
        out[4] = n1;
        out[5] = n2;
        out[6] = plane_b;
        const double c_plane = n0 * xi[0] + n1 * xi[1] + n2 * xi[2] - plane_b;
        const double dx = o0 - xi[0], dy = o1 - xi[1], dz = o2 - xi[2];
        const double dist = sqrt(dx * dx + dy * dy + dz * dz);
        if (c_plane < reach[i] || dist < d_eff + reach[i]) matters = 1;
      }
      keep[p] = matters;
      kept += matters;
    }
    kept_by[t] = kept - from[t];
  }
  long kept = kept_by[0];
  for (int t = 1; t < threads; t++) {
    if (kept != from[t])
      memmove(rows + stride * kept, rows + stride * from[t], stride * kept_by[t] * sizeof(double));
    kept += kept_by[t];
  }
  return kept;
}

/* The neighbours of n points within radius (neighbours.neighbours_within): a uniform grid of
   cells of side radius, each point's candidates the points of the 27 cells around its own,
   the same squared distance as numpy's ((p_i - p_j)^2).sum() compared with r2 = radius^2.
   Writes per point its sorted neighbours into indices[offsets[i] .. offsets[i+1]) while they
   fit in capacity; returns the number of neighbours in all (the caller retries with that
   capacity where it is larger), or -1 when memory ran out. */

#include <stdlib.h>

typedef struct {
  long key, index;
} mjd_cell_entry;

static int by_key(const void *a, const void *b) {
  const mjd_cell_entry *x = a, *y = b;
  if (x->key != y->key) return x->key < y->key ? -1 : 1;
  return (x->index > y->index) - (x->index < y->index);
}

static int by_value(const void *a, const void *b) {
  const long x = *(const long *)a, y = *(const long *)b;
  return (x > y) - (x < y);
}

long mjd_neighbours(long n, const double *points, double radius, double r2, long *offsets,
                    long *indices, long capacity) {
  long *cell = malloc((size_t)(3 * n + 1) * sizeof(long));
  mjd_cell_entry *sorted = malloc((size_t)(n + 1) * sizeof(mjd_cell_entry));
  long *found = malloc((size_t)(n + 1) * sizeof(long));
  const long words = (n + 63) / 64;
  unsigned long long *bits = calloc((size_t)words + 1, sizeof *bits); /* NULL: qsort only */
  if (!cell || !sorted || !found) {
    free(cell);
    free(sorted);
    free(found);
    free(bits);
    return -1;
  }
  long lo[3] = {0, 0, 0}, extent[3] = {1, 1, 1};
  for (long i = 0; i < n; i++)
    for (int c = 0; c < 3; c++) {
      cell[3 * i + c] = (long)floor(points[3 * i + c] / radius);
      if (i == 0 || cell[3 * i + c] < lo[c]) lo[c] = cell[3 * i + c];
    }
  for (long i = 0; i < n; i++)
    for (int c = 0; c < 3; c++)
      if (cell[3 * i + c] - lo[c] + 1 > extent[c]) extent[c] = cell[3 * i + c] - lo[c] + 1;
  for (long i = 0; i < n; i++) {
    sorted[i].key = ((cell[3 * i] - lo[0]) * extent[1] + (cell[3 * i + 1] - lo[1])) * extent[2] +
                    (cell[3 * i + 2] - lo[2]);
    sorted[i].index = i;
  }
  qsort(sorted, (size_t)n, sizeof *sorted, by_key);
  long total = 0;
  offsets[0] = 0;
  for (long i = 0; i < n; i++) {
    long count = 0;
    const double *pi = points + 3 * i;
    for (int dx = -1; dx <= 1; dx++)
      for (int dy = -1; dy <= 1; dy++)
        for (int dz = -1; dz <= 1; dz++) {
          const long c[3] = {cell[3 * i] - lo[0] + dx, cell[3 * i + 1] - lo[1] + dy,
                             cell[3 * i + 2] - lo[2] + dz};
          if (c[0] < 0 || c[1] < 0 || c[2] < 0 || c[0] >= extent[0] || c[1] >= extent[1] ||
              c[2] >= extent[2])
            continue;
          const long key = (c[0] * extent[1] + c[1]) * extent[2] + c[2];
          long a = 0, b = n; /* the first entry with this key */
          while (a < b) {
            const long mid = a + (b - a) / 2;
            if (sorted[mid].key < key) a = mid + 1; else b = mid;
          }
          for (long s = a; s < n && sorted[s].key == key; s++) {
            const long j = sorted[s].index;
            if (j == i) continue;
            const double *pj = points + 3 * j;
            const double ex = pi[0] - pj[0], ey = pi[1] - pj[1], ez = pi[2] - pj[2];
            if (ex * ex + ey * ey + ez * ez <= r2) found[count++] = j;
          }
        }
    if (bits && words <= 2 * count + 64) { /* sorted through a bitmap: O(n / 64 + count) */
      long first = n, last = -1;
      for (long k = 0; k < count; k++) {
        bits[found[k] >> 6] |= 1ULL << (found[k] & 63);
        if (found[k] < first) first = found[k];
        if (found[k] > last) last = found[k];
      }
      long k = 0;
      for (long w = first >> 6; count && w <= last >> 6; w++) {
        while (bits[w]) {
          found[k++] = 64 * w + __builtin_ctzll(bits[w]);
          bits[w] &= bits[w] - 1;
        }
      }
    } else {
      qsort(found, (size_t)count, sizeof *found, by_value);
    }
    for (long k = 0; k < count; k++)
      if (total + k < capacity) indices[total + k] = found[k];
    total += count;
    offsets[i + 1] = total;
  }
  free(cell);
  free(sorted);
  free(found);
  free(bits);
  return total;
}
