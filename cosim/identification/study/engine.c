/* The study's time loops in C: the arithmetic of cosim.identification.fann.online_run and freerun_batch, one
 * network after the other (the networks of a stack are independent), with no per-sample interpreter.
 *
 * Padding is skipped, not multiplied: a masked hidden unit or regressor column has zero weights that stay
 * zero while the network is finite, so leaving them out adds exact zeros nowhere; a network whose weights
 * leave the finite range is caught by the same divergence test either way (and then frozen at zero).
 */

#include <math.h>
#include <string.h>

#include "engine.h"

static double hidden(double a, int tanh_, double *slope) {
    if (tanh_) {
        double h = tanh(a);
        *slope = 1.0 - h * h;
        return h;
    }
    double h = exp(-a * a);
    *slope = -2.0 * a * h;
    return h;
}

/* Every sum runs over its terms in index order, one accumulator per sum; the loops interleave the independent
 * sums of the units (or outputs), over a compact copy of a network's active weights (column c of the
 * regressor: W[c * nu + u]), so that they neither wait on each other's additions nor stride through memory. */

/* a[u] = sum over c of W[c * nu + u] * v[c], in the order of c, for every u (four units at a time, in
 * registers: the four sums are independent, so none waits on another's addition) */
static void accumulate(double *a, const double *W, const double *v, long nc, long nu) {
    long u = 0;
    for (; u + 4 <= nu; u += 4) {
        double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
        for (long c = 0; c < nc; c++) {
            const double *w = W + c * nu + u;
            const double x = v[c];
            s0 += w[0] * x;
            s1 += w[1] * x;
            s2 += w[2] * x;
            s3 += w[3] * x;
        }
        a[u] = s0;
        a[u + 1] = s1;
        a[u + 2] = s2;
        a[u + 3] = s3;
    }
    for (; u < nu; u++) {
        double s = 0.0;
        for (long c = 0; c < nc; c++) s += W[c * nu + u] * v[c];
        a[u] = s;
    }
}

void cosim_online_run(const cosim_online_batch *o) {
    const long n_x = o->n_x, n_h = o->n_h, n_y = o->n_y, N = o->N;
    double *a = o->work, *h = a + n_h, *dh = h + n_h, *delta = dh + n_h, *b1c = delta + n_h, *e = b1c + n_h;
    double *ge = e + n_y, *xm = ge + n_y, *xg = xm + n_x, *W1c = xg + n_x, *W2c = W1c + n_h * n_x;
    long *units = o->index, *cols = units + n_h;
    for (long b = 0; b < o->B; b++) {
        const long g = o->group ? o->group[b] : 0;
        const double *X = o->X + g * N * n_x, *T = o->T + g * N * n_y;
        double *W1 = o->W1 + b * n_h * n_x, *b1 = o->b1 + b * n_h, *W2 = o->W2 + b * n_y * n_h, *b2 = o->b2 + b * n_y;
        double *sq = o->sq + b * n_y;
        const double *hm = o->hidden_mask ? o->hidden_mask + b * n_h : NULL;
        const double *im = o->input_mask ? o->input_mask + b * n_x : NULL;
        const long first = o->start ? o->start[b] : 0;
        double gamma = o->gamma[b];
        long nu = 0, nc = 0;
        for (long j = 0; j < n_h; j++)
            if (!hm || hm[j] != 0.0) units[nu++] = j;
        for (long i = 0; i < n_x; i++)
            if (!im || im[i] != 0.0) cols[nc++] = i;
        for (long c = 0; c < nc; c++)
            for (long u = 0; u < nu; u++) W1c[c * nu + u] = W1[units[u] * n_x + cols[c]];
        for (long i = 0; i < n_y; i++)
            for (long u = 0; u < nu; u++) W2c[i * nu + u] = W2[i * n_h + units[u]];
        for (long u = 0; u < nu; u++) b1c[u] = b1[units[u]];
        for (long i = 0; i < n_y; i++) sq[i] = 0.0;
        int diverged = 0;
        for (long k = 0; k < N && !diverged; k++) {
            const double *x = X + k * n_x, *t = T + k * n_y;
            /* estimation: y_hat(k) with the current weights (eq. (5)) */
            for (long c = 0; c < nc; c++) xg[c] = x[cols[c]];
            for (long c = 0; c < nc; c++) xm[c] = im ? im[cols[c]] * xg[c] : xg[c];
            accumulate(a, W1c, xg, nc, nu);
            for (long u = 0; u < nu; u++) h[u] = hidden(a[u] + b1c[u], o->tanh, &dh[u]);
            for (long i = 0; i < n_y; i++) e[i] = 0.0;
            for (long u = 0; u < nu; u++)
                for (long i = 0; i < n_y; i++) e[i] += W2c[i * nu + u] * h[u];
            for (long i = 0; i < n_y; i++) {
                e[i] = t[i] - (e[i] + b2[i]);
                if (k < first) e[i] *= 0.0;  /* rows before the network's own regressor starts */
                sq[i] += e[i] * e[i];
                ge[i] = gamma * e[i];
            }
            /* identification: one back-propagation step on E(k) = 1/2 ||y(k) - y_hat(k)||^2 */
            for (long u = 0; u < nu; u++) delta[u] = 0.0;
            for (long i = 0; i < n_y; i++) {
                const double *w = W2c + i * nu;
                for (long u = 0; u < nu; u++) delta[u] += w[u] * ge[i];
            }
            for (long u = 0; u < nu; u++) delta[u] *= dh[u];
            for (long i = 0; i < n_y; i++) {
                double *w = W2c + i * nu;
                for (long u = 0; u < nu; u++) w[u] += ge[i] * h[u];
                b2[i] += ge[i];
            }
            for (long c = 0; c < nc; c++) {
                double *w = W1c + c * nu;
                for (long u = 0; u < nu; u++) w[u] += delta[u] * xm[c];
            }
            for (long u = 0; u < nu; u++) b1c[u] += delta[u];
            if ((k + 1) % o->check_every == 0 || k == N - 1) {
                /* a NaN fails every comparison, so it counts as divergence too; padding stays zero */
                int bad = 0;
                for (long p = 0; p < nc * nu && !bad; p++)
                    if (!(fabs(W1c[p]) <= o->limit)) bad = 1;
                for (long p = 0; p < n_y * nu && !bad; p++)
                    if (!(fabs(W2c[p]) <= o->limit)) bad = 1;
                for (long i = 0; i < n_y && !bad; i++)
                    if (!isfinite(sq[i])) bad = 1;
                diverged = bad;
            }
        }
        if (diverged) {
            /* frozen, as the stacked loop freezes it: zero weights, no learning, no error sum */
            memset(W1, 0, (size_t)(n_h * n_x) * sizeof(double));
            memset(b1, 0, (size_t)n_h * sizeof(double));
            memset(W2, 0, (size_t)(n_y * n_h) * sizeof(double));
            memset(b2, 0, (size_t)n_y * sizeof(double));
            for (long i = 0; i < n_y; i++) sq[i] = NAN;
            gamma = 0.0;
        } else {
            for (long c = 0; c < nc; c++)
                for (long u = 0; u < nu; u++) W1[units[u] * n_x + cols[c]] = W1c[c * nu + u];
            for (long i = 0; i < n_y; i++)
                for (long u = 0; u < nu; u++) W2[i * n_h + units[u]] = W2c[i * nu + u];
            for (long u = 0; u < nu; u++) b1[units[u]] = b1c[u];
        }
        o->gamma[b] = gamma;
        o->diverged[b] = (char)diverged;
    }
}

void cosim_freerun(const cosim_freerun_batch *f) {
    const long N = f->N, n_xu = f->n_xu, n_h = f->n_h, n_y = f->n_y, k0 = f->k0, n_oc = f->n_oc;
    const long n_x = n_xu + n_oc;
    double *buf = f->buf, *a = buf + (k0 + N) * n_y, *ay = a + n_h, *v = ay + n_h, *Wc = v + n_x, *W2c = Wc + n_h * n_x;
    long *units = f->index, *cols = units + n_h;
    for (long b = 0; b < f->B; b++) {
        const long g = f->group ? f->group[b] : 0;
        const double *Xu = f->Xu + g * N * n_xu;
        const double *W1 = f->W1 + b * n_h * n_x, *b1 = f->b1 + b * n_h, *W2 = f->W2 + b * n_y * n_h;
        const double *b2 = f->b2 + b * n_y;
        const double *hm = f->hidden_mask ? f->hidden_mask + b * n_h : NULL;
        const long first = f->start ? f->start[b] : 0;
        /* the active units, and the regressor columns some active unit weighs: a zero weight adds an exact
         * zero for finite data, and a non-finite output makes the whole simulation NaN anyway */
        long nu = 0, nc = 0, ncu = 0;
        for (long j = 0; j < n_h; j++)
            if (!hm || hm[j] != 0.0) units[nu++] = j;
        for (long c = 0; c < n_x; c++) {
            int used = 0;
            for (long u = 0; u < nu && !used; u++) used = W1[units[u] * n_x + c] != 0.0;
            if (used) {
                cols[nc++] = c;
                if (c < n_xu) ncu++;
            }
        }
        for (long c = 0; c < nc; c++)
            for (long u = 0; u < nu; u++) Wc[c * nu + u] = W1[units[u] * n_x + cols[c]];
        for (long i = 0; i < n_y; i++)
            for (long u = 0; u < nu; u++) W2c[i * nu + u] = W2[i * n_h + units[u]];
        memcpy(buf, f->Y0 + g * k0 * n_y, (size_t)(k0 * n_y) * sizeof(double));
        if (f->Y_rest) memcpy(buf + k0 * n_y, f->Y_rest + g * N * n_y, (size_t)(N * n_y) * sizeof(double));
        for (long r = first; r < N; r++) {  /* before its own start a network repeats the measured outputs */
            const long k = k0 + r;
            /* the input part, then the fed-back outputs: (sum_u + b1) + sum_y, as the stacked loop adds them */
            for (long c = 0; c < ncu; c++) v[c] = Xu[r * n_xu + cols[c]];
            for (long c = ncu; c < nc; c++) {
                const long oc = cols[c] - n_xu;
                v[c] = buf[(k - f->lag[oc]) * n_y + f->channel[oc]];
            }
            accumulate(a, Wc, v, ncu, nu);
            accumulate(ay, Wc + ncu * nu, v + ncu, nc - ncu, nu);
            for (long u = 0; u < nu; u++) {
                double slope;
                a[u] = hidden((a[u] + b1[units[u]]) + ay[u], f->tanh, &slope);
            }
            double *y = buf + k * n_y;
            for (long i = 0; i < n_y; i++) y[i] = 0.0;
            for (long u = 0; u < nu; u++)
                for (long i = 0; i < n_y; i++) y[i] += W2c[i * nu + u] * a[u];
            for (long i = 0; i < n_y; i++) y[i] += b2[i];
        }
        double *out = f->out + b * N * n_y;
        int finite = 1;
        for (long p = 0; p < N * n_y; p++) {
            out[p] = buf[k0 * n_y + p];
            if (!isfinite(out[p])) finite = 0;
        }
        if (!finite)  /* a blown-up simulation is NaN throughout */
            for (long p = 0; p < N * n_y; p++) out[p] = NAN;
    }
}
