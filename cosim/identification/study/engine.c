/* The study's time loops in C: the arithmetic of cosim.identification.fann.online_run and freerun_batch, with no
 * per-sample interpreter.
 *
 * The networks of a stack are independent: they run LANES at a time, one network per lane of a vector (GCC
 * vector extensions: SSE2 on any x86-64, AVX2 where the CPU has it, chosen at load time). Each lane computes
 * exactly what the scalar loop computes for its network, sum by sum in the same order; no multiply is fused
 * with its add (-ffp-contract=off), so the width of the vectors does not change a single bit. Padding (masked
 * units and regressor columns, whose weights are zero) is multiplied like the stacked numpy loop multiplies
 * it: a zero weight adds an exact zero while the network is finite, and a network that leaves the finite
 * range is caught by the same divergence test and frozen at zero weights.
 */

#include <math.h>
#include <stdbool.h>
#include <string.h>

#include "engine.h"

#define LANES 4
/* aligned like a double: the buffers come from numpy, whose allocations need not be vector-aligned */
typedef double vd __attribute__((vector_size(LANES * sizeof(double)), aligned(sizeof(double))));

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define WIDE __attribute__((target_clones("avx2", "default")))
#else
#define WIDE
#endif

/* every lane x (a macro: a function returning a vector would depend on the vector ABI of the target) */
#define splat(x) ((vd){(x), (x), (x), (x)})

/* the hidden activation of each lane and its slope (libm per lane: the same values as the scalar loop) */
static inline void hidden(const vd *a, int tanh_, vd *h, vd *slope) {
    for (int l = 0; l < LANES; l++) {
        double x = (*a)[l];
        if (tanh_) {
            double y = tanh(x);
            (*h)[l] = y;
            (*slope)[l] = 1.0 - y * y;
        } else {
            double y = exp(-x * x);
            (*h)[l] = y;
            (*slope)[l] = -2.0 * x * y;
        }
    }
}

/* Lane l of a block holds network b0 + l (lanes past the stack hold a network of zero weights that does
 * not learn, and are never written back). The weights are held lane by lane in the work buffer:
 * W1[j][c], b1[j], W2[i][j], b2[i], each a vector of LANES values. */
WIDE void cosim_online_run(const cosim_online_batch *o) {
    const long n_x = o->n_x, n_h = o->n_h, n_y = o->n_y, N = o->N;
    long *units = o->index, *cols = units + n_h;
    vd *W1 = (vd *)o->work, *b1 = W1 + n_h * n_x, *W2 = b1 + n_h, *b2 = W2 + n_y * n_h, *hm = b2 + n_y;
    vd *im = hm + n_h, *xv = im + n_x, *xm = xv + n_x, *h = xm + n_x, *dh = h + n_h, *delta = dh + n_h;
    vd *e = delta + n_h, *ge = e + n_y, *sq = ge + n_y;
    for (long b0 = 0; b0 < o->B; b0 += LANES) {
        const double *X[LANES], *T[LANES];
        vd gamma, on = splat(0.0), first = splat(0.0);
        bool shared = true;  /* every lane on the same sequence: one load per regressor entry */
        for (int l = 0; l < LANES; l++) {
            long b = b0 + l < o->B ? b0 + l : b0;
            long g = o->group ? o->group[b] : 0;
            X[l] = o->X + g * N * n_x;
            T[l] = o->T + g * N * n_y;
            shared = shared && X[l] == X[0];
            gamma[l] = b0 + l < o->B ? o->gamma[b] : 0.0;
            on[l] = b0 + l < o->B;
            first[l] = o->start ? (double)o->start[b] : 0.0;
            for (long j = 0; j < n_h; j++) {
                for (long c = 0; c < n_x; c++) W1[j * n_x + c][l] = on[l] ? o->W1[(b * n_h + j) * n_x + c] : 0.0;
                b1[j][l] = on[l] ? o->b1[b * n_h + j] : 0.0;
                hm[j][l] = o->hidden_mask ? o->hidden_mask[b * n_h + j] : 1.0;
            }
            for (long i = 0; i < n_y; i++) {
                for (long j = 0; j < n_h; j++) W2[i * n_h + j][l] = on[l] ? o->W2[(b * n_y + i) * n_h + j] : 0.0;
                b2[i][l] = on[l] ? o->b2[b * n_y + i] : 0.0;
            }
            for (long c = 0; c < n_x; c++) im[c][l] = o->input_mask ? o->input_mask[b * n_x + c] : 1.0;
        }
        /* the units and regressor columns some lane of the block has: the others are zero in every lane
         * (the stack's neighbours usually share their sizes, so the block computes no padding at all) */
        long nu = 0, nc = 0;
        for (long j = 0; j < n_h; j++) {
            bool used = false;
            for (int l = 0; l < LANES; l++) used = used || (on[l] && hm[j][l] != 0.0);
            if (used) units[nu++] = j;
        }
        for (long c = 0; c < n_x; c++) {
            bool used = false;
            for (int l = 0; l < LANES; l++) used = used || (on[l] && im[c][l] != 0.0);
            if (used) cols[nc++] = c;
        }
        double first_max = 0.0;
        for (int l = 0; l < LANES; l++) first_max = first[l] > first_max ? first[l] : first_max;
        for (long i = 0; i < n_y; i++) sq[i] = splat(0.0);
        int diverged[LANES] = {0}, active = LANES;
        for (int l = 0; l < LANES; l++)
            if (!on[l]) {
                diverged[l] = 1;  /* a lane past the stack: nothing to learn */
                active--;
            }
        for (long k = 0; k < N && active; k++) {
            if (shared)
                for (long q = 0; q < nc; q++) xv[q] = splat(X[0][k * n_x + cols[q]]);
            else
                for (long q = 0; q < nc; q++)
                    for (int l = 0; l < LANES; l++) xv[q][l] = X[l][k * n_x + cols[q]];
            for (long q = 0; q < nc; q++) xm[q] = im[cols[q]] * xv[q];
            /* estimation: y_hat(k) with the current weights (eq. (5)) */
            for (long u = 0; u < nu; u++) {
                const long j = units[u];
                vd s = splat(0.0);
                for (long q = 0; q < nc; q++) s += W1[j * n_x + cols[q]] * xv[q];
                s += b1[j];
                hidden(&s, o->tanh, &h[j], &dh[j]);
                h[j] *= hm[j];
                dh[j] *= hm[j];
            }
            vd keep = splat(1.0);  /* 1 where the row belongs to the network's own regressor, else 0 */
            if (k < first_max)
                for (int l = 0; l < LANES; l++) keep[l] = (double)k >= first[l] ? 1.0 : 0.0;
            for (long i = 0; i < n_y; i++) {
                vd s = splat(0.0);
                for (long u = 0; u < nu; u++) s += W2[i * n_h + units[u]] * h[units[u]];
                vd t;
                if (shared)
                    t = splat(T[0][k * n_y + i]);
                else
                    for (int l = 0; l < LANES; l++) t[l] = T[l][k * n_y + i];
                e[i] = (t - (s + b2[i])) * keep;
                sq[i] += e[i] * e[i];
                ge[i] = gamma * e[i];
            }
            /* identification: one back-propagation step on E(k) = 1/2 ||y(k) - y_hat(k)||^2 */
            for (long u = 0; u < nu; u++) {
                const long j = units[u];
                vd s = splat(0.0);
                for (long i = 0; i < n_y; i++) s += W2[i * n_h + j] * ge[i];
                delta[j] = s * dh[j];
            }
            for (long i = 0; i < n_y; i++) {
                for (long u = 0; u < nu; u++) W2[i * n_h + units[u]] += ge[i] * h[units[u]];
                b2[i] += ge[i];
            }
            for (long u = 0; u < nu; u++) {
                const long j = units[u];
                for (long q = 0; q < nc; q++) W1[j * n_x + cols[q]] += delta[j] * xm[q];
                b1[j] += delta[j];
            }
            if ((k + 1) % o->check_every == 0 || k == N - 1) {
                for (int l = 0; l < LANES; l++) {
                    if (diverged[l]) continue;
                    /* a NaN fails every comparison, so it counts as divergence too */
                    bool bad = false;
                    for (long p = 0; p < n_h * n_x && !bad; p++) bad = !(fabs(W1[p][l]) <= o->limit);
                    for (long p = 0; p < n_y * n_h && !bad; p++) bad = !(fabs(W2[p][l]) <= o->limit);
                    for (long i = 0; i < n_y && !bad; i++) bad = !isfinite(sq[i][l]);
                    if (!bad) continue;
                    /* frozen, as the stacked loop freezes it: zero weights, no learning */
                    diverged[l] = 1;
                    active--;
                    gamma[l] = 0.0;
                    for (long p = 0; p < n_h * n_x; p++) W1[p][l] = 0.0;
                    for (long p = 0; p < n_y * n_h; p++) W2[p][l] = 0.0;
                    for (long j = 0; j < n_h; j++) b1[j][l] = 0.0;
                    for (long i = 0; i < n_y; i++) b2[i][l] = 0.0;
                }
            }
        }
        for (int l = 0; l < LANES && b0 + l < o->B; l++) {
            long b = b0 + l;
            for (long j = 0; j < n_h; j++) {
                for (long c = 0; c < n_x; c++) o->W1[(b * n_h + j) * n_x + c] = W1[j * n_x + c][l];
                o->b1[b * n_h + j] = b1[j][l];
            }
            for (long i = 0; i < n_y; i++) {
                for (long j = 0; j < n_h; j++) o->W2[(b * n_y + i) * n_h + j] = W2[i * n_h + j][l];
                o->b2[b * n_y + i] = b2[i][l];
                o->sq[b * n_y + i] = diverged[l] ? NAN : sq[i][l];
            }
            o->gamma[b] = gamma[l];
            o->diverged[b] = (char)diverged[l];
        }
    }
}

WIDE void cosim_freerun(const cosim_freerun_batch *f) {
    const long N = f->N, n_xu = f->n_xu, n_h = f->n_h, n_y = f->n_y, k0 = f->k0, n_oc = f->n_oc;
    const long n_x = n_xu + n_oc;
    vd *W1 = (vd *)f->buf, *b1 = W1 + n_h * n_x, *W2 = b1 + n_h, *b2 = W2 + n_y * n_h, *hm = b2 + n_y;
    vd *h = hm + n_h, *slope = h + n_h, *xv = slope + n_h, *Y = xv + n_x;  /* Y: (k0 + N) rows of n_y outputs */
    long *units = f->index, *cols = units + n_h;
    for (long b0 = 0; b0 < f->B; b0 += LANES) {
        const double *Xu[LANES];
        double first[LANES];
        bool shared = true;
        for (int l = 0; l < LANES; l++) {
            long b = b0 + l < f->B ? b0 + l : b0;
            long g = f->group ? f->group[b] : 0;
            Xu[l] = f->Xu + g * N * n_xu;
            shared = shared && Xu[l] == Xu[0];
            first[l] = f->start ? (double)f->start[b] : 0.0;
            for (long j = 0; j < n_h; j++) {
                for (long c = 0; c < n_x; c++) W1[j * n_x + c][l] = f->W1[(b * n_h + j) * n_x + c];
                b1[j][l] = f->b1[b * n_h + j];
                hm[j][l] = f->hidden_mask ? f->hidden_mask[b * n_h + j] : 1.0;
            }
            for (long i = 0; i < n_y; i++) {
                for (long j = 0; j < n_h; j++) W2[i * n_h + j][l] = f->W2[(b * n_y + i) * n_h + j];
                b2[i][l] = f->b2[b * n_y + i];
            }
            for (long r = 0; r < k0; r++)
                for (long i = 0; i < n_y; i++) Y[r * n_y + i][l] = f->Y0[(g * k0 + r) * n_y + i];
            for (long r = 0; r < N; r++)  /* before its own start a network repeats the measured outputs */
                for (long i = 0; i < n_y; i++)
                    Y[(k0 + r) * n_y + i][l] = f->Y_rest ? f->Y_rest[(g * N + r) * n_y + i] : 0.0;
        }
        /* the units some lane has, and the regressor columns some lane weighs: a zero weight adds an exact
         * zero for finite data, and a non-finite output makes the whole simulation NaN anyway */
        long nu = 0, nc = 0, ncu = 0;
        for (long j = 0; j < n_h; j++) {
            bool used = false;
            for (int l = 0; l < LANES; l++) used = used || hm[j][l] != 0.0;
            if (used) units[nu++] = j;
        }
        for (long c = 0; c < n_x; c++) {
            bool used = false;
            for (long u = 0; u < nu && !used; u++)
                for (int l = 0; l < LANES; l++) used = used || W1[units[u] * n_x + c][l] != 0.0;
            if (used) {
                cols[nc++] = c;
                ncu += c < n_xu;
            }
        }
        long r0 = N, r1 = 0;  /* the first row some lane simulates, and the first that every lane does */
        for (int l = 0; l < LANES; l++) {
            r0 = (long)first[l] < r0 ? (long)first[l] : r0;
            r1 = (long)first[l] > r1 ? (long)first[l] : r1;
        }
        for (long r = r0; r < N; r++) {
            const long k = k0 + r;
            for (long q = 0; q < ncu; q++) {
                if (shared)
                    xv[q] = splat(Xu[0][r * n_xu + cols[q]]);
                else
                    for (int l = 0; l < LANES; l++) xv[q][l] = Xu[l][r * n_xu + cols[q]];
            }
            for (long q = ncu; q < nc; q++) {
                const long oc = cols[q] - n_xu;
                xv[q] = Y[(k - f->lag[oc]) * n_y + f->channel[oc]];
            }
            for (long u = 0; u < nu; u++) {
                const long j = units[u];
                /* the input part, then the fed-back outputs: (sum_u + b1) + sum_y, as the stacked loop adds them */
                vd s = splat(0.0), sy = splat(0.0);
                for (long q = 0; q < ncu; q++) s += xv[q] * W1[j * n_x + cols[q]];
                for (long q = ncu; q < nc; q++) sy += W1[j * n_x + cols[q]] * xv[q];
                vd a = (s + b1[j]) + sy;
                hidden(&a, f->tanh, &h[j], &slope[j]);
                h[j] *= hm[j];
            }
            for (long i = 0; i < n_y; i++) {
                vd s = splat(0.0);
                for (long u = 0; u < nu; u++) s += W2[i * n_h + units[u]] * h[units[u]];
                s += b2[i];
                if (r >= r1)
                    Y[k * n_y + i] = s;  /* every lane simulates: one store, which the next rows load whole */
                else
                    for (int l = 0; l < LANES; l++)
                        if ((double)r >= first[l]) Y[k * n_y + i][l] = s[l];
            }
        }
        for (int l = 0; l < LANES && b0 + l < f->B; l++) {
            double *out = f->out + (b0 + l) * N * n_y;
            bool finite = true;
            for (long p = 0; p < N * n_y; p++) {
                out[p] = Y[k0 * n_y + p][l];
                finite = finite && isfinite(out[p]);
            }
            if (!finite)  /* a blown-up simulation is NaN throughout */
                for (long p = 0; p < N * n_y; p++) out[p] = NAN;
        }
    }
}
