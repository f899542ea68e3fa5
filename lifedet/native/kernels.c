/* lifedet's compiled kernels: the valid envelope of a rule-compliant policy and the dense lower
   backup of the ruled solver (see lifedet/native/__init__.py for what each computes and its
   numpy twin). Built with the package by setup.py as the extension lifedet.native._kernels and
   loaded through ctypes; never compiled at run time or read from a cache folder.

   LIFEDET_CFLAGS: -O2 -ffp-contract=off -std=c99 */
/* -ffp-contract=off: no fused multiply-adds, so every sum and product is numpy's to the bit.
   setup.py reads the flags from the line above and compiles in LIFEDET_KERNEL_DIGEST, the sha256
   of this file: the loader uses the library only if it matches the kernels.c beside it. */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#ifndef LIFEDET_KERNEL_DIGEST
#define LIFEDET_KERNEL_DIGEST "unknown"
#endif

const char *lifedet_kernel_digest(void) { return LIFEDET_KERNEL_DIGEST; }

#define CROSS_ULPS 8.0 /* lifedet.policy.CROSS_ULPS */

/* np.spacing for x >= 0 */
static double spacing(double x) { return nextafter(x, INFINITY) - x; }

/* the position in idx[0..n) of the lowest row (the first of equal rows, as np.argmin) */
static int64_t lowest(const int64_t *idx, int64_t n, const int64_t *rows)
{
    int64_t best = 0;
    for (int64_t i = 1; i < n; i++)
        if (rows[idx[i]] < rows[idx[best]]) best = i;
    return idx[best];
}

/* valid_envelope's best_at: the lines of idx[0..n) maximal at b = e, written to out (in the
   order of idx); returns their number. v: scratch of n doubles. */
static int64_t best_at(const int64_t *idx, int64_t n, double e, const double *a0, const double *a1,
                       const double *sl, double *v, int64_t *out)
{
    double vmax = -INFINITY, m0 = 0.0, ms = 0.0;
    for (int64_t i = 0; i < n; i++) {
        int64_t r = idx[i];
        v[i] = a0[r] + sl[r] * e;
        if (v[i] > vmax) vmax = v[i];
        if (fabs(a0[r]) > m0) m0 = fabs(a0[r]);
        if (fabs(sl[r]) > ms) ms = fabs(sl[r]);
    }
    double err = 4.0 * (spacing(m0) + spacing(ms * (e > 1e-300 ? e : 1e-300)));
    double cut = vmax - err;
    int64_t k = 0;
    for (int64_t i = 0; i < n; i++)
        if (v[i] >= cut) out[k++] = idx[i];
    if (k == 1) return 1;
    int64_t m = out[0];
    double dmax = -INFINITY;
    for (int64_t i = 0; i < k; i++) {
        int64_t r = out[i];
        v[i] = (a0[r] - a0[m]) * (1.0 - e) + (a1[r] - a1[m]) * e;
        if (v[i] > dmax) dmax = v[i];
    }
    int64_t j = 0;
    for (int64_t i = 0; i < k; i++)
        if (v[i] == dmax) out[j++] = out[i];
    return j;
}

static int cmp_double(const void *p, const void *q)
{
    double a = *(const double *)p, b = *(const double *)q;
    return (a > b) - (a < b);
}

/* lifedet.policy.valid_envelope of the n lines (a0, a1) valid on [lo, hi] with row labels rows
   (every array indexed 0..n-1). Writes up to cap points, point rows and open rows; returns the
   number of points, -(needed) when cap is too small (call again with more room), or 0 when a
   belief has no valid line. */
int64_t valid_envelope(int64_t n, const double *a0, const double *a1, const double *lo, const double *hi,
                       const int64_t *rows, int64_t cap, double *points, int64_t *point_row, int64_t *open_row)
{
    double *sl = malloc(sizeof(double) * (size_t)(n + 1));
    double *v = malloc(sizeof(double) * (size_t)(n + 1));
    double *ends = malloc(sizeof(double) * (size_t)(2 * n + 2));
    double *cross = malloc(sizeof(double) * (size_t)(n + 1));
    int64_t *at = malloc(sizeof(int64_t) * (size_t)(n + 1));
    int64_t *seg = malloc(sizeof(int64_t) * (size_t)(n + 1));
    int64_t *sub = malloc(sizeof(int64_t) * (size_t)(n + 2));
    int64_t *sub2 = malloc(sizeof(int64_t) * (size_t)(n + 2));
    int64_t np_ = 0, no = 0, result = 0;
    if (!sl || !v || !ends || !cross || !at || !seg || !sub || !sub2) goto done;
    for (int64_t i = 0; i < n; i++) sl[i] = a1[i] - a0[i];
    int64_t E = 0;
    ends[E++] = 0.0;
    ends[E++] = 1.0;
    for (int64_t i = 0; i < n; i++) { ends[E++] = lo[i]; ends[E++] = hi[i]; }
    qsort(ends, (size_t)E, sizeof(double), cmp_double);
    int64_t u = 0;
    for (int64_t i = 0; i < E; i++) {
        if (u > 0 && ends[i] == ends[u - 1]) continue;
        ends[u++] = ends[i];
    }
    E = 0;
    for (int64_t i = 0; i < u; i++)
        if (ends[i] >= 0.0 && ends[i] <= 1.0) ends[E++] = ends[i];
#define PUSH_POINT(p, r) do { if (np_ < cap) { points[np_] = (p); point_row[np_] = (r); } np_++; } while (0)
#define PUSH_OPEN(r) do { if (no < cap) open_row[no] = (r); no++; } while (0)
    for (int64_t k = 0; k < E; k++) {
        double e = ends[k];
        int64_t na = 0;
        for (int64_t i = 0; i < n; i++)
            if (lo[i] <= e && e <= hi[i]) at[na++] = i;
        if (na == 0) goto done;
        int64_t nb = best_at(at, na, e, a0, a1, sl, v, sub);
        PUSH_POINT(e, rows[lowest(sub, nb, rows)]);
        if (k == E - 1) break;
        double s1 = ends[k + 1];
        int64_t ns = 0;
        for (int64_t i = 0; i < n; i++)
            if (lo[i] <= e && hi[i] >= s1) seg[ns++] = i;
        if (ns == 0) goto done;
        nb = best_at(seg, ns, e, a0, a1, sl, v, sub);
        double smax = -INFINITY;
        for (int64_t i = 0; i < nb; i++) if (sl[sub[i]] > smax) smax = sl[sub[i]];
        int64_t nt = 0;
        for (int64_t i = 0; i < nb; i++) if (sl[sub[i]] == smax) sub2[nt++] = sub[i];
        int64_t cur = lowest(sub2, nt, rows);
        double b = e;
        for (;;) {
            double nxt = INFINITY;
            int64_t nok = 0;
            for (int64_t i = 0; i < ns; i++) {
                int64_t r = seg[i];
                if (!(sl[r] > sl[cur])) continue;
                double c = (a0[cur] - a0[r]) / (sl[r] - sl[cur]);
                if (c > b && c < s1) {
                    cross[nok] = c;
                    at[nok++] = r; /* at: the lines crossing cur ahead, with their crossings */
                    if (c < nxt) nxt = c;
                }
            }
            PUSH_OPEN(rows[cur]);
            if (nok == 0) break;
            double near = nxt + CROSS_ULPS * spacing(nxt);
            int64_t nc = 0, nx = 0;
            for (int64_t i = 0; i < nok; i++) {
                if (cross[i] <= near) sub[nc++] = at[i];
                if (cross[i] == nxt) sub2[nx++] = at[i];
            }
            sub2[nx++] = cur;
            PUSH_POINT(nxt, rows[lowest(sub2, nx, rows)]);
            int64_t nt2 = best_at(sub, nc, s1, a0, a1, sl, v, sub2);
            if (nt2 > 1) {
                memcpy(sub, sub2, sizeof(int64_t) * (size_t)nt2);
                nt2 = best_at(sub, nt2, nxt, a0, a1, sl, v, sub2);
            }
            cur = lowest(sub2, nt2, rows);
            b = nxt;
        }
    }
    PUSH_OPEN(no > 0 && no <= cap ? open_row[no - 1] : 0);
#undef PUSH_POINT
#undef PUSH_OPEN
    result = (np_ > cap || no > cap) ? -(np_ > no ? np_ : no) : np_;
done:
    free(sl); free(v); free(ends); free(cross); free(at); free(seg); free(sub); free(sub2);
    return result;
}

/* the row of the best line valid at q among the lines of a ValidLower, as ValidLower.best:
   np.argmax over the values with -inf where a line is not valid (the first maximum; row 0
   when none is valid) */
static int64_t best_valid(int64_t V, const double *vec, const double *vlo, const double *vhi, double q)
{
    int64_t best = 0;
    double bv = 0.0;
    for (int64_t r = 0; r < V; r++) {
        double val = (vlo[r] <= q && q <= vhi[r]) ? vec[2 * r] * (1.0 - q) + vec[2 * r + 1] * q : -INFINITY;
        if (r == 0 || val > bv) { best = r; bv = val; }
    }
    return best;
}

/* RuledSarsop._lookup: the row of the best valid line at q, by binary search in the valid
   envelope (pts, prow, orow; P points); a row whose interval misses q (rounding at an end) is
   recomputed by best_valid */
static int64_t lookup(int64_t P, const double *pts, const int64_t *prow, const int64_t *orow,
                      int64_t V, const double *vec, const double *vlo, const double *vhi, double q)
{
    int64_t a = 0, b = P; /* np.searchsorted(pts, q, side="left") */
    while (a < b) {
        int64_t m = a + (b - a) / 2;
        if (pts[m] < q) a = m + 1; else b = m;
    }
    int64_t kc = a < P - 1 ? a : P - 1;
    int64_t row = pts[kc] == q ? prow[kc] : orow[a > 0 ? a - 1 : 0];
    if (!(vlo[row] <= q && q <= vhi[row])) row = best_valid(V, vec, vlo, vhi, q);
    return row;
}

/* The informative-instrument branch of RuledSarsop._dense_backup at n beliefs (log-odds lb):
   per belief i the plan "take the instrument, then after outcome o the successor's best valid
   line at the posterior": alpha[i] = R + gamma * sum_o S[o] * vec[row(i, o)] (summed in
   outcome order, as np.cumsum), and its validity [lo[i], hi[i]]: lo0/hi0 narrowed by the
   pre-images of the rows' intervals under the finite shifts (llo, lhi: the rows' interval ends
   in log-odds). Returns 0. */
int64_t dense_instrument(int64_t n, const double *lb, int64_t G, const double *llr, const double *S,
                         const uint8_t *fin, int64_t P, const double *pts, const int64_t *prow,
                         const int64_t *orow, int64_t V, const double *vec, const double *vlo,
                         const double *vhi, const double *llo, const double *lhi, double R0, double R1,
                         double gamma, double lo0, double hi0, double *alpha, double *lo, double *hi)
{
    for (int64_t i = 0; i < n; i++) {
        double s0 = 0.0, s1 = 0.0, mlo = -INFINITY, mhi = INFINITY;
        for (int64_t o = 0; o < G; o++) {
            double post = 1.0 / (1.0 + exp(-(lb[i] + llr[o])));
            int64_t r = lookup(P, pts, prow, orow, V, vec, vlo, vhi, post);
            double t0 = S[2 * o] * vec[2 * r], t1 = S[2 * o + 1] * vec[2 * r + 1];
            if (o == 0) { s0 = t0; s1 = t1; } else { s0 += t0; s1 += t1; }
            if (fin[o]) {
                double a = llo[r] - llr[o], b = lhi[r] - llr[o];
                if (a > mlo) mlo = a;
                if (b < mhi) mhi = b;
            }
        }
        alpha[2 * i] = R0 + gamma * s0;
        alpha[2 * i + 1] = R1 + gamma * s1;
        double elo = 1.0 / (1.0 + exp(-mlo)), ehi = 1.0 / (1.0 + exp(-mhi));
        lo[i] = lo0 > elo ? lo0 : elo;
        hi[i] = hi0 < ehi ? hi0 : ehi;
    }
    return 0;
}

/* lifedet.solvers.windows.Windows._after_outcomes: per level k < L, centre i the plan "take the
   instrument, then after outcome o the best child vector valid on the whole image window
   [mid - r_k, mid + r_k], mid = C[i] + llr[o]", the candidates in this order, a later one only if
   strictly better at the posterior post[i, o]:
     the child's best vector at the posterior (row rows[i, o]; validity elo/ehi in log-odds),
     the child's blind vectors (bvec, blo, bhi),
     the child's level-(k + 1) window plan at the centre idx[i, o] (where exists[i, o]).
   alpha[k, i] = R + gamma * sum_o S[o] * child (summed in outcome order), and the validity in
   log-odds over the finite outcomes: max_o(child lo - llr[o]), min_o(child hi - llr[o]); +inf /
   -inf when an outcome has no valid child. */
void window_plans(int64_t L, int64_t M, int64_t G, const double *mid, const double *post,
                  const double *r, const int64_t *rows, const double *vec, const double *elo,
                  const double *ehi, int64_t nb, const double *bvec, const double *blo,
                  const double *bhi, const int64_t *idx, const uint8_t *exists, const uint8_t *wok,
                  const double *walpha, const double *wllo, const double *wlhi, const double *S,
                  const uint8_t *fin, const double *llr, double R0, double R1, double gamma,
                  double *alpha, double *llo, double *lhi)
{
    for (int64_t k = 0; k < L; k++) {
        for (int64_t i = 0; i < M; i++) {
            double s0 = 0.0, s1 = 0.0, mlo = -INFINITY, mhi = INFINITY;
            int bad = 0;
            for (int64_t o = 0; o < G; o++) {
                int64_t io = i * G + o;
                double q = post[io], il = mid[io] - r[k], ih = mid[io] + r[k];
                double best = -INFINITY, c0 = 0.0, c1 = 0.0, cl = INFINITY, ch = -INFINITY;
                int64_t w = rows[io];
                if (elo[w] <= il && ih <= ehi[w]) {
                    double v = vec[2 * w] * (1.0 - q) + vec[2 * w + 1] * q;
                    if (v > best) { best = v; c0 = vec[2 * w]; c1 = vec[2 * w + 1]; cl = elo[w]; ch = ehi[w]; }
                }
                for (int64_t t = 0; t < nb; t++) {
                    if (!(blo[t] <= il && ih <= bhi[t])) continue;
                    double v = bvec[2 * t] * (1.0 - q) + bvec[2 * t + 1] * q;
                    if (v > best) { best = v; c0 = bvec[2 * t]; c1 = bvec[2 * t + 1]; cl = blo[t]; ch = bhi[t]; }
                }
                if (k + 1 < L && exists[io]) {
                    int64_t j = (k + 1) * M + idx[io];
                    if (wok[j] && wllo[j] <= il && ih <= wlhi[j]) {
                        double v = walpha[2 * j] * (1.0 - q) + walpha[2 * j + 1] * q;
                        if (v > best) { best = v; c0 = walpha[2 * j]; c1 = walpha[2 * j + 1]; cl = wllo[j]; ch = wlhi[j]; }
                    }
                }
                if (best == -INFINITY) bad = 1;
                double t0 = S[2 * o] * c0, t1 = S[2 * o + 1] * c1;
                if (o == 0) { s0 = t0; s1 = t1; } else { s0 += t0; s1 += t1; }
                if (fin[o]) {
                    double a = cl - llr[o], b = ch - llr[o];
                    if (a > mlo) mlo = a;
                    if (b < mhi) mhi = b;
                }
            }
            int64_t ki = k * M + i;
            alpha[2 * ki] = R0 + gamma * s0;
            alpha[2 * ki + 1] = R1 + gamma * s1;
            llo[ki] = bad ? INFINITY : mlo;
            lhi[ki] = bad ? -INFINITY : mhi;
        }
    }
}
