/* Shared FMI core: the model-independent implementation behind fmi2_glue.c and fmi3_glue.c.
 *
 * Every function takes the instance; there is no global or static mutable state.
 * Numeric work is delegated to the CasADi-generated functions, all of (x, u, p, m) with m the
 * modes of the event indicators (empty without events):
 *   mdl_f  -> xdot            continuous model, or x[k+1] for a discrete-time model
 *   mdl_g  -> y               outputs
 *   mdl_v  -> margin          validity margins, the model is valid iff every margin >= 0
 *   mdl_z  -> z               event indicators: a state event where one crosses 0
 *   mdl_r  -> x_plus          the reset of the states in the event iteration
 *   mdl_jvp(x, u, p, m, sx, su, sp) -> (sxdot, sy)   forward-mode directional derivatives
 */
#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmu_core.h"

#define BIT(m) (1u << (m))
#define ANY_MODE 0xFFFFu

/* Serialized FMU states carry this version; bump it whenever Snapshot or StateHeader change. */
#define STATE_FORMAT_VERSION 2u
/* A sample instant within SAMPLE_TOL * Ts before a step's end belongs to the next step (rounding of t0 + k*h). */
#define SAMPLE_TOL 1e-6
/* Located state events: the final bracket is at most this wide [s] (or a few ulp of the time). */
#define EVENT_TIME_TOL 1e-12
/* Sample counters stay exact doubles (the sample instants are start + k*Ts). */
#define SAMPLE_INDEX_MAX 9007199254740992.0

static const char *const CATEGORY_NAMES[N_CATEGORIES] = {
    "logStatusError", "logStatusDiscard", "logStatusWarning", "logCalls"};

static const char *const MODE_NAMES[] = {
    "Instantiated", "Initialization Mode", "Step Mode", "Event Mode",
    "Continuous-Time Mode", "Terminated", "Error"};
#define N_MODES ((int)(sizeof MODE_NAMES / sizeof MODE_NAMES[0]))

/* The name of a mode, safe for any integer (a corrupt state must never index out of bounds). */
static const char *mode_name(int mode)
{
    return mode >= 0 && mode < N_MODES ? MODE_NAMES[mode] : "an invalid mode";
}

/* ------------------------------------------------------------------------ */
/* logging                                                                  */
/* ------------------------------------------------------------------------ */

static void core_log(Instance *c, int status, int category, const char *fmt, ...)
{
    char buffer[1024];
    va_list ap;
    size_t n;
    if (c->log_function == NULL || !c->category_on[category]) {
        return;
    }
    va_start(ap, fmt);
    vsnprintf(buffer, sizeof buffer, fmt, ap);
    va_end(ap);
    /* FMI 2.0 loggers treat the message as a printf format: never pass a bare '%'. */
    for (n = 0; buffer[n] != '\0'; n++) {
        if (buffer[n] == '%') {
            buffer[n] = '#';
        }
    }
    c->log_function(c, status, CATEGORY_NAMES[category], buffer);
}

/* Log an error and enter the Error state; returns ST_ERROR for `return core_error(...)`. */
static Status core_error(Instance *c, const char *fmt, ...)
{
    char buffer[900];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buffer, sizeof buffer, fmt, ap);
    va_end(ap);
    core_log(c, ST_ERROR, CAT_ERROR, "%s", buffer);
    c->s.mode = MODE_ERROR;
    return ST_ERROR;
}

static Status core_set_debug_logging(Instance *c, int on, size_t n, const char *const categories[])
{
    size_t j;
    int k;
    c->logging_on = on;
    if (n == 0) {
        for (k = 0; k < N_CATEGORIES; k++) {
            c->category_on[k] = on;
        }
        return ST_OK;
    }
    if (categories == NULL) {
        return core_error(c, "SetDebugLogging: NULL categories array with nCategories = %zu", n);
    }
    for (j = 0; j < n; j++) {
        int found = 0;
        for (k = 0; k < N_CATEGORIES; k++) {
            if (categories[j] != NULL && strcmp(categories[j], CATEGORY_NAMES[k]) == 0) {
                c->category_on[k] = on;
                found = 1;
            }
        }
        if (!found) {
            core_log(c, ST_ERROR, CAT_ERROR,
                     "setDebugLogging: unknown log category \"%.100s\"; expected one of logStatusError, "
                     "logStatusDiscard, logStatusWarning, logCalls",
                     categories[j] ? categories[j] : "(null)");
            return ST_ERROR;
        }
    }
    return ST_OK;
}

/* A call in the wrong state: error status, logged with the call and the state. */
static int core_mode_ok(Instance *c, unsigned allowed, const char *call)
{
    if (c->s.mode >= 0 && c->s.mode < N_MODES && (BIT(c->s.mode) & allowed)) {
        if (c->logging_on && c->category_on[CAT_CALLS]) {
            core_log(c, ST_OK, CAT_CALLS, "%s", call);
        }
        return 1;
    }
    core_log(c, ST_ERROR, CAT_ERROR, "%s must not be called in %s", call, mode_name(c->s.mode));
    c->s.mode = MODE_ERROR;
    return 0;
}

/* What is wrong with the compiled model constants (NULL if nothing): checked at instantiation, so that
 * an FMU rebuilt from edited sources refuses to start instead of misbehaving later. */
static const char *core_build_problem(char *buffer, size_t size)
{
    int j;
#if IS_DISCRETE
    if (!(isfinite(SAMPLE_PERIOD) && SAMPLE_PERIOD >= SAMPLE_PERIOD_MIN && SAMPLE_PERIOD <= SAMPLE_PERIOD_MAX)) {
        snprintf(buffer, size, "the sample period %g s is outside [%g, %g] s", SAMPLE_PERIOD, SAMPLE_PERIOD_MIN,
                 SAMPLE_PERIOD_MAX);
        return buffer;
    }
#endif
#if N_FEEDBACK > 0
    for (j = 0; j < N_FEEDBACK; j++) {
        if (FEEDBACK_Y[j] < 0 || FEEDBACK_Y[j] >= NY || FEEDBACK_U[j] < 0 || FEEDBACK_U[j] >= NU) {
            snprintf(buffer, size, "feedback pair %d (output %d -> input %d) is outside the %d outputs and %d inputs",
                     j, FEEDBACK_Y[j], FEEDBACK_U[j], NY, NU);
            return buffer;
        }
    }
#endif
    for (j = 0; j < N_INT; j++) {
        if (INT_START[j] < INT_LO[j] || INT_START[j] > INT_HI[j]) {
            snprintf(buffer, size, "the start value %d of %s is outside [%d, %d]", INT_START[j], INT_NAMES[j],
                     INT_LO[j], INT_HI[j]);
            return buffer;
        }
    }
    for (j = 0; j < N_REAL; j++) {
        int kind = REAL_KIND[j];
        if ((kind == KIND_STATE || kind == KIND_INPUT || kind == KIND_FIXED || kind == KIND_TUNABLE) &&
            !(isfinite(REAL_START[j]) && REAL_START[j] >= REAL_MIN[j] && REAL_START[j] <= REAL_MAX[j])) {
            snprintf(buffer, size, "the start value %g of %s is outside [%g, %g]", REAL_START[j], REAL_NAMES[j],
                     REAL_MIN[j], REAL_MAX[j]);
            return buffer;
        }
    }
    return NULL;
}

/* ------------------------------------------------------------------------ */
/* model evaluation through the CasADi functions                            */
/* ------------------------------------------------------------------------ */

#define X_OF(c) ((c)->s.r + VR_X)
#define U_OF(c) ((c)->s.r + VR_U)
#define P_OF(c) ((c)->s.r + VR_P)

static void invalidate(Instance *c)
{
    c->s.outputs_valid = IS_DISCRETE; /* held discrete outputs are state, never stale */
    c->s.derivatives_valid = 0;
    c->s.validity_checked = 0;
    c->s.indicators_valid = 0;
}

static void set_args(Instance *c, const double *x, const double *u)
{
    c->arg[0] = x;
    c->arg[1] = u;
    c->arg[2] = P_OF(c);
    c->arg[3] = c->s.m;
}

/* 0 when the n values are finite, else 1 + the index of the first that is not. */
static int first_non_finite(const double *v, int n)
{
    int j;
    for (j = 0; j < n; j++) {
        if (!isfinite(v[j])) {
            return j + 1;
        }
    }
    return 0;
}

/* Validity hook: every margin mdl_v(x, u, p, m) must be >= 0 (e.g. b^2 - c per leg). */
static Status check_valid(Instance *c, const double *x)
{
#if NV > 0
    int j, d;
    const int current = x == X_OF(c);
    if (current && c->s.validity_checked) {
        return ST_OK;
    }
    set_args(c, x, U_OF(c));
    c->res[0] = c->margin;
    if (mdl_v(c->arg, c->res, c->iw, c->w, 0) != 0) {
        return core_error(c, "evaluation of the validity check failed");
    }
    for (j = 0; j < NV; j++) {
        if (!(c->margin[j] >= 0.0)) {
            char values[600];
            size_t used = 0;
            values[0] = '\0';
            for (d = 0; VALID_DEPS[j][d] >= 0 && used + 64 < sizeof values; d++) {
                int vr = VALID_DEPS[j][d];
                double value = (vr >= VR_X && vr < VR_X + NX) ? x[vr - VR_X] : c->s.r[vr];
                used += (size_t)snprintf(values + used, sizeof values - used, "%s%s = %.17g",
                                         d ? ", " : "", REAL_NAMES[vr], value);
            }
            if (!c->is_cosimulation && (c->s.mode == MODE_EVENT || c->s.mode == MODE_CONTINUOUS)) {
                /* A trial state of the importer's integrator (FMI 2.0 section 2.1.3): Discard, so that it
                 * can retry with a smaller step; the instance stays usable. */
                core_log(c, ST_DISCARD, CAT_DISCARD, "%s: %s = %.6g < 0 (outside the valid domain) at %s",
                         VALID_MESSAGE, VALID_LABELS[j], c->margin[j], values);
                return ST_DISCARD;
            }
            return core_error(c, "%s: %s = %.6g < 0 (outside the valid domain) at %s", VALID_MESSAGE,
                              VALID_LABELS[j], c->margin[j], values);
        }
    }
    c->s.validity_checked = current;
#else
    (void)c;
    (void)x;
#endif
    return ST_OK;
}

#if NX > 0
/* out = f(x, u, p, m): xdot, or x[k+1] for a discrete-time model. 0, or 1 + the first non-finite entry,
 * or -1 when the evaluation failed. */
static int eval_f(Instance *c, const double *x, const double *u, double *out)
{
    set_args(c, x, u);
    c->res[0] = out;
    if (mdl_f(c->arg, c->res, c->iw, c->w, 0) != 0) {
        return -1;
    }
    return first_non_finite(out, NX);
}
#endif

/* out = g(x, u, p, m); codes as eval_f. */
static int eval_g(Instance *c, const double *x, const double *u, double *out)
{
    set_args(c, x, u);
    c->res[0] = out;
    if (mdl_g(c->arg, c->res, c->iw, c->w, 0) != 0) {
        return -1;
    }
    return first_non_finite(out, NY);
}

#if NZ > 0
/* out = z(x, u, p): the event indicators; codes as eval_f. */
static int eval_z(Instance *c, const double *x, double *out)
{
    set_args(c, x, U_OF(c));
    c->res[0] = out;
    if (mdl_z(c->arg, c->res, c->iw, c->w, 0) != 0) {
        return -1;
    }
    return first_non_finite(out, NZ);
}

/* Has indicator j left the domain of its mode (z > 0 for mode 1, z <= 0 for mode 0)? */
static int crossed(const Instance *c, const double *z, int j)
{
    return (z[j] > 0.0) != (c->s.m[j] != 0.0);
}

static int any_crossed(const Instance *c, const double *z)
{
    int j;
    for (j = 0; j < NZ; j++) {
        if (crossed(c, z, j)) {
            return 1;
        }
    }
    return 0;
}

static Status indicator_error(Instance *c, int bad, const double *z, const char *where)
{
    return core_error(c, "the event indicator %s is not finite (%g) %s at time %.17g",
                      bad > 0 ? REAL_NAMES[VR_Z + bad - 1] : "(evaluation failed)", bad > 0 ? z[bad - 1] : NAN,
                      where, c->s.r[VR_TIME]);
}

/* The event iteration at the current state (fmus.reference.event_iteration is the same in Python):
 *   repeat: m := [z(x, u, p) > 0]; x := reset(x, u, p, m)   until neither changes.
 * *x_changed tells whether the reset moved a state. */
static Status event_iteration(Instance *c, int *x_changed)
{
    int round, j, bad, changed;
    double *x = X_OF(c);
    *x_changed = 0;
    for (round = 0; round < MAX_EVENT_ITERATIONS; round++) {
        bad = eval_z(c, x, c->zt);
        if (bad != 0) {
            return indicator_error(c, bad, c->zt, "in the event iteration");
        }
        changed = 0;
        for (j = 0; j < NZ; j++) {
            double mode = c->zt[j] > 0.0 ? 1.0 : 0.0;
            if (mode != c->s.m[j]) {
                c->s.m[j] = mode;
                changed = 1;
            }
        }
#if HAS_RESET && NX > 0
        set_args(c, x, U_OF(c));
        c->res[0] = c->xt;
        if (mdl_r(c->arg, c->res, c->iw, c->w, 0) != 0 || (bad = first_non_finite(c->xt, NX)) != 0) {
            return core_error(c, "the reset of %s is not finite at time %.17g",
                              bad > 0 ? REAL_NAMES[VR_X + bad - 1] : "the states", c->s.r[VR_TIME]);
        }
        for (j = 0; j < NX; j++) {
            if (c->xt[j] != x[j]) {
                x[j] = c->xt[j];
                changed = 1;
                *x_changed = 1;
            }
        }
#endif
        invalidate(c);
        if (!changed) {
            return ST_OK;
        }
    }
    return core_error(c, "the event iteration at time %.17g did not settle in %d rounds (the modes or the reset "
                      "keep changing: a reset must reach a fixed point)",
                      c->s.r[VR_TIME], MAX_EVENT_ITERATIONS);
}

/* Inputs or parameters set since the last event may have moved an indicator across 0: settle the modes. */
static Status settle_modes(Instance *c, int *events)
{
    int bad = eval_z(c, X_OF(c), c->za), x_changed;
    if (bad != 0) {
        return indicator_error(c, bad, c->za, "at the start of the step");
    }
    if (!any_crossed(c, c->za)) {
        return ST_OK;
    }
    (*events)++;
    return event_iteration(c, &x_changed);
}
#endif

static Status update_derivatives(Instance *c)
{
#if NX > 0 && !IS_DISCRETE
    int bad, j;
    Status valid;
    if (c->s.derivatives_valid) {
        return ST_OK;
    }
    valid = check_valid(c, X_OF(c));
    if (valid != ST_OK) {
        return valid;
    }
    bad = eval_f(c, X_OF(c), U_OF(c), c->dx_tmp);
    if (bad != 0) {
        return core_error(c, "the derivative %s is not finite (%g) at time %.17g",
                          bad > 0 ? REAL_NAMES[VR_DX + bad - 1] : "(evaluation failed)",
                          bad > 0 ? c->dx_tmp[bad - 1] : NAN, c->s.r[VR_TIME]);
    }
    for (j = 0; j < NX; j++) c->s.r[VR_DX + j] = c->dx_tmp[j];
    c->s.derivatives_valid = 1;
#else
    (void)c;
#endif
    return ST_OK;
}

static Status update_outputs(Instance *c)
{
#if !IS_DISCRETE
    int bad, j;
    Status valid;
    if (c->s.outputs_valid) {
        return ST_OK;
    }
    valid = check_valid(c, X_OF(c));
    if (valid != ST_OK) {
        return valid;
    }
    bad = eval_g(c, X_OF(c), U_OF(c), c->y_tmp);
    if (bad != 0) {
        return core_error(c, "the output %s is not finite (%g) at time %.17g",
                          bad > 0 ? REAL_NAMES[VR_Y + bad - 1] : "(evaluation failed)",
                          bad > 0 ? c->y_tmp[bad - 1] : NAN, c->s.r[VR_TIME]);
    }
    for (j = 0; j < NY; j++) c->s.r[VR_Y + j] = c->y_tmp[j];
    c->s.outputs_valid = 1;
#else
    (void)c; /* the outputs of a discrete-time model hold the last sample: nothing to evaluate */
#endif
    return ST_OK;
}

static Status update_indicators(Instance *c)
{
#if NZ > 0
    int bad, j;
    if (c->s.indicators_valid) {
        return ST_OK;
    }
    bad = eval_z(c, X_OF(c), c->zt);
    if (bad != 0) {
        return indicator_error(c, bad, c->zt, "");
    }
    /* The importer sees z - DBL_MIN while the mode is 0: leaving z = 0 upwards (a joint starting to move from
     * rest) is then a sign change its root finder reports, and not a zero it ignores. */
    for (j = 0; j < NZ; j++) c->s.r[VR_Z + j] = c->s.m[j] != 0.0 ? c->zt[j] : c->zt[j] - DBL_MIN;
    c->s.indicators_valid = 1;
#else
    (void)c;
#endif
    return ST_OK;
}

/* ------------------------------------------------------------------------ */
/* instance life cycle                                                      */
/* ------------------------------------------------------------------------ */

static void core_set_start_values(Instance *c)
{
    int j;
    memset(&c->s, 0, sizeof c->s);
    for (j = 0; j < N_REAL; j++) {
        c->s.r[j] = REAL_START[j];
    }
    for (j = 0; j < N_INT; j++) {
        c->s.i[j] = INT_START[j];
    }
    c->s.mode = MODE_INSTANTIATED;
    c->s.outputs_valid = IS_DISCRETE;
}

static void core_init(Instance *c, const char *name, int is_cosimulation, int logging_on)
{
    int k;
    memset(c, 0, sizeof *c);
    snprintf(c->instance_name, sizeof c->instance_name, "%s", name ? name : "");
    c->is_cosimulation = is_cosimulation;
    c->logging_on = logging_on;
    /* Errors and discards reach the importer unless it switches them off; call tracing is opt-in. */
    c->category_on[CAT_ERROR] = 1;
    c->category_on[CAT_DISCARD] = 1;
    c->category_on[CAT_WARNING] = 1;
    for (k = 0; k < N_CATEGORIES; k++) {
        if (logging_on) {
            c->category_on[k] = 1;
        }
    }
    core_set_start_values(c);
}

static Status core_enter_initialization(Instance *c, double start_time)
{
    if (!core_mode_ok(c, BIT(MODE_INSTANTIATED), "EnterInitializationMode")) {
        return ST_ERROR;
    }
    if (!isfinite(start_time)) {
        return core_error(c, "startTime = %g is not finite", start_time);
    }
    c->s.start_time = start_time;
    c->s.r[VR_TIME] = start_time;
    c->s.last_successful_time = start_time;
    c->s.sample_index = 0;
    c->s.mode = MODE_INIT;
    invalidate(c);
    return ST_OK;
}

static Status core_exit_initialization(Instance *c)
{
    if (!core_mode_ok(c, BIT(MODE_INIT), "ExitInitializationMode")) {
        return ST_ERROR;
    }
    if (check_valid(c, X_OF(c)) != ST_OK) {
        return ST_ERROR;
    }
#if NZ > 0
    {
        /* the initial modes: the event iteration at the start values */
        int x_changed;
        if (event_iteration(c, &x_changed) != ST_OK) {
            return ST_ERROR;
        }
    }
#endif
    if (update_outputs(c) != ST_OK || update_derivatives(c) != ST_OK) {
        return ST_ERROR;
    }
    c->s.mode = c->is_cosimulation ? MODE_STEP : MODE_EVENT;
    return ST_OK;
}

static Status core_terminate(Instance *c)
{
    /* Terminate is accepted after an error too, so that masters can always clean up. */
    if (!core_mode_ok(c, BIT(MODE_STEP) | BIT(MODE_EVENT) | BIT(MODE_CONTINUOUS) | BIT(MODE_ERROR) |
                             BIT(MODE_INIT),
                      "Terminate")) {
        return ST_ERROR;
    }
    if (c->s.mode != MODE_ERROR) {
        /* Outputs and derivatives read after Terminate must belong to the final state. */
        if (update_outputs(c) != ST_OK || update_derivatives(c) != ST_OK || update_indicators(c) != ST_OK) {
            /* e.g. the last trial state of a Model Exchange integrator was outside the valid domain, or its
             * outputs overflow: what cannot be evaluated is refused by GetReal from now on */
            c->s.mode = MODE_TERMINATED;
            core_log(c, ST_WARNING, CAT_WARNING, "Terminate: the outputs, derivatives or event indicators cannot be "
                     "evaluated at the final state; reading them is an error");
            return ST_WARNING;
        }
    }
    c->s.mode = MODE_TERMINATED;
    return ST_OK;
}

static Status core_reset(Instance *c)
{
    if (c->logging_on && c->category_on[CAT_CALLS]) {
        core_log(c, ST_OK, CAT_CALLS, "Reset");
    }
    core_set_start_values(c);
    return ST_OK;
}

/* ------------------------------------------------------------------------ */
/* variable access                                                          */
/* ------------------------------------------------------------------------ */

static int real_settable(const Instance *c, int kind)
{
    int m = c->s.mode;
    switch (kind) {
    case KIND_INPUT:
        return m == MODE_INSTANTIATED || m == MODE_INIT || m == MODE_STEP || m == MODE_EVENT ||
               m == MODE_CONTINUOUS;
    case KIND_STATE:
    case KIND_FIXED:
        return m == MODE_INSTANTIATED || m == MODE_INIT;
    case KIND_TUNABLE:
        return m == MODE_INSTANTIATED || m == MODE_INIT || m == MODE_STEP || m == MODE_EVENT;
    default:
        return 0;
    }
}

static const char *kind_name(int kind)
{
    static const char *const names[] = {"independent variable", "state", "derivative", "input",
                                        "fixed parameter", "tunable parameter", "output", "event indicator"};
    return kind >= 0 && kind < (int)(sizeof names / sizeof names[0]) ? names[kind] : "variable";
}

static Status core_set_real(Instance *c, const unsigned int vr[], size_t n, const double value[])
{
    size_t j;
    if (n > 0 && (vr == NULL || value == NULL)) {
        return core_error(c, "SetReal: NULL value-reference or value array with n = %zu", n);
    }
    if (!core_mode_ok(c, ANY_MODE & ~(BIT(MODE_ERROR) | BIT(MODE_TERMINATED)), "SetReal")) {
        return ST_ERROR;
    }
    /* all or nothing: every value is checked before any is set, so that an Error changes no variable */
    for (j = 0; j < n; j++) {
        unsigned int v = vr[j];
        int kind;
        if (v >= (unsigned int)N_REAL) {
            return core_error(c, "SetReal: unknown value reference %u (Float64 references are 0..%d)", v,
                              N_REAL - 1);
        }
        kind = REAL_KIND[v];
        if (!real_settable(c, kind)) {
            return core_error(c, "variable %s (%s) cannot be set in %s", REAL_NAMES[v], kind_name(kind),
                              mode_name(c->s.mode));
        }
        if (!isfinite(value[j])) {
            return core_error(c, "variable %s = %g is not finite", REAL_NAMES[v], value[j]);
        }
        if (value[j] < REAL_MIN[v] || value[j] > REAL_MAX[v]) {
            return core_error(c, "variable %s = %.17g is outside its range [%.17g, %.17g]", REAL_NAMES[v],
                              value[j], REAL_MIN[v], REAL_MAX[v]);
        }
    }
    if (n > 0) {
        /* the validity margins stay checked when no variable they depend on changed (the plant's margins
         * depend on the pose, not on the forces that an importer sets every step) */
#if NV > 0
        int still_valid = c->s.validity_checked;
        for (j = 0; j < n; j++) still_valid = still_valid && !VALID_DEP[vr[j]];
#endif
        for (j = 0; j < n; j++) c->s.r[vr[j]] = value[j];
        invalidate(c);
#if NV > 0
        c->s.validity_checked = still_valid;
#endif
    }
    return ST_OK;
}

static Status core_get_real(Instance *c, const unsigned int vr[], size_t n, double value[])
{
    size_t j;
    int need_y = 0, need_dx = 0, need_z = 0;
    if (n > 0 && (vr == NULL || value == NULL)) {
        return core_error(c, "GetReal: NULL value-reference or value array with n = %zu", n);
    }
    for (j = 0; j < n; j++) {
        if (vr[j] >= (unsigned int)N_REAL) {
            return core_error(c, "GetReal: unknown value reference %u (Float64 references are 0..%d)", vr[j],
                              N_REAL - 1);
        }
        need_y |= REAL_KIND[vr[j]] == KIND_OUTPUT;
        need_dx |= REAL_KIND[vr[j]] == KIND_DERIVATIVE;
        need_z |= REAL_KIND[vr[j]] == KIND_INDICATOR;
    }
    if (c->s.mode == MODE_TERMINATED) {
        /* after Terminate, only what was evaluated at the final state: never a stale or overflowing value */
        for (j = 0; j < n; j++) {
            int kind = REAL_KIND[vr[j]];
            if ((kind == KIND_OUTPUT && !c->s.outputs_valid) || (kind == KIND_DERIVATIVE && !c->s.derivatives_valid) ||
                (kind == KIND_INDICATOR && !c->s.indicators_valid)) {
                return core_error(c, "GetReal: %s (%s) is not available: it could not be evaluated at the final "
                                  "state", REAL_NAMES[vr[j]], kind_name(kind));
            }
        }
    } else if (c->s.mode != MODE_ERROR && c->s.mode != MODE_INSTANTIATED) {
        /* In Error the last (finite) values are returned for diagnosis, without re-evaluation. */
        Status status = ST_OK;
        if (need_y) {
            status = update_outputs(c);
        }
        if (status == ST_OK && need_dx) {
            status = update_derivatives(c);
        }
        if (status == ST_OK && need_z) {
            status = update_indicators(c);
        }
        if (status != ST_OK) {
            return status;
        }
    }
    for (j = 0; j < n; j++) {
        value[j] = c->s.r[vr[j]];
    }
    return ST_OK;
}

static Status core_set_int(Instance *c, const unsigned int vr[], size_t n, const int value[])
{
    size_t j;
    if (n > 0 && (vr == NULL || value == NULL)) {
        return core_error(c, "SetInteger: NULL value-reference or value array with n = %zu", n);
    }
    if (!core_mode_ok(c, ANY_MODE & ~(BIT(MODE_ERROR) | BIT(MODE_TERMINATED)), "SetInteger")) {
        return ST_ERROR;
    }
    for (j = 0; j < n; j++) {
        unsigned int v = vr[j];
        if (v < (unsigned int)VR_INT0 || v >= (unsigned int)(VR_INT0 + N_INT)) {
            return core_error(c, "SetInteger: unknown value reference %u", v);
        }
        v -= VR_INT0;
        if (!real_settable(c, KIND_TUNABLE)) {
            return core_error(c, "variable %s (tunable parameter) cannot be set in %s", INT_NAMES[v],
                              mode_name(c->s.mode));
        }
        if (value[j] < INT_LO[v] || value[j] > INT_HI[v]) {
            return core_error(c, "variable %s = %d is outside its range [%d, %d]", INT_NAMES[v], value[j],
                              INT_LO[v], INT_HI[v]);
        }
    }
    for (j = 0; j < n; j++) {  /* all checked first: an Error changes no variable */
        c->s.i[vr[j] - VR_INT0] = value[j];
    }
    return ST_OK;
}

static Status core_get_int(Instance *c, const unsigned int vr[], size_t n, int value[])
{
    size_t j;
    if (n > 0 && (vr == NULL || value == NULL)) {
        return core_error(c, "GetInteger: NULL value-reference or value array with n = %zu", n);
    }
    for (j = 0; j < n; j++) {
        unsigned int v = vr[j];
        if (v < (unsigned int)VR_INT0 || v >= (unsigned int)(VR_INT0 + N_INT)) {
            return core_error(c, "GetInteger: unknown value reference %u", v);
        }
        value[j] = c->s.i[v - VR_INT0];
    }
    return ST_OK;
}

/* Getters/setters of types this FMU has no variables of: only n == 0 is valid. */
static Status core_no_variables(Instance *c, size_t n, const char *call)
{
    if (n == 0) {
        return ST_OK;
    }
    return core_error(c, "%s: this FMU has no variables of this type (%zu value references given)", call, n);
}

/* ------------------------------------------------------------------------ */
/* co-simulation: doStep with RK4 or Dormand-Prince 5(4), state events      */
/* ------------------------------------------------------------------------ */

#if HAS_SOLVER
/* One classical RK4 step of size h from x into out (x and out distinct); codes as eval_f. */
static int rk4_step(Instance *c, const double *x, double h, double *out)
{
    const double *u = U_OF(c);
    int j, bad;
    if ((bad = eval_f(c, x, u, c->k[0])) != 0) return bad;
    for (j = 0; j < NX; j++) c->xs[j] = x[j] + 0.5 * h * c->k[0][j];
    if ((bad = eval_f(c, c->xs, u, c->k[1])) != 0) return bad;
    for (j = 0; j < NX; j++) c->xs[j] = x[j] + 0.5 * h * c->k[1][j];
    if ((bad = eval_f(c, c->xs, u, c->k[2])) != 0) return bad;
    for (j = 0; j < NX; j++) c->xs[j] = x[j] + h * c->k[2][j];
    if ((bad = eval_f(c, c->xs, u, c->k[3])) != 0) return bad;
    for (j = 0; j < NX; j++) {
        out[j] = x[j] + h / 6.0 * (c->k[0][j] + 2.0 * c->k[1][j] + 2.0 * c->k[2][j] + c->k[3][j]);
    }
    return first_non_finite(out, NX);
}

/* Dormand & Prince (1980) RK5(4)7M tableau. */
/* nodes c = 0, 1/5, 3/10, 4/5, 8/9, 1, 1 are not needed: the model is autonomous */
static const double DP_A[7][6] = {
    {0, 0, 0, 0, 0, 0},
    {1.0 / 5, 0, 0, 0, 0, 0},
    {3.0 / 40, 9.0 / 40, 0, 0, 0, 0},
    {44.0 / 45, -56.0 / 15, 32.0 / 9, 0, 0, 0},
    {19372.0 / 6561, -25360.0 / 2187, 64448.0 / 6561, -212.0 / 729, 0, 0},
    {9017.0 / 3168, -355.0 / 33, 46732.0 / 5247, 49.0 / 176, -5103.0 / 18656, 0},
    {35.0 / 384, 0, 500.0 / 1113, 125.0 / 192, -2187.0 / 6784, 11.0 / 84}};
/* difference between the 5th-order and the embedded 4th-order weights */
static const double DP_E[7] = {71.0 / 57600, 0, -71.0 / 16695, 71.0 / 1920, -17253.0 / 339200, 22.0 / 525,
                               -1.0 / 40};

/* One Dormand-Prince step of size h from x with c->k[0] = f(x) given (it is kept): the 5th-order solution
 * into out, the stages into c->k[1..6]. Returns the RMS error estimate, INFINITY when a stage is not finite. */
static double dp_step(Instance *c, const double *x, double h, double *out)
{
    const double rtol = c->s.r[VR_RTOL], atol = c->s.r[VR_ATOL];
    double sum = 0.0;
    int s, j, m, bad = 0;
    for (s = 1; s < 7 && bad == 0; s++) {
        for (j = 0; j < NX; j++) {
            double acc = 0.0;
            for (m = 0; m < s; m++) acc += DP_A[s][m] * c->k[m][j];
            c->xs[j] = x[j] + h * acc;
        }
        bad = eval_f(c, c->xs, U_OF(c), c->k[s]);
    }
    if (bad != 0) {
        return INFINITY;
    }
    for (j = 0; j < NX; j++) {
        double e = 0.0, sc;
        out[j] = c->xs[j]; /* the 7th stage point is the 5th-order solution */
        for (m = 0; m < 7; m++) e += DP_E[m] * c->k[m][j];
        e *= h;
        sc = atol + rtol * fmax(fabs(x[j]), fabs(out[j]));
        sum += (e / sc) * (e / sc);
    }
    return sqrt(sum / NX);
}

#if NZ > 0
/* A trial step of `method` from the instance's state (the start of the step: RK4 from scratch, DOPRI5
 * with c->k[0] = f(x) of the step) over dt into c->xt, with the indicators there in c->zt. */
static int trial_step(Instance *c, int method, double dt)
{
    int bad;
    if (method == SOLVER_RK4) {
        bad = rk4_step(c, X_OF(c), dt, c->xt);
    } else {
        bad = isfinite(dp_step(c, X_OF(c), dt, c->xt)) ? 0 : -1;
    }
    return bad != 0 ? bad : eval_z(c, c->xt, c->zt);
}

/* A solver step from (t, x) over dt ended at c->xn. If an indicator left the domain of its mode there, the
 * earliest crossing is located (a bracketed Illinois search per crossed indicator, on trial steps from the
 * step's start, to EVENT_TIME_TOL), the state moves there, the event iteration runs and *t becomes the event
 * time (*located = 1). Otherwise nothing changes (*located = 0). */
static Status step_events(Instance *c, int method, double *t, double dt, int *events, int *located)
{
    const double tol = fmax(EVENT_TIME_TOL, 4.0 * DBL_EPSILON * fabs(*t)) / fabs(dt);
    double hi = 1.0;
    int j, k, bad, x_changed;
    *located = 0;
    bad = eval_z(c, c->xn, c->ze);
    if (bad != 0) {
        return indicator_error(c, bad, c->ze, "at the end of a solver step");
    }
    if (!any_crossed(c, c->ze)) {
        return ST_OK;
    }
    bad = eval_z(c, X_OF(c), c->za);
    if (bad != 0) {
        return indicator_error(c, bad, c->za, "at the start of a solver step");
    }
    memcpy(c->xe, c->xn, sizeof c->xe);
    for (j = 0; j < NZ; j++) {
        double lo = 0.0, f_lo = c->za[j], f_hi = c->ze[j];
        int side = 0;
        if (!crossed(c, c->ze, j)) {
            continue; /* not crossed before the earliest crossing found so far */
        }
        for (k = 0; k < 100 && hi - lo > tol; k++) {
            double theta = (lo * f_hi - hi * f_lo) / (f_hi - f_lo); /* regula falsi */
            if (!(theta > lo && theta < hi)) {
                theta = 0.5 * (lo + hi);
            }
            bad = trial_step(c, method, theta * dt);
            if (bad != 0) {
                return core_error(c, "locating a state event in the step from t = %.17g (dt = %g): the trial "
                                  "state is not finite", *t, dt);
            }
            if (crossed(c, c->zt, j)) {
                hi = theta;
                f_hi = c->zt[j];
                memcpy(c->xe, c->xt, sizeof c->xe);
                memcpy(c->ze, c->zt, sizeof c->ze);
                if (side == 1) f_lo *= 0.5; /* Illinois: the end kept twice is halved */
                side = 1;
            } else {
                lo = theta;
                f_lo = c->zt[j];
                if (side == -1) f_hi *= 0.5;
                side = -1;
            }
        }
    }
    memcpy(X_OF(c), c->xe, sizeof(double) * NX);
    *t = hi == 1.0 ? *t + dt : *t + hi * dt;
    c->s.r[VR_TIME] = *t;
    *located = 1;
    if (++*events > MAX_EVENTS_PER_STEP) {
        return ST_DISCARD;
    }
    return event_iteration(c, &x_changed);
}
#endif

static Status rk4(Instance *c, double t0, double H, int *events)
{
    const int n_sub = c->s.i[VR_NSUB - VR_INT0];
    const double h = H / n_sub;
    double *x = X_OF(c);
    double t = t0;
    int k, j, bad = 0;
    (void)events; /* counted by the event handling, when the model has indicators */
    for (k = 0; k < n_sub; k++) {
        const double t_next = k + 1 == n_sub ? t0 + H : t0 + (k + 1) * h;
        int clean = 1; /* no event yet in this sub-step: it is exactly h long (bit-identical to plain RK4) */
        while (t < t_next) {
            const double dt = clean ? h : t_next - t;
            bad = rk4_step(c, x, dt, c->xn);
            if (bad != 0) {
                /* two causes look alike here: a sub-step too long for a stiff model, and a state that left the
                   model's domain; the message names both and what to try for the first */
                return core_error(c, "RK4: the state or its derivative %s became non-finite in sub-step %d of the "
                                  "step from t = %.17g (h = %g). Either the sub-step is too long for RK4 on this "
                                  "model (stiff dynamics): raise n_substeps (now %d) or set solver = 2 "
                                  "(Dormand-Prince with error control); or the state left the model's valid domain",
                                  bad > 0 ? REAL_NAMES[VR_X + bad - 1] : "(evaluation failed)", k, t0, h, n_sub);
            }
#if NZ > 0
            {
                int located;
                Status status = step_events(c, SOLVER_RK4, &t, dt, events, &located);
                if (status == ST_DISCARD) {
                    c->s.last_successful_time = t;
                    invalidate(c);
                    core_log(c, ST_DISCARD, CAT_DISCARD, "RK4: more than %d state events in the step from t = %.17g "
                             "(Zeno behaviour or chattering); it stopped at the last event, t = %.17g",
                             MAX_EVENTS_PER_STEP, t0, t);
                    return ST_DISCARD;
                }
                if (status != ST_OK) {
                    return status;
                }
                if (located) {
                    clean = 0;
                    continue;
                }
            }
#endif
            for (j = 0; j < NX; j++) x[j] = c->xn[j];
            t = t_next;
        }
    }
    return ST_OK;
}

static Status dopri5(Instance *c, double t0, double H, int *events)
{
    const double rtol = c->s.r[VR_RTOL], atol = c->s.r[VR_ATOL];
    const int max_steps = c->s.i[VR_MAXSTEPS - VR_INT0];
    const double t_end = t0 + H;
    double *x = X_OF(c);
    double t = t0, h, err = 0.0;
    int steps = 0, have_k1 = 0, j;
    const char *reason = NULL;

    (void)events;
    h = c->s.h_next > 0.0 ? c->s.h_next : H;
    while (t < t_end) {
        double h_min = 16.0 * 2.220446049250313e-16 * fmax(fabs(t), 1.0);
        int last = 0;
        if (steps >= max_steps) {
            reason = "the step budget max_steps was exhausted";
            break;
        }
        if (h >= (t_end - t) - h_min) {
            /* the final step: clipped to t_end, however small (t_end - t may lie below h_min) */
            h = t_end - t;
            last = 1;
        }
        if (!last && h < h_min) {
            reason = "the step size fell below the minimum resolvable step";
            break;
        }
        steps++;
        if (!have_k1) {
            if (eval_f(c, x, U_OF(c), c->k[0]) != 0) {
                reason = "the derivative is not finite at the start of the step";
                break;
            }
            have_k1 = 1;
        }
        err = dp_step(c, x, h, c->xn);
        if (err <= 1.0) {
#if NZ > 0
            int located;
            double t_event = t;
            Status status = step_events(c, SOLVER_DOPRI5, &t_event, h, events, &located);
            if (status == ST_DISCARD) {
                t = t_event;
                reason = "more state events than one doStep handles (Zeno behaviour or chattering)";
                break;
            }
            if (status != ST_OK) {
                return status;
            }
            if (located) {
                t = last && t_event == t + h ? t_end : t_event;
                have_k1 = 0; /* the state and the modes changed: the first stage is re-evaluated */
                continue;
            }
#endif
            t = last ? t_end : t + h;
            for (j = 0; j < NX; j++) {
                x[j] = c->xn[j];
                c->k[0][j] = c->k[6][j]; /* first same as last */
            }
            h *= fmin(5.0, fmax(0.2, 0.9 * pow(fmax(err, 1e-10), -0.2)));
            if (!last) {
                c->s.h_next = h;
            }
        } else {
            h *= isfinite(err) ? fmax(0.2, 0.9 * pow(err, -0.2)) : 0.25;
        }
    }
    c->s.r[VR_TIME] = t;
    c->s.last_successful_time = t;
    if (reason != NULL) {
        invalidate(c);
        core_log(c, ST_DISCARD, CAT_DISCARD,
                 "DOPRI5 cannot meet rel_tol = %g, abs_tol = %g: %s (%d steps, h = %g, error estimate %g); "
                 "the step from t = %.17g stopped at t = %.17g instead of %.17g",
                 rtol, atol, reason, steps, h, err, t0, t, t_end);
        return ST_DISCARD;
    }
    return ST_OK;
}
#endif

#if IS_DISCRETE
/* Every sample instant t_k = start + k*Ts in [t0, t0 + H): y(k) = g(x(k), u, p), x(k+1) = f(x(k), u', p) with
 * u' = u, or u with the fed-back outputs y(k) in place in free run; the outputs hold y(k). At most
 * max_samples of them: then Discard at the instant of the next unprocessed sample. */
static Status discrete_step(Instance *c, double t0, double H)
{
    const double ts = SAMPLE_PERIOD;
    const int budget = c->s.i[VR_MAXSAMPLES - VR_INT0];
    /* instants strictly before the step's end (as doubles: a huge step must not overflow an integer) */
    const double k_end = ceil((t0 + H - c->s.start_time) / ts - SAMPLE_TOL);
    const double due = k_end - (double)c->s.sample_index;
    long long n, k;
    int j, bad;
    const double *u = U_OF(c);
    if (!(due <= (double)budget)) {
        n = budget; /* also for a NaN or an infinite count */
    } else {
        n = due > 0.0 ? (long long)due : 0;
    }
    if ((double)c->s.sample_index + (double)n > SAMPLE_INDEX_MAX) {
        return core_error(c, "DoStep: the sample counter would pass 2^53 samples (sample %lld + %lld)",
                          c->s.sample_index, n);
    }
    for (k = 0; k < n; k++) {
        bad = eval_g(c, X_OF(c), U_OF(c), c->y_tmp);
        if (bad != 0) {
            return core_error(c, "the output %s is not finite (%g) at sample %lld (t = %.17g)",
                              bad > 0 ? REAL_NAMES[VR_Y + bad - 1] : "(evaluation failed)",
                              bad > 0 ? c->y_tmp[bad - 1] : NAN, c->s.sample_index,
                              c->s.start_time + (double)c->s.sample_index * ts);
        }
#if N_FEEDBACK > 0
        if (c->s.i[VR_FREE_RUN - VR_INT0] != 0) {
            memcpy(c->u_eff, U_OF(c), sizeof(double) * NU);
            for (j = 0; j < N_FEEDBACK; j++) c->u_eff[FEEDBACK_U[j]] = c->y_tmp[FEEDBACK_Y[j]];
            u = c->u_eff;
        }
#endif
#if NX > 0
        bad = eval_f(c, X_OF(c), u, c->xn);
        if (bad != 0) {
            return core_error(c, "the next discrete state %s is not finite at sample %lld (t = %.17g)",
                              bad > 0 ? REAL_NAMES[VR_X + bad - 1] : "(evaluation failed)", c->s.sample_index,
                              c->s.start_time + (double)c->s.sample_index * ts);
        }
        for (j = 0; j < NX; j++) c->s.r[VR_X + j] = c->xn[j];
#endif
        for (j = 0; j < NY; j++) c->s.r[VR_Y + j] = c->y_tmp[j];
        c->s.sample_index++;
    }
    (void)u;
    invalidate(c);
    if (!(due <= (double)budget)) {
        const double t = c->s.start_time + (double)c->s.sample_index * ts; /* computed, never accumulated */
        c->s.r[VR_TIME] = t;
        c->s.last_successful_time = t;
        core_log(c, ST_DISCARD, CAT_DISCARD, "DoStep from t = %.17g over %g s spans %.17g sample instants, more than "
                 "max_samples = %d: it advanced %d whole samples to t = %.17g", t0, H, due, budget, budget, t);
        return ST_DISCARD;
    }
    c->s.r[VR_TIME] = t0 + H;
    c->s.last_successful_time = t0 + H;
    return ST_OK;
}
#endif

static Status core_do_step(Instance *c, double t0, double H)
{
    Status status = ST_OK;
    int events = 0;
    if (!core_mode_ok(c, BIT(MODE_STEP), "DoStep")) {
        return ST_ERROR;
    }
    if (!isfinite(H) || H < 0.0) {
        return core_error(c, "DoStep: communicationStepSize = %g must be finite and >= 0", H);
    }
    if (!isfinite(t0) || fabs(t0 - c->s.r[VR_TIME]) > 1e-9 * fmax(1.0, fabs(t0))) {
        return core_error(c, "DoStep: currentCommunicationPoint = %.17g differs from the FMU time %.17g", t0,
                          c->s.r[VR_TIME]);
    }
    if (!isfinite(t0 + H)) {
        return core_error(c, "DoStep: the end of the step, %.17g + %.17g, is not a finite time", t0, H);
    }
    if (H == 0.0) {
        return ST_OK;
    }
#if IS_DISCRETE
    (void)events;
    status = discrete_step(c, t0, H);
    if (status == ST_ERROR) {
        return status;
    }
#else
#if NZ > 0
    status = settle_modes(c, &events);
    if (status != ST_OK) {
        return status;
    }
#endif
#if HAS_SOLVER
    if (c->s.i[VR_SOLVER - VR_INT0] == SOLVER_RK4) {
        status = rk4(c, t0, H, &events);
    } else {
        status = dopri5(c, t0, H, &events);
    }
    if (status == ST_ERROR) {
        return status;
    }
#endif
    (void)events;
    invalidate(c);
    if (status == ST_OK) {
        c->s.r[VR_TIME] = t0 + H;
        c->s.last_successful_time = t0 + H;
    }
#endif
    if (check_valid(c, X_OF(c)) != ST_OK) {
        return ST_ERROR;
    }
    return status;
}

/* ------------------------------------------------------------------------ */
/* model exchange                                                           */
/* ------------------------------------------------------------------------ */

static Status core_set_time(Instance *c, double t)
{
    if (!core_mode_ok(c, BIT(MODE_EVENT) | BIT(MODE_CONTINUOUS), "SetTime")) {
        return ST_ERROR;
    }
    if (!isfinite(t)) {
        return core_error(c, "SetTime: time = %g is not finite", t);
    }
    c->s.r[VR_TIME] = t;
    return ST_OK;
}

static Status core_set_states(Instance *c, const double x[], size_t n)
{
    size_t j;
    if (!core_mode_ok(c, BIT(MODE_CONTINUOUS), "SetContinuousStates")) {
        return ST_ERROR;
    }
    if (n != (size_t)NX) {
        return core_error(c, "SetContinuousStates: nx = %zu, expected %d", n, NX);
    }
    if (n > 0 && x == NULL) {
        return core_error(c, "SetContinuousStates: NULL states array with nx = %zu", n);
    }
    for (j = 0; j < n; j++) {
        if (!isfinite(x[j])) {
            return core_error(c, "SetContinuousStates: state %s = %g is not finite", REAL_NAMES[VR_X + j], x[j]);
        }
    }
    for (j = 0; j < n; j++) c->s.r[VR_X + j] = x[j];
    invalidate(c);
    return ST_OK;
}

static Status core_get_states(Instance *c, double x[], size_t n)
{
    size_t j;
    if (n != (size_t)NX) {
        return core_error(c, "GetContinuousStates: nx = %zu, expected %d", n, NX);
    }
    if (n > 0 && x == NULL) {
        return core_error(c, "GetContinuousStates: NULL array with nx = %zu", n);
    }
    for (j = 0; j < n; j++) x[j] = c->s.r[VR_X + j];
    return ST_OK;
}

static Status core_get_derivatives(Instance *c, double dx[], size_t n)
{
    size_t j;
    if (IS_DISCRETE) {
        return core_error(c, "GetDerivatives: a discrete-time model has no continuous states");
    }
    if (!core_mode_ok(c, BIT(MODE_EVENT) | BIT(MODE_CONTINUOUS) | BIT(MODE_INIT) | BIT(MODE_TERMINATED),
                      "GetDerivatives")) {
        return ST_ERROR;
    }
    if (n != (size_t)NX) {
        return core_error(c, "GetDerivatives: nx = %zu, expected %d", n, NX);
    }
    if (n > 0 && dx == NULL) {
        return core_error(c, "GetDerivatives: NULL array with nx = %zu", n);
    }
    if (c->s.mode == MODE_TERMINATED) {
        if (!c->s.derivatives_valid && n > 0) {
            return core_error(c, "GetDerivatives: the derivatives could not be evaluated at the final state");
        }
    } else {
        Status status = update_derivatives(c);
        if (status != ST_OK) {
            return status;
        }
    }
    for (j = 0; j < n; j++) dx[j] = c->s.r[VR_DX + j];
    return ST_OK;
}

static Status core_get_nominals(Instance *c, double nominal[], size_t n)
{
    size_t j;
    if (n != (size_t)NX) {
        return core_error(c, "GetNominalsOfContinuousStates: nx = %zu, expected %d", n, NX);
    }
    if (n > 0 && nominal == NULL) {
        return core_error(c, "GetNominalsOfContinuousStates: NULL array with nx = %zu", n);
    }
    for (j = 0; j < n; j++) nominal[j] = 1.0;
    return ST_OK;
}

static Status core_get_indicators(Instance *c, double z[], size_t n)
{
    size_t j;
    if (!core_mode_ok(c, BIT(MODE_INIT) | BIT(MODE_EVENT) | BIT(MODE_CONTINUOUS) | BIT(MODE_TERMINATED),
                      "GetEventIndicators")) {
        return ST_ERROR;
    }
    if (n != (size_t)NZ) {
        return core_error(c, "GetEventIndicators: nz = %zu, expected %d", n, NZ);
    }
    if (n > 0 && z == NULL) {
        return core_error(c, "GetEventIndicators: NULL array with nz = %zu", n);
    }
    if (c->s.mode == MODE_TERMINATED) {
        if (!c->s.indicators_valid && n > 0) {
            return core_error(c, "GetEventIndicators: the indicators could not be evaluated at the final state");
        }
    } else {
        Status status = update_indicators(c);
        if (status != ST_OK) {
            return status;
        }
    }
    for (j = 0; j < n; j++) z[j] = c->s.r[VR_Z + j];
    return ST_OK;
}

/* NewDiscreteStates / UpdateDiscreteStates: the whole event iteration in one call (no further round is needed);
 * *x_changed: the reset moved a continuous state. */
static Status core_update_discrete(Instance *c, int *x_changed, const char *call)
{
    *x_changed = 0;
    if (!core_mode_ok(c, BIT(MODE_EVENT), call)) {
        return ST_ERROR;
    }
#if NZ > 0
    return event_iteration(c, x_changed);
#else
    return ST_OK;
#endif
}

/* CompletedIntegratorStep: Discard for a state outside the valid domain; *enter_event when an indicator's
 * sign disagrees with its mode (a crossing the importer's root finder did not report is not lost). */
static Status core_completed_step(Instance *c, int *enter_event)
{
    Status status;
    *enter_event = 0;
    if (!core_mode_ok(c, BIT(MODE_CONTINUOUS), "CompletedIntegratorStep")) {
        return ST_ERROR;
    }
    status = check_valid(c, X_OF(c));
    if (status != ST_OK) {
        return status;
    }
#if NZ > 0
    status = update_indicators(c);
    if (status != ST_OK) {
        return status;
    }
    *enter_event = any_crossed(c, c->s.r + VR_Z);
#endif
    return ST_OK;
}

/* ------------------------------------------------------------------------ */
/* directional derivatives (CasADi forward mode)                            */
/* ------------------------------------------------------------------------ */

static Status core_directional(Instance *c, const unsigned int unknowns[], size_t n_unknown,
                               const unsigned int knowns[], size_t n_known, const double seed[],
                               double sensitivity[])
{
    size_t j;
    int m;
    if (!core_mode_ok(c, BIT(MODE_INIT) | BIT(MODE_STEP) | BIT(MODE_EVENT) | BIT(MODE_CONTINUOUS) |
                             BIT(MODE_TERMINATED),
                      "GetDirectionalDerivative")) {
        return ST_ERROR;
    }
    if ((n_known > 0 && (knowns == NULL || seed == NULL)) || (n_unknown > 0 && (unknowns == NULL || sensitivity == NULL))) {
        return core_error(c, "GetDirectionalDerivative: NULL array with nUnknown = %zu, nKnown = %zu", n_unknown,
                          n_known);
    }
    {
        /* the derivatives of a model outside its valid domain are meaningless */
        Status valid = check_valid(c, X_OF(c));
        if (valid != ST_OK) {
            return valid;
        }
    }
    memset(c->seed_x, 0, sizeof c->seed_x);
    memset(c->seed_u, 0, sizeof c->seed_u);
    memset(c->seed_p, 0, sizeof c->seed_p);
    for (j = 0; j < n_known; j++) {
        unsigned int v = knowns[j];
        if (!isfinite(seed[j])) {
            return core_error(c, "GetDirectionalDerivative: seed %zu = %g is not finite", j, seed[j]);
        }
        if (v >= VR_X && v < (unsigned int)(VR_X + NX)) {
            c->seed_x[v - VR_X] += seed[j];
        } else if (v >= VR_U && v < (unsigned int)(VR_U + NU)) {
            c->seed_u[v - VR_U] += seed[j];
        } else if (v >= VR_P && v < (unsigned int)(VR_P + NP)) {
            c->seed_p[v - VR_P] += seed[j];
        } else {
            return core_error(c, "GetDirectionalDerivative: known %u (%s) is not a state, input or parameter", v,
                              v < (unsigned int)N_REAL ? REAL_NAMES[v] : "unknown value reference");
        }
    }
#if IS_DISCRETE
    /* the held outputs of a discrete-time model depend on no current state, input or parameter */
    memset(c->sens_y, 0, sizeof c->sens_y);
#else
    set_args(c, X_OF(c), U_OF(c));
    c->arg[4] = c->seed_x;
    c->arg[5] = c->seed_u;
    c->arg[6] = c->seed_p;
    c->res[0] = c->sens_dx;
    c->res[1] = c->sens_y;
    if (mdl_jvp(c->arg, c->res, c->iw, c->w, 0) != 0) {
        return core_error(c, "evaluation of the directional derivative failed");
    }
    for (m = 0; m < NX; m++) {
        if (!isfinite(c->sens_dx[m])) {
            return core_error(c, "GetDirectionalDerivative: the sensitivity of %s is not finite (%g)",
                              REAL_NAMES[VR_DX + m], c->sens_dx[m]);
        }
    }
#endif
    for (m = 0; m < NY; m++) {
        if (!isfinite(c->sens_y[m])) {
            return core_error(c, "GetDirectionalDerivative: the sensitivity of %s is not finite (%g)",
                              REAL_NAMES[VR_Y + m], c->sens_y[m]);
        }
    }
    for (j = 0; j < n_unknown; j++) {
        unsigned int v = unknowns[j];
        if (v >= VR_DX && v < (unsigned int)(VR_DX + NX) && !IS_DISCRETE) {
            sensitivity[j] = c->sens_dx[v - VR_DX];
        } else if (v >= VR_Y && v < (unsigned int)(VR_Y + NY)) {
            sensitivity[j] = c->sens_y[v - VR_Y];
        } else if (v >= VR_X && v < (unsigned int)(VR_X + NX)) {
            sensitivity[j] = c->seed_x[v - VR_X];
        } else {
            return core_error(c, "GetDirectionalDerivative: unknown %u (%s) is not an output, state or derivative",
                              v, v < (unsigned int)N_REAL ? REAL_NAMES[v] : "unknown value reference");
        }
    }
    return ST_OK;
}

/* ------------------------------------------------------------------------ */
/* FMU state: get / set / free / serialize                                  */
/* ------------------------------------------------------------------------ */

/* The serialized form: this header, then the Snapshot bytes. */
typedef struct {
    char magic[8];            /* "FMUSTAT" */
    uint32_t version;         /* STATE_FORMAT_VERSION */
    uint32_t checksum;        /* CRC-32 (IEEE 802.3, the one of zlib) of the Snapshot bytes */
    char token[64];           /* INSTANTIATION_TOKEN of the FMU that wrote it */
    unsigned long long size;  /* sizeof(Snapshot) */
} StateHeader;

static uint32_t crc32_ieee(const unsigned char *p, size_t n)
{
    uint32_t crc = 0xFFFFFFFFu;
    size_t i;
    int b;
    for (i = 0; i < n; i++) {
        crc ^= p[i];
        for (b = 0; b < 8; b++) {
            crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
        }
    }
    return ~crc;
}

/* Is `state` one of the FMU states allocated by this instance (and not yet freed)? */
static StateNode **find_state(Instance *c, const void *state)
{
    StateNode **link;
    for (link = &c->states; *link != NULL; link = &(*link)->next) {
        if ((const void *)*link == state) {
            return link;
        }
    }
    return NULL;
}

/* A new FMU state in the instance's list, or the existing one `*state` (which must be this instance's). */
static Snapshot *state_slot(Instance *c, void **state, const char *call)
{
    StateNode *node;
    if (*state != NULL) {
        if (find_state(c, *state) == NULL) {
            core_error(c, "%s: the FMU state %p was not allocated by this instance", call, *state);
            return NULL;
        }
        return &((StateNode *)*state)->s;
    }
    node = (StateNode *)calloc(1, sizeof *node);
    if (node == NULL) {
        core_error(c, "%s: out of memory", call);
        return NULL;
    }
    node->next = c->states;
    c->states = node;
    *state = node;
    return &node->s;
}

/* Every field of a snapshot is checked before it can reach the instance, like an input: a corrupt or
 * foreign state must be refused, never index a table, drive a solver or carry a value outside its
 * declared range. Returns 0 (and logs the field) when invalid. */
static int snapshot_ok(Instance *c, const Snapshot *s, const char *call)
{
    int j;
    const char *kind = c->is_cosimulation ? "Co-Simulation" : "Model Exchange";
    unsigned allowed = BIT(MODE_INSTANTIATED) | BIT(MODE_INIT) | BIT(MODE_TERMINATED) |
                       (c->is_cosimulation ? BIT(MODE_STEP) : (BIT(MODE_EVENT) | BIT(MODE_CONTINUOUS)));
    if (s->mode < 0 || s->mode >= N_MODES) {
        core_error(c, "%s: mode = %d is not a mode (0..%d)", call, s->mode, N_MODES - 1);
        return 0;
    }
    if (!(BIT(s->mode) & allowed)) {
        core_error(c, "%s: mode = %d (%s) is not a %s mode of a saved state", call, s->mode, MODE_NAMES[s->mode],
                   kind);
        return 0;
    }
    if ((s->outputs_valid != 0 && s->outputs_valid != 1) || (s->derivatives_valid != 0 && s->derivatives_valid != 1) ||
        (s->validity_checked != 0 && s->validity_checked != 1) ||
        (s->indicators_valid != 0 && s->indicators_valid != 1)) {
        core_error(c, "%s: outputs_valid = %d, derivatives_valid = %d, validity_checked = %d, indicators_valid = %d "
                   "must be 0 or 1", call, s->outputs_valid, s->derivatives_valid, s->validity_checked,
                   s->indicators_valid);
        return 0;
    }
    for (j = 0; j < N_REAL; j++) {
        if (!isfinite(s->r[j])) {
            core_error(c, "%s: variable %s = %g is not finite", call, REAL_NAMES[j], s->r[j]);
            return 0;
        }
        if (s->r[j] < REAL_MIN[j] || s->r[j] > REAL_MAX[j]) {
            core_error(c, "%s: variable %s = %.17g is outside its range [%.17g, %.17g]", call, REAL_NAMES[j],
                       s->r[j], REAL_MIN[j], REAL_MAX[j]);
            return 0;
        }
    }
    for (j = 0; j < N_INT; j++) {
        if (s->i[j] < INT_LO[j] || s->i[j] > INT_HI[j]) {
            core_error(c, "%s: variable %s = %d is outside its range [%d, %d]", call, INT_NAMES[j], s->i[j],
                       INT_LO[j], INT_HI[j]);
            return 0;
        }
    }
    for (j = 0; j < NZ; j++) {
        if (s->m[j] != 0.0 && s->m[j] != 1.0) {
            core_error(c, "%s: the mode of event indicator %s = %g must be 0 or 1", call, REAL_NAMES[VR_Z + j],
                       s->m[j]);
            return 0;
        }
    }
    if (!isfinite(s->start_time) || !isfinite(s->last_successful_time)) {
        core_error(c, "%s: start_time = %g, last_successful_time = %g must be finite", call, s->start_time,
                   s->last_successful_time);
        return 0;
    }
    if (!isfinite(s->h_next) || s->h_next < 0.0) {
        core_error(c, "%s: h_next = %g must be finite and >= 0", call, s->h_next);
        return 0;
    }
    if (s->sample_index < 0) {
        core_error(c, "%s: sample_index = %lld must be >= 0", call, s->sample_index);
        return 0;
    }
#if IS_DISCRETE
    {
        /* the next sample to process lies at the state's time (the first instant >= time) */
        const double expect = s->mode == MODE_INSTANTIATED || s->mode == MODE_INIT
                                  ? 0.0 : ceil((s->r[VR_TIME] - s->start_time) / SAMPLE_PERIOD - SAMPLE_TOL);
        if (!((double)s->sample_index == expect)) {
            core_error(c, "%s: sample_index = %lld does not belong to time %.17g (start %.17g, Ts = %g s): "
                       "expected %.17g", call, s->sample_index, s->r[VR_TIME], s->start_time, SAMPLE_PERIOD, expect);
            return 0;
        }
    }
#endif
    return 1;
}

static Status core_get_state(Instance *c, void **state)
{
    Snapshot *snap;
    if (state == NULL) {
        return core_error(c, "GetFMUState: NULL state pointer");
    }
    if (!core_mode_ok(c, ANY_MODE & ~BIT(MODE_ERROR), "GetFMUState")) {
        return ST_ERROR;
    }
    snap = state_slot(c, state, "GetFMUState");
    if (snap == NULL) {
        return ST_ERROR;
    }
    memcpy(snap, &c->s, sizeof *snap);
    return ST_OK;
}

static Status core_set_state(Instance *c, const void *state)
{
    const Snapshot *snap;
    if (state == NULL) {
        return core_error(c, "SetFMUState: NULL state");
    }
    /* Allowed in Error too (FMI 2.0 and 3.0): a master rolls back after a failed step. */
    if (c->logging_on && c->category_on[CAT_CALLS]) {
        core_log(c, ST_OK, CAT_CALLS, "SetFMUState");
    }
    if (find_state(c, state) == NULL) {
        return core_error(c, "SetFMUState: the FMU state %p was not allocated by this instance", state);
    }
    snap = &((const StateNode *)state)->s;
    if (!snapshot_ok(c, snap, "SetFMUState")) {
        return ST_ERROR;
    }
    memcpy(&c->s, snap, sizeof c->s);
    invalidate(c); /* nothing computed before the restore (a failed step, a partial SetReal) survives it */
    return ST_OK;
}

static Status core_free_state(Instance *c, void **state)
{
    StateNode **link, *node;
    if (state == NULL || *state == NULL) {
        return ST_OK;
    }
    link = find_state(c, *state);
    if (link == NULL) {
        return core_error(c, "FreeFMUState: the FMU state %p was not allocated by this instance", *state);
    }
    node = *link;
    *link = node->next;
    free(node);
    *state = NULL;
    return ST_OK;
}

/* FreeInstance: release every FMU state the importer did not free. */
static void core_free_all_states(Instance *c)
{
    while (c->states != NULL) {
        StateNode *node = c->states;
        c->states = node->next;
        free(node);
    }
}

static size_t core_serialized_size(void)
{
    return sizeof(StateHeader) + sizeof(Snapshot);
}

static Status core_serialize(Instance *c, const void *state, unsigned char *bytes, size_t size)
{
    StateHeader header;
    const Snapshot *snap;
    if (state == NULL || bytes == NULL || size != core_serialized_size()) {
        return core_error(c, "SerializeFMUState: size = %zu, expected %zu", size, core_serialized_size());
    }
    if (find_state(c, state) == NULL) {
        return core_error(c, "SerializeFMUState: the FMU state %p was not allocated by this instance", state);
    }
    snap = &((const StateNode *)state)->s;
    memset(&header, 0, sizeof header);
    memcpy(header.magic, "FMUSTAT", 8);
    header.version = STATE_FORMAT_VERSION;
    header.checksum = crc32_ieee((const unsigned char *)snap, sizeof(Snapshot));
    snprintf(header.token, sizeof header.token, "%s", INSTANTIATION_TOKEN);
    header.size = sizeof(Snapshot);
    memcpy(bytes, &header, sizeof header);
    memcpy(bytes + sizeof header, snap, sizeof(Snapshot));
    return ST_OK;
}

static Status core_deserialize(Instance *c, const unsigned char *bytes, size_t size, void **state)
{
    StateHeader header;
    Snapshot snap;
    Snapshot *slot;
    char token[64];
    uint32_t crc;
    if (bytes == NULL || state == NULL || size != core_serialized_size()) {
        return core_error(c, "DeSerializeFMUState: size = %zu, expected %zu", size, core_serialized_size());
    }
    memcpy(&header, bytes, sizeof header);
    snprintf(token, sizeof token, "%s", INSTANTIATION_TOKEN);
    if (memcmp(header.magic, "FMUSTAT", 8) != 0) {
        return core_error(c, "DeSerializeFMUState: the bytes are not a serialized FMU state (no FMUSTAT header)");
    }
    if (header.version != STATE_FORMAT_VERSION) {
        return core_error(c, "DeSerializeFMUState: state format version %u, this FMU reads version %u",
                          (unsigned)header.version, (unsigned)STATE_FORMAT_VERSION);
    }
    if (strncmp(header.token, token, sizeof token) != 0 || header.size != sizeof(Snapshot)) {
        return core_error(c, "DeSerializeFMUState: the bytes are not a state of this FMU (token %s)",
                          INSTANTIATION_TOKEN);
    }
    /* into a temporary first: only a fully validated snapshot becomes an FMU state */
    memcpy(&snap, bytes + sizeof header, sizeof snap);
    crc = crc32_ieee((const unsigned char *)&snap, sizeof snap);
    if (crc != header.checksum) {
        return core_error(c, "DeSerializeFMUState: checksum mismatch (CRC-32 %08x, the header says %08x): the bytes "
                          "were changed after SerializeFMUState", (unsigned)crc, (unsigned)header.checksum);
    }
    if (!snapshot_ok(c, &snap, "DeSerializeFMUState")) {
        return ST_ERROR;
    }
    slot = state_slot(c, state, "DeSerializeFMUState");
    if (slot == NULL) {
        return ST_ERROR;
    }
    memcpy(slot, &snap, sizeof snap);
    return ST_OK;
}
