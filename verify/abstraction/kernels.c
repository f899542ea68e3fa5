/* The verifier's compiled kernels (see verify/abstraction/native.py for what each computes and
   its numpy twin). Built with the package by setup.py as the extension verify.abstraction._kernels
   and loaded through ctypes; never compiled at run time or read from a cache folder.

   LIFEDET_CFLAGS: -O2 -ffp-contract=off -std=c99 */
/* -ffp-contract=off: no fused multiply-adds, so every sum and product is numpy's to the bit.
   setup.py reads the flags from the line above and compiles in LIFEDET_KERNEL_DIGEST, the sha256
   of this file: native.py loads the library only if it matches the kernels.c beside it. */
#include <math.h>
#include <stddef.h>
#include <stdint.h>

/* Hyperedges h0..h1-1 of one source: hyperedge h has end probabilities plo[h], phi[h] and the
   target run tgt[ts[h]..ts[h+1]-1] (+ off, the level of a counter product). The two end sums
   of the lower and upper operators, then the outward rounding, written to *lo and *hi.
   kind == NULL: every hyperedge keeps off; else off is chosen per hyperedge (see below). */
static void one_source(int64_t h0, int64_t h1, const int32_t *ts, const int32_t *tgt,
                       const int8_t *kind, int64_t j, int64_t k, int64_t C,
                       const double *plo, const double *phi, const double *L, const double *U,
                       double rel_lo, double rel_hi, double absolute, double *out_lo, double *out_hi)
{
    double alo = 0.0, blo = 0.0, ahi = 0.0, bhi = 0.0;
    int some = 0;
    for (int64_t h = h0; h < h1; h++) {
        /* counter product: an outcome (kind 0) counts up to k, silent (1) keeps the level,
           anything else starts a new sample (level 0); 64-bit: (k + 1)·C may pass 2^31 */
        int64_t off = kind == NULL ? 0 : (kind[h] == 0 ? (j + 1 < k ? j + 1 : k) : (kind[h] == 1 ? j : 0)) * C;
        int64_t t = ts[h], e = ts[h + 1];
        double mlo = L[tgt[t] + off], mhi = U[tgt[t] + off];
        for (t = t + 1; t < e; t++) {
            double l = L[tgt[t] + off], u = U[tgt[t] + off];
            if (l < mlo) mlo = l;
            if (u > mhi) mhi = u;
        }
        alo += plo[h] * mlo; blo += phi[h] * mlo;
        ahi += plo[h] * mhi; bhi += phi[h] * mhi;
        if (mhi != 0.0) some = 1;
    }
    double lo = alo < blo ? alo : blo;
    double hi = ahi > bhi ? ahi : bhi;
    lo = nextafter(lo * (1.0 - rel_lo) - absolute, -INFINITY);
    *out_lo = lo > 0.0 ? lo : 0.0;
    *out_hi = some ? nextafter(hi * (1.0 + rel_hi) + absolute, INFINITY) : 0.0;
}

/* One application of the lower and upper interval operators to n sources whose hyperedges
   were copied into a block: source i has the local hyperedges hptr[i]..hptr[i+1]-1. */
void interval_apply(int64_t n, const int64_t *hptr, const int32_t *ts, const int32_t *tgt,
                    const double *plo, const double *phi, const double *L, const double *U,
                    double rel_lo, double rel_hi, double absolute, double *out_lo, double *out_hi)
{
    for (int64_t i = 0; i < n; i++)
        one_source(hptr[i], hptr[i + 1], ts, tgt, NULL, 0, 0, 0, plo, phi, L, U,
                   rel_lo, rel_hi, absolute, out_lo + i, out_hi + i);
}

/* The same for the cells cells[0..n-1], reading the abstraction's own arrays: the
   hyperedges of cell c are hstart[c]..hstart[c+1]-1. Nothing is copied per block. */
void interval_apply_cells(int64_t n, const int64_t *cells, const int64_t *hstart,
                          const int32_t *tstart, const int32_t *tgt,
                          const double *plo, const double *phi, const double *L, const double *U,
                          double rel_lo, double rel_hi, double absolute,
                          double *out_lo, double *out_hi)
{
    for (int64_t i = 0; i < n; i++)
        one_source(hstart[cells[i]], hstart[cells[i] + 1], tstart, tgt, NULL, 0, 0, 0, plo, phi,
                   L, U, rel_lo, rel_hi, absolute, out_lo + i, out_hi + i);
}

/* Breadth-first reachability from starts[0..n-1] along the hyperedges' targets, into
   mask (0/1, zero on entry, starts not yet marked); queue has room for every node. With
   kind != NULL the graph is the counter product of the abstraction (nodes j*C + c, levels
   as in one_source). Returns the number of nodes marked. */
int64_t reach(int64_t n, const int64_t *starts, int64_t C, int64_t k, const int64_t *hstart,
              const int8_t *kind, const int32_t *tstart, const int32_t *tgt, uint8_t *mask,
              int64_t *queue)
{
    int64_t head = 0, tail = 0;
    for (int64_t i = 0; i < n; i++)
        if (!mask[starts[i]]) { mask[starts[i]] = 1; queue[tail++] = starts[i]; }
    while (head < tail) {
        int64_t v = queue[head++];
        int64_t j = kind == NULL ? 0 : v / C, c = kind == NULL ? v : v % C;
        for (int64_t h = hstart[c]; h < hstart[c + 1]; h++) {
            int64_t off = kind == NULL ? 0 : (kind[h] == 0 ? (j + 1 < k ? j + 1 : k) : (kind[h] == 1 ? j : 0)) * C;
            for (int64_t t = tstart[h]; t < tstart[h + 1]; t++) {
                int64_t w = tgt[t] + off;
                if (!mask[w]) { mask[w] = 1; queue[tail++] = w; }
            }
        }
    }
    return tail;
}

/* Cells from which some cell with mask[c] = 1 is reachable (marked in mask, which holds the
   targets on entry): the reversed edges as a CSR built in rev_ptr (C + 1) and rev (one entry
   per edge), then a breadth-first search backwards; queue has room for C cells. */
void reach_back(int64_t C, const int64_t *hstart, const int32_t *tstart, const int32_t *tgt,
                int64_t *rev_ptr, int32_t *rev, uint8_t *mask, int64_t *queue)
{
    for (int64_t c = 0; c <= C; c++) rev_ptr[c] = 0;
    for (int64_t c = 0; c < C; c++)
        for (int64_t t = tstart[hstart[c]]; t < tstart[hstart[c + 1]]; t++) rev_ptr[tgt[t] + 1]++;
    for (int64_t c = 0; c < C; c++) rev_ptr[c + 1] += rev_ptr[c];
    for (int64_t c = 0; c < C; c++)  /* fill, using queue as the write positions */
        queue[c] = rev_ptr[c];
    for (int64_t c = 0; c < C; c++)
        for (int64_t t = tstart[hstart[c]]; t < tstart[hstart[c + 1]]; t++) rev[queue[tgt[t]]++] = (int32_t)c;
    int64_t head = 0, tail = 0;
    for (int64_t c = 0; c < C; c++) if (mask[c]) queue[tail++] = c;
    while (head < tail) {
        int64_t w = queue[head++];
        for (int64_t i = rev_ptr[w]; i < rev_ptr[w + 1]; i++)
            if (!mask[rev[i]]) { mask[rev[i]] = 1; queue[tail++] = rev[i]; }
    }
}

/* Strongly connected components of the graph on the cells with inner = 1 whose edges are the
   hyperedges' targets w with inner[w] = 1 and cut[w] = 0 (iterative Tarjan), and for each
   component its height in the condensation (0 for a sink, else 1 + the largest height of a
   successor: Tarjan emits a component after every component it reaches) and whether it is
   cyclic (more than one cell, or an edge within it). comp[c] = -1 off the inner cells.
   Scratch: ix, low, stack, node, next_h (C entries each), pos (C), onstack (C). Returns the
   number of components. */
int64_t scc_heights(int64_t C, const int64_t *hstart, const int32_t *tstart, const int32_t *tgt,
                    const uint8_t *inner, const uint8_t *cut, int32_t *comp, int32_t *height,
                    uint8_t *cyclic, int32_t *ix, int32_t *low, int32_t *stack, int32_t *node,
                    int64_t *next_h, int64_t *pos, uint8_t *onstack)
{
    int64_t n_comp = 0, counter = 0, top = 0;
    for (int64_t c = 0; c < C; c++) { ix[c] = -1; comp[c] = -1; onstack[c] = 0; }
    for (int64_t root = 0; root < C; root++) {
        if (!inner[root] || ix[root] >= 0) continue;
        int64_t sp = 0;
        node[sp] = (int32_t)root; next_h[sp] = hstart[root];
        pos[sp] = hstart[root] < hstart[root + 1] ? tstart[hstart[root]] : 0; sp++;
        ix[root] = low[root] = (int32_t)counter++; stack[top++] = (int32_t)root; onstack[root] = 1;
        while (sp > 0) {
            int64_t v = node[sp - 1], h = next_h[sp - 1], t = pos[sp - 1];
            int pushed = 0;
            while (h < hstart[v + 1] && !pushed) {
                int64_t end = tstart[h + 1];
                while (t < end) {
                    int64_t w = tgt[t++];
                    if (!inner[w] || cut[w]) continue;
                    if (ix[w] < 0) {
                        next_h[sp - 1] = h; pos[sp - 1] = t;
                        node[sp] = (int32_t)w; next_h[sp] = hstart[w];
                        pos[sp] = hstart[w] < hstart[w + 1] ? tstart[hstart[w]] : 0; sp++;
                        ix[w] = low[w] = (int32_t)counter++; stack[top++] = (int32_t)w; onstack[w] = 1;
                        pushed = 1;
                        break;
                    }
                    if (onstack[w] && ix[w] < low[v]) low[v] = ix[w];
                }
                if (!pushed) { h++; if (h < hstart[v + 1]) t = tstart[h]; }
            }
            if (pushed) continue;
            if (low[v] == ix[v]) {  /* v roots a component: pop it, then its height */
                int64_t first = top;
                do { first--; comp[stack[first]] = (int32_t)n_comp; onstack[stack[first]] = 0; }
                while (stack[first] != v);
                int32_t hgt = 0; uint8_t cyc = (top - first) > 1;
                for (int64_t q = first; q < top; q++) {
                    int64_t x = stack[q];
                    for (int64_t g = hstart[x]; g < hstart[x + 1]; g++)
                        for (int64_t e = tstart[g]; e < tstart[g + 1]; e++) {
                            int64_t w = tgt[e];
                            if (!inner[w] || cut[w]) continue;
                            if (comp[w] == n_comp) cyc = 1;
                            else if (height[comp[w]] + 1 > hgt) hgt = height[comp[w]] + 1;
                        }
                }
                height[n_comp] = hgt; cyclic[n_comp] = cyc; n_comp++;
                top = first;
            }
            sp--;
            if (sp > 0) { int64_t u = node[sp - 1]; if (low[v] < low[u]) low[u] = low[v]; }
        }
    }
    return n_comp;
}

/* First index i of the sorted a[0..n-1] with a[i] >= v (right = 0) or a[i] > v (right = 1):
   numpy's searchsorted, side "left" / "right". */
static int64_t bsearch_side(const double *a, int64_t n, double v, int right)
{
    int64_t lo = 0, hi = n;
    while (lo < hi) {
        int64_t mid = lo + (hi - lo) / 2;
        if (right ? a[mid] <= v : a[mid] < v) lo = mid + 1; else hi = mid;
    }
    return lo;
}

/* The outcome hyperedges of an informative instrument from cells[0..n-1] (successor volumes
   xn[i]): for every cell and every outcome group g with positive probability somewhere in the
   cell (weights w0/w1 at both ends, group likelihoods S0/S1), the end probabilities and the run
   of cells of volume xn that the shifted, widened cell (lo + llr - eps, hi + llr + eps)
   overlaps, an infinite shift or a certainty cell going to the certainty cell of its side:
   `verify.abstraction.graph._expand` and `_image` operation for operation. Writes at most cap
   hyperedges (cap = 0: count only) and returns how many there are. */
int64_t expand_outcomes(int64_t n, const int64_t *cells, const int64_t *xn, const double *lo,
                        const double *hi, const int64_t *start, const double *w0l, const double *w1l,
                        const double *w0h, const double *w1h, int64_t G, const double *S0,
                        const double *S1, const double *llr, double eps, int64_t cap,
                        int32_t *src, int32_t *label, double *plo, double *phi, int64_t *first,
                        int64_t *last)
{
    const double FMAX = 1.7976931348623157e308;
    int64_t k = 0;
    for (int64_t i = 0; i < n; i++) {
        int64_t c = cells[i], x = xn[i], a = start[x], e = start[x + 1];
        int on0 = w0l[c] > 0.0 || w0h[c] > 0.0, on1 = w1l[c] > 0.0 || w1h[c] > 0.0;
        int certain = lo[c] == hi[c] && isinf(lo[c]);
        for (int64_t g = 0; g < G; g++) {
            if (!((on0 && S0[g] > 0.0) || (on1 && S1[g] > 0.0))) continue;
            if (k < cap) {
                double s = llr[g];
                double to_inf = isinf(s) ? (s > 0 ? 1.0 : -1.0) : (certain ? (lo[c] > 0 ? 1.0 : -1.0) : 0.0);
                int64_t f, l;
                if (to_inf < 0) { f = l = a; }
                else if (to_inf > 0) { f = l = e - 1; }
                else {
                    double u = lo[c] + s - eps, v = hi[c] + s + eps;
                    u = u < -FMAX ? -FMAX : (u > FMAX ? FMAX : u);
                    v = v < -FMAX ? -FMAX : (v > FMAX ? FMAX : v);
                    f = a + bsearch_side(hi + a, e - a, u, 0);
                    l = a + bsearch_side(lo + a, e - a, v, 1) - 1;
                }
                src[k] = (int32_t)c; label[k] = (int32_t)g;
                plo[k] = w0l[c] * S0[g] + w1l[c] * S1[g];
                phi[k] = w0h[c] * S0[g] + w1h[c] * S1[g];
                first[k] = f; last[k] = l;
            }
            k++;
        }
    }
    return k;
}

/* hit[i] = 1 if some target of hyperedge h[i] has R = 1 (the runs tgt[tstart[h]..]). */
void runs_any(int64_t n, const int64_t *h, const int32_t *tstart, const int32_t *tgt,
              const uint8_t *R, uint8_t *hit)
{
    for (int64_t i = 0; i < n; i++) {
        uint8_t any = 0;
        for (int64_t t = tstart[h[i]]; t < tstart[h[i] + 1] && !any; t++) any = R[tgt[t]];
        hit[i] = any;
    }
}

/* The same for nodes of the product of an abstraction (C cells) with a counter 0..k: node
   v = j*C + c has the hyperedges of cell c, targets moved to their level. Nothing of the
   product is stored. */
void interval_apply_product(int64_t n, const int64_t *nodes, int64_t C, int64_t k,
                            const int64_t *hstart, const int8_t *kind,
                            const int32_t *tstart, const int32_t *tgt,
                            const double *plo, const double *phi, const double *L, const double *U,
                            double rel_lo, double rel_hi, double absolute,
                            double *out_lo, double *out_hi)
{
    for (int64_t i = 0; i < n; i++) {
        int64_t j = nodes[i] / C, c = nodes[i] % C;
        one_source(hstart[c], hstart[c + 1], tstart, tgt, kind, j, k, C, plo, phi, L, U,
                   rel_lo, rel_hi, absolute, out_lo + i, out_hi + i);
    }
}

#ifndef LIFEDET_KERNEL_DIGEST
#define LIFEDET_KERNEL_DIGEST "unknown"
#endif
/* The sha256 of the kernels.c this library was built from (compared before any use). */
const char *lifedet_kernel_digest(void) { return LIFEDET_KERNEL_DIGEST; }
