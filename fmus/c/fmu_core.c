/* Shared FMI core: the model-independent implementation behind fmi2_glue.c and fmi3_glue.c.
 *
 * Every function takes the instance; there is no global or static mutable state.
 * Numeric work is delegated to the CasADi-generated functions:
 *   mdl_f  (x, u, p) -> xdot            continuous model, or x[k+1] for a discrete-time model
 *   mdl_g  (x, u, p) -> y               outputs
 *   mdl_v  (x, u, p) -> margin          validity margins, the model is valid iff every margin >= 0
 *   mdl_jvp(x, u, p, sx, su, sp) -> (sxdot, sy)   forward-mode directional derivatives
 */
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmu_core.h"

#define BIT(m) (1u << (m))
#define ANY_MODE 0xFFFFu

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
                     "setDebugLogging: unknown log category \"%s\"; expected one of logStatusError, "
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

/* ------------------------------------------------------------------------ */
/* model evaluation through the CasADi functions                            */
/* ------------------------------------------------------------------------ */

#define X_OF(c) ((c)->s.r + VR_X)
#define U_OF(c) ((c)->s.r + VR_U)
#define P_OF(c) ((c)->s.r + VR_P)

static void invalidate(Instance *c)
{
    c->s.outputs_valid = 0;
    c->s.derivatives_valid = 0;
    c->s.validity_checked = 0;
}

/* Validity hook: every margin mdl_v(x, u, p) must be >= 0 (e.g. b^2 - c per leg). */
static Status check_valid(Instance *c, const double *x)
{
#if NV > 0
    int j, d;
    const int current = x == X_OF(c);
    if (current && c->s.validity_checked) {
        return ST_OK;
    }
    c->arg[0] = x;
    c->arg[1] = U_OF(c);
    c->arg[2] = P_OF(c);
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
/* xdot = f(x, u, p) (or x[k+1] for a discrete-time model); returns nonzero when non-finite. */
static int eval_f(Instance *c, const double *x, double *xdot)
{
    int j;
    c->arg[0] = x;
    c->arg[1] = U_OF(c);
    c->arg[2] = P_OF(c);
    c->res[0] = xdot;
    if (mdl_f(c->arg, c->res, c->iw, c->w, 0) != 0) {
        return -1;
    }
    for (j = 0; j < NX; j++) {
        if (!isfinite(xdot[j])) {
            return j + 1;
        }
    }
    return 0;
}
#endif

static Status update_derivatives(Instance *c)
{
#if NX > 0 && !IS_DISCRETE
    int bad;
    Status valid;
    if (c->s.derivatives_valid) {
        return ST_OK;
    }
    valid = check_valid(c, X_OF(c));
    if (valid != ST_OK) {
        return valid;
    }
    bad = eval_f(c, X_OF(c), c->s.r + VR_DX);
    if (bad != 0) {
        return core_error(c, "the derivative %s is not finite (%g) at time %.17g",
                          bad > 0 ? REAL_NAMES[VR_DX + bad - 1] : "(evaluation failed)",
                          bad > 0 ? c->s.r[VR_DX + bad - 1] : NAN, c->s.r[VR_TIME]);
    }
    c->s.derivatives_valid = 1;
#else
    (void)c;
#endif
    return ST_OK;
}

static Status update_outputs(Instance *c)
{
#if NY > 0
    int j;
    Status valid;
    if (c->s.outputs_valid) {
        return ST_OK;
    }
    valid = check_valid(c, X_OF(c));
    if (valid != ST_OK) {
        return valid;
    }
    c->arg[0] = X_OF(c);
    c->arg[1] = U_OF(c);
    c->arg[2] = P_OF(c);
    c->res[0] = c->s.r + VR_Y;
    if (mdl_g(c->arg, c->res, c->iw, c->w, 0) != 0) {
        return core_error(c, "evaluation of the outputs failed");
    }
    for (j = 0; j < NY; j++) {
        if (!isfinite(c->s.r[VR_Y + j])) {
            return core_error(c, "the output %s is not finite (%g) at time %.17g", REAL_NAMES[VR_Y + j],
                              c->s.r[VR_Y + j], c->s.r[VR_TIME]);
        }
    }
    c->s.outputs_valid = 1;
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
    c->s.mode = MODE_INIT;
    invalidate(c);
    return ST_OK;
}

static Status core_exit_initialization(Instance *c)
{
    if (!core_mode_ok(c, BIT(MODE_INIT), "ExitInitializationMode")) {
        return ST_ERROR;
    }
    if (check_valid(c, X_OF(c)) != ST_OK || update_outputs(c) != ST_OK || update_derivatives(c) != ST_OK) {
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
        if (update_outputs(c) != ST_OK || update_derivatives(c) != ST_OK) {
            /* e.g. the last trial state of a Model Exchange integrator was outside the valid domain */
            c->s.mode = MODE_TERMINATED;
            core_log(c, ST_WARNING, CAT_WARNING, "Terminate: the outputs and derivatives keep their last values "
                     "(they cannot be evaluated at the final state)");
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
                                        "fixed parameter", "tunable parameter", "output"};
    return names[kind];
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
        c->s.r[v] = value[j];
    }
    if (n > 0) {
        invalidate(c);
    }
    return ST_OK;
}

static Status core_get_real(Instance *c, const unsigned int vr[], size_t n, double value[])
{
    size_t j;
    int need_y = 0, need_dx = 0;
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
    }
    /* In Error and Terminated the last values are returned for diagnosis, without re-evaluation. */
    if (c->s.mode != MODE_ERROR && c->s.mode != MODE_TERMINATED && c->s.mode != MODE_INSTANTIATED) {
        Status status = ST_OK;
        if (need_y) {
            status = update_outputs(c);
        }
        if (status == ST_OK && need_dx) {
            status = update_derivatives(c);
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
        c->s.i[v] = value[j];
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
/* co-simulation: doStep with RK4 or Dormand-Prince 5(4)                    */
/* ------------------------------------------------------------------------ */

#if HAS_SOLVER
static Status rk4(Instance *c, double t0, double H)
{
    const int n_sub = c->s.i[VR_NSUB - VR_INT0];
    const double h = H / n_sub;
    double *x = X_OF(c);
    int k, j, bad = 0;
    for (k = 0; k < n_sub && bad == 0; k++) {
        bad = eval_f(c, x, c->k[0]);
        for (j = 0; j < NX && bad == 0; j++) c->xs[j] = x[j] + 0.5 * h * c->k[0][j];
        if (bad == 0) bad = eval_f(c, c->xs, c->k[1]);
        for (j = 0; j < NX && bad == 0; j++) c->xs[j] = x[j] + 0.5 * h * c->k[1][j];
        if (bad == 0) bad = eval_f(c, c->xs, c->k[2]);
        for (j = 0; j < NX && bad == 0; j++) c->xs[j] = x[j] + h * c->k[2][j];
        if (bad == 0) bad = eval_f(c, c->xs, c->k[3]);
        for (j = 0; j < NX && bad == 0; j++) {
            x[j] += h / 6.0 * (c->k[0][j] + 2.0 * c->k[1][j] + 2.0 * c->k[2][j] + c->k[3][j]);
        }
    }
    if (bad != 0) {
        return core_error(c, "RK4: the derivative %s became non-finite in sub-step %d of the step from t = %.17g "
                          "(h = %g); the state left the valid domain",
                          bad > 0 ? REAL_NAMES[VR_DX + bad - 1] : "(evaluation failed)", k, t0, h);
    }
    return ST_OK;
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

static Status dopri5(Instance *c, double t0, double H)
{
    const double rtol = c->s.r[VR_RTOL], atol = c->s.r[VR_ATOL];
    const int max_steps = c->s.i[VR_MAXSTEPS - VR_INT0];
    const double t_end = t0 + H;
    double *x = X_OF(c);
    double t = t0, h, err = 0.0;
    int steps = 0, have_k1 = 0, j, s, m, bad;
    const char *reason = NULL;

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
        bad = 0;
        if (!have_k1) {
            bad = eval_f(c, x, c->k[0]);
            if (bad != 0) {
                reason = "the derivative is not finite at the start of the step";
                break;
            }
            have_k1 = 1;
        }
        for (s = 1; s < 7 && bad == 0; s++) {
            for (j = 0; j < NX; j++) {
                double acc = 0.0;
                for (m = 0; m < s; m++) acc += DP_A[s][m] * c->k[m][j];
                c->xs[j] = x[j] + h * acc;
            }
            bad = eval_f(c, c->xs, c->k[s]);
            if (s == 6) {
                for (j = 0; j < NX; j++) c->xn[j] = c->xs[j]; /* the 7th stage point is the 5th-order solution */
            }
        }
        if (bad != 0) {
            err = INFINITY;
        } else {
            double sum = 0.0;
            for (j = 0; j < NX; j++) {
                double e = 0.0, sc;
                for (m = 0; m < 7; m++) e += DP_E[m] * c->k[m][j];
                e *= h;
                sc = atol + rtol * fmax(fabs(x[j]), fabs(c->xn[j]));
                sum += (e / sc) * (e / sc);
            }
            err = sqrt(sum / NX);
        }
        if (err <= 1.0) {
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

static Status core_do_step(Instance *c, double t0, double H)
{
    Status status = ST_OK;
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
    if (H == 0.0) {
        return ST_OK;
    }
#if IS_DISCRETE && NX > 0
    {
        /* x[k+1] = f(x[k], u[k], p) at every sample instant t_k = start + k*Ts in (t0, t0 + H]. */
        long long k_end = (long long)floor((t0 + H - c->s.start_time) / SAMPLE_PERIOD + 1e-9);
        int j, bad;
        while (c->s.sample_index < k_end) {
            bad = eval_f(c, X_OF(c), c->xn);
            if (bad != 0) {
                return core_error(c, "the next discrete state %s is not finite at sample %lld",
                                  bad > 0 ? REAL_NAMES[VR_X + bad - 1] : "(evaluation failed)",
                                  c->s.sample_index + 1);
            }
            for (j = 0; j < NX; j++) c->s.r[VR_X + j] = c->xn[j];
            c->s.sample_index++;
            c->s.outputs_valid = 0;
        }
    }
#elif HAS_SOLVER
    if (c->s.i[VR_SOLVER - VR_INT0] == SOLVER_RK4) {
        status = rk4(c, t0, H);
    } else {
        status = dopri5(c, t0, H);
    }
    if (status == ST_ERROR) {
        return status;
    }
#endif
    invalidate(c);
    if (status == ST_OK) {
        c->s.r[VR_TIME] = t0 + H;
        c->s.last_successful_time = t0 + H;
    }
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
    {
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
    c->arg[0] = X_OF(c);
    c->arg[1] = U_OF(c);
    c->arg[2] = P_OF(c);
    c->arg[3] = c->seed_x;
    c->arg[4] = c->seed_u;
    c->arg[5] = c->seed_p;
    c->res[0] = c->sens_dx;
    c->res[1] = c->sens_y;
    if (mdl_jvp(c->arg, c->res, c->iw, c->w, 0) != 0) {
        return core_error(c, "evaluation of the directional derivative failed");
    }
    for (m = 0; m < NX && !IS_DISCRETE; m++) {
        if (!isfinite(c->sens_dx[m])) {
            return core_error(c, "GetDirectionalDerivative: the sensitivity of %s is not finite (%g)",
                              REAL_NAMES[VR_DX + m], c->sens_dx[m]);
        }
    }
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

typedef struct {
    char magic[8];
    char token[64];
    unsigned long long size;
} StateHeader;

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

/* Every field of a snapshot is checked before it can reach the instance: a corrupt or foreign state must
 * be refused, never index a table or drive a solver. Returns 0 (and logs the field) when invalid. */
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
        (s->validity_checked != 0 && s->validity_checked != 1)) {
        core_error(c, "%s: outputs_valid = %d, derivatives_valid = %d, validity_checked = %d must be 0 or 1", call,
                   s->outputs_valid, s->derivatives_valid, s->validity_checked);
        return 0;
    }
    for (j = 0; j < N_REAL; j++) {
        if (!isfinite(s->r[j])) {
            core_error(c, "%s: variable %s = %g is not finite", call, REAL_NAMES[j], s->r[j]);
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
    if (state == NULL || bytes == NULL || size != core_serialized_size()) {
        return core_error(c, "SerializeFMUState: size = %zu, expected %zu", size, core_serialized_size());
    }
    if (find_state(c, state) == NULL) {
        return core_error(c, "SerializeFMUState: the FMU state %p was not allocated by this instance", state);
    }
    memset(&header, 0, sizeof header);
    memcpy(header.magic, "FMUSTAT", 8);
    snprintf(header.token, sizeof header.token, "%s", INSTANTIATION_TOKEN);
    header.size = sizeof(Snapshot);
    memcpy(bytes, &header, sizeof header);
    memcpy(bytes + sizeof header, &((const StateNode *)state)->s, sizeof(Snapshot));
    return ST_OK;
}

static Status core_deserialize(Instance *c, const unsigned char *bytes, size_t size, void **state)
{
    StateHeader header;
    Snapshot snap;
    Snapshot *slot;
    char token[64];
    if (bytes == NULL || state == NULL || size != core_serialized_size()) {
        return core_error(c, "DeSerializeFMUState: size = %zu, expected %zu", size, core_serialized_size());
    }
    memcpy(&header, bytes, sizeof header);
    snprintf(token, sizeof token, "%s", INSTANTIATION_TOKEN);
    if (memcmp(header.magic, "FMUSTAT", 8) != 0 || strncmp(header.token, token, sizeof token) != 0 ||
        header.size != sizeof(Snapshot)) {
        return core_error(c, "DeSerializeFMUState: the bytes are not a state of this FMU (token %s)",
                          INSTANTIATION_TOKEN);
    }
    /* into a temporary first: only a fully validated snapshot becomes an FMU state */
    memcpy(&snap, bytes + sizeof header, sizeof snap);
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
