/* The runtime's native code: one call per FMU step, the small block kernels, and the compiled run loop.
 *
 * Declarations and the meaning of every field: native.h. Compiled once per content hash by
 * fmus.codegen.compiled_library and loaded with cffi (cosim/runtime/native.py).
 */

#include <math.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#include <time.h>

#include "fmi2FunctionTypes.h"
#include "fmi3FunctionTypes.h"

#include "native.h"

/* ---- FMU ------------------------------------------------------------------------------------------- */

/* The getters and setters of both versions take (instance, vr, n_vr, values[, n_values]); only the element
 * type of values differs, which the channel converts, so one pointer type per version serves them all. */
typedef int (*fmi2_values_fn)(void *instance, const unsigned int *vr, size_t n_vr, void *values);
typedef int (*fmi3_values_fn)(void *instance, const unsigned int *vr, size_t n_vr, void *values, size_t n);

static int values_call(int version, const cosim_channel *ch, void *instance, void *values) {
    if (version == 2)
        return ((fmi2_values_fn)ch->call)(instance, ch->vr, ch->n_vr, values);
    return ((fmi3_values_fn)ch->call)(instance, ch->vr, ch->n_vr, values, ch->n);
}

/* block buffer -> the channel's C values (the conversions numpy makes when it assigns floats to them) */
#define PACK(type)                                          \
    do {                                                    \
        type *out = (type *)ch->values;                     \
        for (size_t i = 0; i < ch->n; i++)                  \
            out[i] = (type)buffer[ch->pos[i]];              \
    } while (0)

static void pack(const cosim_channel *ch, const double *buffer) {
    switch (ch->ctype) {
    case COSIM_F64: PACK(double); break;
    case COSIM_F32: PACK(float); break;
    case COSIM_I8: PACK(int8_t); break;
    case COSIM_U8: PACK(uint8_t); break;
    case COSIM_I16: PACK(int16_t); break;
    case COSIM_U16: PACK(uint16_t); break;
    case COSIM_I32: PACK(int32_t); break;
    case COSIM_U32: PACK(uint32_t); break;
    case COSIM_I64: PACK(int64_t); break;
    case COSIM_BOOL_INT: {
        int *out = (int *)ch->values;
        for (size_t i = 0; i < ch->n; i++) out[i] = buffer[ch->pos[i]] != 0.0;
        break;
    }
    case COSIM_BOOL: PACK(bool); break;
    }
}

#define UNPACK(type)                                        \
    do {                                                    \
        const type *in = (const type *)ch->values;          \
        for (size_t i = 0; i < ch->n; i++)                  \
            buffer[ch->pos[i]] = (double)in[i];             \
    } while (0)

static void unpack(const cosim_channel *ch, double *buffer) {
    switch (ch->ctype) {
    case COSIM_F64: UNPACK(double); break;
    case COSIM_F32: UNPACK(float); break;
    case COSIM_I8: UNPACK(int8_t); break;
    case COSIM_U8: UNPACK(uint8_t); break;
    case COSIM_I16: UNPACK(int16_t); break;
    case COSIM_U16: UNPACK(uint16_t); break;
    case COSIM_I32: UNPACK(int32_t); break;
    case COSIM_U32: UNPACK(uint32_t); break;
    case COSIM_I64: UNPACK(int64_t); break;
    case COSIM_BOOL_INT: UNPACK(int); break;
    case COSIM_BOOL: UNPACK(bool); break;
    }
}

static int channels_set(cosim_fmu *f) {
    for (int i = 0; i < f->n_in; i++) {
        const cosim_channel *ch = &f->in[i];
        if (ch->pos != NULL) pack(ch, f->u);
        int st = values_call(f->version, ch, f->instance, ch->values);
        if (st > fmi2Warning) {
            f->failed = i;
            f->failed_status = st;
            return COSIM_FMU_CALL_FAILED;
        }
    }
    return 0;
}

static int channels_get(cosim_fmu *f) {
    for (int i = 0; i < f->n_out; i++) {
        const cosim_channel *ch = &f->out[i];
        int st = values_call(f->version, ch, f->instance, ch->values);
        if (st > fmi2Warning) {
            f->failed = f->n_in + i;
            f->failed_status = st;
            return COSIM_FMU_CALL_FAILED;
        }
        if (ch->pos != NULL) unpack(ch, f->y);
    }
    return 0;
}

int cosim_fmu_set(cosim_fmu *f) { return channels_set(f); }

int cosim_fmu_get(cosim_fmu *f) { return channels_get(f); }

int cosim_fmu_do_step(cosim_fmu *f, double t, double h) {
    int st;
    if (f->version == 2) {
        st = ((fmi2DoStepTYPE *)f->do_step)(f->instance, t, h, f->no_prior ? fmi2True : fmi2False);
    } else {
        f->event = f->terminate = f->early = false;
        st = ((fmi3DoStepTYPE *)f->do_step)(f->instance, t, h, f->no_prior != 0, &f->event, &f->terminate,
                                           &f->early, &f->last);
    }
    f->step_status = st;
    return st;
}

int cosim_fmu_evaluate(void *ctx, double t) {
    (void)t;
    cosim_fmu *f = (cosim_fmu *)ctx;
    int code = channels_set(f);
    return code ? code : channels_get(f);
}

int cosim_fmu_step(void *ctx, double t, double h) {
    cosim_fmu *f = (cosim_fmu *)ctx;
    int code = channels_set(f);
    if (code) return code;
    int st = cosim_fmu_do_step(f, t, h);
    if (st > fmi2Warning || f->event || f->terminate || f->early) return COSIM_FMU_STEP_UNUSUAL;
    code = channels_get(f);
    return code ? code : st;
}

/* ---- small kernels ---------------------------------------------------------------------------------- */

int cosim_table_step(void *ctx, double t, double h) {
    const cosim_table *s = (const cosim_table *)ctx;
    /* nearbyint rounds half to even, as Python's round does */
    long k = (long)nearbyint((t + h - s->t0) / s->h0);
    if (k > s->rows - 1) k = s->rows - 1;
    if (k < 0) k = 0;
    memcpy(s->y, s->grid + k * s->cols, (size_t)s->cols * sizeof(double));
    return 0;
}

int cosim_feedback_evaluate(void *ctx, double t) {
    (void)t;
    const cosim_feedback *c = (const cosim_feedback *)ctx;
    for (long j = 0; j < c->n_e; j++) c->e[j] = c->ref[j] - c->meas[j];
    for (long i = 0; i < c->n_y; i++) {
        const double *row = c->K + i * c->n_e;
        double acc = 0.0;
        for (long j = 0; j < c->n_e; j++) acc += row[j] * c->e[j];
        c->y[i] = acc + c->ff[i];
    }
    return 0;
}

/* ---- NARX --------------------------------------------------------------------------------------------- */

static const long ZERO_STRIDES[8] = {0};

int cosim_narx_predict(cosim_narx *n) {
    const double *args[3] = {n->u_in, n->y_last, n->state};
    double *res[2] = {n->y, n->state_next};
    return n->narx_step(1, args, ZERO_STRIDES, res) ? COSIM_KERNEL_FAILED : 0;
}

int cosim_narx_evaluate(void *ctx, double t) {
    (void)t;
    return cosim_narx_predict((cosim_narx *)ctx);
}

int cosim_narx_step(void *ctx, double t, double h) {
    (void)t;
    (void)h;
    cosim_narx *n = (cosim_narx *)ctx;
    const double *args[3] = {n->u_in, n->y_last, n->state};
    double *res[2] = {n->y_scratch, n->state_next};
    if (n->narx_step(1, args, ZERO_STRIDES, res)) return COSIM_KERNEL_FAILED;
    memcpy(n->state, n->state_next, (size_t)n->n_s * sizeof(double));
    /* the sample is complete with y(k): the block's own estimate (free run) or the measured output */
    memcpy(n->y_last, n->y_feedback, (size_t)n->n_y * sizeof(double));
    /* without feedthrough, y_hat(k+1) uses u(k), y(k) and older samples only */
    return n->feedthrough ? 0 : cosim_narx_predict(n);
}

static bool all_finite(const double *v, long n) {
    for (long i = 0; i < n; i++)
        if (!isfinite(v[i])) return false;
    return true;
}

int cosim_learner_learn(cosim_learner *L, const double *sample) {
    long n_s = L->n_u + L->n_y;
    if (L->seen >= L->k0 && L->m >= L->capacity) return COSIM_LEARN_FULL;
    if (sample != L->sample) memcpy(L->sample, sample, (size_t)n_s * sizeof(double));
    int a = L->a, b = L->b;
    const double *args[7] = {L->w[a], L->line[b], L->sample, L->off, L->sc, L->gamma, L->limit};
    double *res[6] = {L->yhat, L->yout, L->w[1 - a], L->line[1 - b], L->scaled, L->ok};
    if (L->stream(1, args, ZERO_STRIDES, res)) return COSIM_KERNEL_FAILED;
    L->b = 1 - b;
    if (L->seen < L->k0) {
        /* no learning while the line fills */
        if (++L->seen == L->k0) *L->gamma = L->rate;
        return COSIM_LEARN_FILLING;
    }
    long i = L->m++;
    memcpy(L->T + i * L->n_y, L->scaled + L->n_u, (size_t)L->n_y * sizeof(double));
    if (L->diverged) {
        for (long j = 0; j < L->n_y; j++) L->E[i * L->n_y + j] = L->yout[j] = NAN;
        return COSIM_LEARN_ESTIMATE;
    }
    memcpy(L->E + i * L->n_y, L->yhat, (size_t)L->n_y * sizeof(double));
    if (*L->ok == (double)L->n_w) {  /* every weight finite and within the divergence limit */
        L->a = 1 - a;
        return COSIM_LEARN_ESTIMATE;
    }
    /* bad data is an error, not a training outcome: the sample and the line the call read */
    if (!all_finite(L->scaled, n_s) || !all_finite(L->line[b], L->n_line)) return COSIM_LEARN_NONFINITE;
    L->diverged = L->diverged_here = 1;
    *L->gamma = 0.0;  /* learning stops; the line still advances for the history */
    return COSIM_LEARN_ESTIMATE;
}

int cosim_learner_step(void *ctx, double t, double h) {
    (void)t;
    (void)h;
    cosim_learner *L = (cosim_learner *)ctx;
    int code = cosim_learner_learn(L, L->u_in);
    if (code == COSIM_LEARN_ESTIMATE) {
        memcpy(L->y, L->yout, (size_t)L->n_y * sizeof(double));
        return 0;
    }
    return code == COSIM_LEARN_FILLING ? 0 : code;
}

/* ---- the compiled run loop ----------------------------------------------------------------------------- */

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

int cosim_run(cosim_plan *p) {
    for (;;) {
        if (p->op >= p->n_ops) {
            p->k++;
            p->op = 0;
        }
        if (p->k == p->k_stop && p->op == p->op_stop) return 0;
        const cosim_op *op = &p->ops[p->op];
        long k = p->k;
        if (op->rate > 1 && k % op->rate) {
            p->op++;
            continue;
        }
        int code = 0;
        switch (op->kind) {
        case COSIM_OP_COPY:
            memmove(op->dst, op->src, (size_t)op->n * sizeof(double));
            break;
        case COSIM_OP_RECORD:
            memcpy(p->data + k * p->width + op->offset, op->src, (size_t)op->n * sizeof(double));
            break;
        case COSIM_OP_LOAD_PENDING:
            if (p->pending[op->block]) {
                memcpy(op->dst, op->src, (size_t)op->n * sizeof(double));
                p->pending[op->block] = 0;
            }
            break;
        case COSIM_OP_HOLD:
            memcpy(op->dst, op->src, (size_t)op->n * sizeof(double));
            break;
        case COSIM_OP_STORE_PENDING:
            /* a slow block publishes its new outputs at its next communication point */
            memcpy(op->aux, op->dst, (size_t)op->n * sizeof(double));
            memcpy(op->dst, op->src, (size_t)op->n * sizeof(double));
            p->pending[op->block] = 1;
            break;
        case COSIM_OP_EVALUATE:
        case COSIM_OP_STEP: {
            /* time is computed from k, never accumulated, exactly as the Python loop computes it */
            double t = p->t0 + (double)k * p->h;
            double hb = (p->t0 + (double)(k + op->rate) * p->h) - t;
            double c0 = p->timers ? now() : 0.0;
            if (op->kind == COSIM_OP_EVALUATE)
                code = op->evaluate ? op->evaluate(op->ctx, t) : p->callback(op->block, 0, t, 0.0);
            else
                code = op->step ? op->step(op->ctx, t, hb) : p->callback(op->block, 1, t, hb);
            if (p->timers) p->timers[op->block] += now() - c0;
            if (code == 1) {
                if (op->kind == COSIM_OP_STEP) p->warnings++;
                code = 0;
            }
            break;
        }
        }
        if (code) return code;  /* the op at (k, op) is left for Python to finish */
        p->op++;
    }
}
