/* A seeded FMI call-sequence fuzzer for the toolkit's FMUs, linked statically with one FMU's shipped C sources.
 *
 *   fmu_fuzz [--seed S] [--sequences N] [--first K] [--calls L] [--timeout T] [--verbose]
 *
 * Sequence k (k = K .. K+N-1) runs in a forked child, so that a crash or a sanitizer finding fails that
 * sequence and not the run. A hang is a child that uses more than T seconds of CPU (RLIMIT_CPU, SIGXCPU: a
 * loaded machine does not make a slow sequence a hang) or sleeps past 10 T seconds of wall time (SIGALRM).
 * The child instantiates FMI 2 or FMI 3,
 * Co-Simulation or Model Exchange (the model's value references, ranges and token come from its generated
 * model_config.h), makes up to L random calls with random, often invalid, arguments - values out of range,
 * NaN, inf, huge steps, wrong states, wrong sizes, NULL arrays, stale and foreign FMU states, corrupted
 * serialized states (some with a recomputed checksum, so that their contents are checked) - and frees the
 * instance. The pass criterion of every call: the status is OK, Warning, Discard or Error, and any status
 * other than OK comes with a log message (when the FMU's log category for it is on; the fuzzer mirrors
 * SetDebugLogging). Each sequence is reproducible from (S, k): rerun it alone with --first k --sequences 1
 * --verbose.
 *
 * Work budgets (n_substeps, max_steps, max_samples) are drawn below 10^3 when in range: a budget is the
 * documented bound of one doStep's work, and the largest admissible ones legitimately take minutes.
 *
 * Summary on stdout: "FUZZ model=.. seed=.. sequences=N ok=.. violations=.. crashes=.. hangs=.. sanitizer=..",
 * after one "FAIL seq=k reason" line per failed sequence. Exit status 0 iff every sequence passed.
 *
 * --self-test crash|hang|violation|overflow makes the first sequence fail that way on purpose, so that the
 * harness is shown to catch each kind of failure.
 */
#include <math.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include "fmi2Functions.h"
#include "fmi3Functions.h"
#include "model_config.h"

#ifndef NZ /* a model_config.h from before state events (to fuzz an older FMU) */
#define NZ 0
#endif

#define EXIT_VIOLATION 3
#define EXIT_ASAN 86
#define EXIT_UBSAN 87
#define MAX_STATES 8
#define SNAPSHOT_OFFSET 88 /* the serialized header of fmu_core.c: magic, version, checksum, token, size */

/* ------------------------------------------------------------------------------------------------ */
/* random numbers: splitmix64, one stream per sequence                                              */
/* ------------------------------------------------------------------------------------------------ */

static uint64_t rng;

static uint64_t next_u64(void)
{
    uint64_t z = (rng += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

static double uniform(void) { return (double)(next_u64() >> 11) * (1.0 / 9007199254740992.0); }
static int below(int n) { return n <= 0 ? 0 : (int)(uniform() * n); }
static int chance(double p) { return uniform() < p; }

/* ------------------------------------------------------------------------------------------------ */
/* the pass criterion                                                                               */
/* ------------------------------------------------------------------------------------------------ */

static int verbose;
static long calls, by_status[4], steps_ok;
static int log_count;      /* messages other than the logCalls trace */
static int cat_error = 1, cat_discard = 1, cat_warning = 1; /* the FMU's categories, mirrored */
static int have_logger = 1; /* an instance without a log callback cannot log */

static void violation(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, "VIOLATION: ");
    vfprintf(stderr, fmt, ap);
    fprintf(stderr, "\n");
    va_end(ap);
    exit(EXIT_VIOLATION);
}

static void count_log(int status, const char *category, const char *message)
{
    if (category == NULL || strcmp(category, "logCalls") != 0) {
        log_count++;
    }
    if (verbose) {
        fprintf(stderr, "    log %d [%s] %s\n", status, category ? category : "(null)", message ? message : "(null)");
    }
}

static void fmi2_logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                        fmi2String message, ...)
{
    (void)env;
    (void)name;
    count_log((int)status, category, message);
}

static void fmi3_logger(fmi3InstanceEnvironment env, fmi3Status status, fmi3String category, fmi3String message)
{
    (void)env;
    count_log((int)status, category, message);
}

static int log_mark;

#define CALL(name, expr)                                                                                       \
    do {                                                                                                       \
        int status_;                                                                                           \
        log_mark = log_count;                                                                                  \
        if (verbose) fprintf(stderr, "  %s\n", name);                                                          \
        status_ = (int)(expr);                                                                                 \
        check(name, status_);                                                                                  \
        last_status = status_;                                                                                 \
    } while (0)

static int last_status;

static void check(const char *name, int status)
{
    calls++;
    if (verbose) fprintf(stderr, "    -> %d\n", status);
    if (status < 0 || status > 3) {
        violation("%s returned status %d (above Error, or not a status)", name, status);
    }
    by_status[status]++;
    if (have_logger && ((status == 3 && cat_error) || (status == 2 && cat_discard) || (status == 1 && cat_warning))) {
        if (log_count == log_mark) {
            violation("%s returned status %d without a log message", name, status);
        }
    }
}

/* ------------------------------------------------------------------------------------------------ */
/* random arguments                                                                                 */
/* ------------------------------------------------------------------------------------------------ */

static double random_double_bits(void)
{
    uint64_t bits = next_u64();
    double v;
    memcpy(&v, &bits, sizeof v);
    return isfinite(v) ? v : 0.0;
}

static int hostile = 1; /* 0: values within their declared ranges (a normal master's initialization) */

static double random_real(int vr)
{
    double lo = vr >= 0 && vr < N_REAL ? REAL_MIN[vr] : -HUGE_VAL;
    double hi = vr >= 0 && vr < N_REAL ? REAL_MAX[vr] : HUGE_VAL;
    double start = vr >= 0 && vr < N_REAL ? REAL_START[vr] : 0.0;
    switch (hostile ? below(12) : 6 + below(6)) {
    case 0: return NAN;
    case 1: return chance(0.5) ? INFINITY : -INFINITY;
    case 2: return (chance(0.5) ? 1.0 : -1.0) * pow(10.0, below(617) - 308);
    case 3: return start;
    case 4:
        if (isfinite(hi)) return hi + 1.0 + fabs(hi) * uniform();
        if (isfinite(lo)) return lo - 1.0 - fabs(lo) * uniform();
        return 1e300;
    case 5: return random_double_bits();
    default:
        if (isfinite(lo) && isfinite(hi)) return lo + (hi - lo) * uniform();
        {
            double scale = fmax(1.0, fabs(start)) * pow(10.0, below(7) - 3);
            double v = start + (2.0 * uniform() - 1.0) * scale;
            return fmin(hi, fmax(lo, v));
        }
    }
}

static int is_budget(int j)
{
    return strcmp(INT_NAMES[j], "n_substeps") == 0 || strcmp(INT_NAMES[j], "max_steps") == 0 ||
           strcmp(INT_NAMES[j], "max_samples") == 0;
}

static int random_int(int vr)
{
    int j = vr - VR_INT0;
    int lo = j >= 0 && j < N_INT ? INT_LO[j] : -1000, hi = j >= 0 && j < N_INT ? INT_HI[j] : 1000;
    switch (hostile ? below(10) : 4 + below(6)) {
    case 0: return chance(0.5) ? INT32_MIN : INT32_MAX;
    case 1: return lo - 1 - below(5);
    case 2: return hi + 1 + below(5);
    case 3: return (int)next_u64();
    default:
        if (j >= 0 && j < N_INT && is_budget(j)) {
            double top = fmin((double)hi, 1e3);
            return (int)fmax(lo, floor(exp(log(fmax(lo, 1)) + uniform() * (log(top) - log(fmax(lo, 1))))));
        }
        return lo + below(hi - lo + 1);
    }
}

static unsigned int random_real_vr(void)
{
    switch (hostile ? below(10) : 2 + below(8)) {
    case 0: return (unsigned int)below(N_REAL + N_INT + 10);
    case 1: return chance(0.5) ? 0xFFFFFFFFu : (unsigned int)N_REAL;
    default: return (unsigned int)below(N_REAL);
    }
}

static unsigned int random_int_vr(void)
{
    if (N_INT > 0 && (!hostile || below(10) > 1)) return (unsigned int)(VR_INT0 + below(N_INT));
    return chance(0.5) ? (unsigned int)below(N_REAL + N_INT + 10) : 0xFFFFFFFFu;
}

/* A count that is mostly right (`right`), sometimes off by one or zero, rarely large. */
static size_t random_count(size_t right)
{
    switch (hostile ? below(10) : 4) {
    case 0: return 0;
    case 1: return right + 1;
    case 2: return right > 0 ? right - 1 : 3;
    case 3: return (size_t)below(40);
    default: return right;
    }
}

static double random_step(void)
{
    switch (hostile ? below(20) : 9) {
    case 0: return 0.0;
    case 1: return -uniform();
    case 2: return NAN;
    case 3: return INFINITY;
    case 4: return 1e300;
    case 5: return 1.7976931348623157e308;
    case 6: return pow(10.0, -below(300) - 12);
    case 7: return pow(10.0, below(13)); /* up to 1e12 s: a long loop unless the work is bounded */
    case 8: return random_double_bits();
    default: return pow(10.0, -1.0 - 2.0 * uniform());
    }
}

static double random_time(double now)
{
    switch (hostile ? below(12) : 3) {
    case 0: return NAN;
    case 1: return now + 1.0;
    case 2: return random_double_bits();
    default: return now;
    }
}

static uint32_t crc32_ieee(const unsigned char *p, size_t n)
{
    uint32_t crc = 0xFFFFFFFFu;
    size_t i;
    int b;
    for (i = 0; i < n; i++) {
        crc ^= p[i];
        for (b = 0; b < 8; b++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

/* Corrupt a serialized state: flip bits, or write random numbers over 8-byte fields of the snapshot, then
 * (mostly) recompute the checksum, so that the contents themselves must be validated. */
static void corrupt(unsigned char *bytes, size_t size)
{
    int k, n = 1 + below(4);
    for (k = 0; k < n; k++) {
        if (chance(0.5) && size >= SNAPSHOT_OFFSET + 8) {
            size_t at = SNAPSHOT_OFFSET + 8 * (size_t)below((int)((size - SNAPSHOT_OFFSET) / 8));
            if (chance(0.5)) {
                double v = random_real(-1);
                memcpy(bytes + at, &v, 8);
            } else {
                int64_t v = chance(0.5) ? (int64_t)next_u64() : (int64_t)below(20) - 5;
                memcpy(bytes + at, &v, 8);
            }
        } else {
            bytes[below((int)size)] ^= (unsigned char)(1u << below(8));
        }
    }
    if (chance(0.6) && size > SNAPSHOT_OFFSET) {
        uint32_t crc = crc32_ieee(bytes + SNAPSHOT_OFFSET, size - SNAPSHOT_OFFSET);
        memcpy(bytes + 12, &crc, 4);
    }
}

/* SetDebugLogging arguments, and the FMU's categories after the call (the core's semantics, mirrored). */
static const char *const CATEGORIES[] = {"logStatusError", "logStatusDiscard", "logStatusWarning", "logCalls",
                                         "noSuchCategory", NULL};

static void pick_categories(const char **cats, size_t *n)
{
    size_t j;
    *n = (size_t)below(4);
    for (j = 0; j < *n; j++) cats[j] = CATEGORIES[below(6)];
}

static void mirror_logging(int on, const char **cats, size_t n)
{
    size_t j;
    if (n == 0) {
        cat_error = cat_discard = cat_warning = on;
        return;
    }
    for (j = 0; j < n; j++) {
        if (cats[j] == NULL) return;
        if (strcmp(cats[j], "logStatusError") == 0) cat_error = on;
        else if (strcmp(cats[j], "logStatusDiscard") == 0) cat_discard = on;
        else if (strcmp(cats[j], "logStatusWarning") == 0) cat_warning = on;
        else if (strcmp(cats[j], "logCalls") != 0) return; /* unknown: the core stops there */
    }
}

/* ------------------------------------------------------------------------------------------------ */
/* one sequence                                                                                     */
/* ------------------------------------------------------------------------------------------------ */

typedef struct {
    int v3, me;
    void *inst;
    void *states[MAX_STATES];
    double times[MAX_STATES]; /* the time of each state, to continue from it after SetFMUState */
    int n_states;
    void *stale;   /* an FMU state this instance freed: passing it back must be refused */
    double now;
} Fuzz;

static void *some_state(Fuzz *f)
{
    static char foreign[64];
    if (f->n_states > 0 && below(10) > 1) return f->states[below(f->n_states)];
    switch (below(3)) {
    case 0: return NULL;
    case 1: return f->stale;
    default: return (void *)foreign;
    }
}

static void keep_state(Fuzz *f, void *s, double t)
{
    int j;
    if (s == NULL) return;
    for (j = 0; j < f->n_states; j++) {
        if (f->states[j] == s) {
            f->times[j] = t;
            return;
        }
    }
    if (f->n_states < MAX_STATES) {
        f->times[f->n_states] = t;
        f->states[f->n_states++] = s;
    }
}

static double state_time(const Fuzz *f, const void *s)
{
    int j;
    for (j = 0; j < f->n_states; j++) {
        if (f->states[j] == s) return f->times[j];
    }
    return 0.0;
}

static void drop_state(Fuzz *f, void *s)
{
    int j;
    for (j = 0; j < f->n_states; j++) {
        if (f->states[j] == s) {
            f->n_states--;
            f->states[j] = f->states[f->n_states];
            f->times[j] = f->times[f->n_states];
            return;
        }
    }
}

static fmi2CallbackFunctions fmi2_callbacks = {fmi2_logger, calloc, free, NULL, NULL};

static void *instantiate(Fuzz *f)
{
    int bad_token = below(25) == 0;
    const char *token = bad_token ? "{00000000-0000-0000-0000-000000000000}" : INSTANTIATION_TOKEN;
    int logging = chance(0.2), no_logger = f->v3 && !f->me && below(30) == 0;
    cat_error = cat_discard = cat_warning = 1;
    have_logger = !no_logger;
    if (!f->v3) {
        if (below(40) == 0) return fmi2Instantiate("fuzz", f->me ? fmi2ModelExchange : fmi2CoSimulation, token, NULL,
                                                   NULL, fmi2False, logging);
        return fmi2Instantiate("fuzz", f->me ? fmi2ModelExchange : fmi2CoSimulation, token, "file:///tmp",
                               &fmi2_callbacks, fmi2False, logging);
    }
    if (f->me) {
        return fmi3InstantiateModelExchange("fuzz", token, NULL, fmi3False, logging, NULL, fmi3_logger);
    }
    return fmi3InstantiateCoSimulation("fuzz", token, NULL, fmi3False, logging, below(20) == 0, chance(0.5), NULL,
                                       0, NULL, no_logger ? NULL : fmi3_logger, NULL);
}

/* Get/Set of Float64 or Int32 values: every array has exactly the length its count says (FMI 3 has two counts,
 * which may disagree: the FMU must refuse that before it reads past the shorter array). */
static void fuzz_values(Fuzz *f, int set, int integer)
{
    size_t n = (size_t)below(6), j;
    size_t n_values = f->v3 ? random_count(n) : n;
    unsigned int *vr = n ? malloc(n * sizeof *vr) : NULL;
    double *rv = NULL;
    int *iv = NULL;
    for (j = 0; j < n; j++) vr[j] = integer ? random_int_vr() : random_real_vr();
    if (integer) {
        iv = n_values ? malloc(n_values * sizeof *iv) : NULL;
        for (j = 0; j < n_values; j++) iv[j] = random_int(j < n ? (int)vr[j] : -1);
    } else {
        rv = n_values ? malloc(n_values * sizeof *rv) : NULL;
        for (j = 0; j < n_values; j++) rv[j] = random_real(j < n ? (int)vr[j] : -1);
    }
    if (n > 0 && below(30) == 0) { /* NULL arrays with a non-zero count */
        free(vr);
        vr = NULL;
    }
    if (!f->v3) {
        if (set && integer) CALL("fmi2SetInteger", fmi2SetInteger(f->inst, vr, n, iv));
        if (set && !integer) CALL("fmi2SetReal", fmi2SetReal(f->inst, vr, n, rv));
        if (!set && integer) CALL("fmi2GetInteger", fmi2GetInteger(f->inst, vr, n, iv));
        if (!set && !integer) CALL("fmi2GetReal", fmi2GetReal(f->inst, vr, n, rv));
    } else {
        if (set && integer) CALL("fmi3SetInt32", fmi3SetInt32(f->inst, vr, n, iv, n_values));
        if (set && !integer) CALL("fmi3SetFloat64", fmi3SetFloat64(f->inst, vr, n, rv, n_values));
        if (!set && integer) CALL("fmi3GetInt32", fmi3GetInt32(f->inst, vr, n, iv, n_values));
        if (!set && !integer) CALL("fmi3GetFloat64", fmi3GetFloat64(f->inst, vr, n, rv, n_values));
    }
    free(vr);
    free(rv);
    free(iv);
}

static void fuzz_state(Fuzz *f)
{
    void *s = NULL;
    size_t size = 0;
    unsigned char *bytes;
    int op = below(6);
    if (op == 0) {
        if (chance(0.7) && f->n_states > 0) s = f->states[below(f->n_states)];
        if (!f->v3) CALL("fmi2GetFMUstate", fmi2GetFMUstate(f->inst, &s));
        else CALL("fmi3GetFMUState", fmi3GetFMUState(f->inst, &s));
        if (last_status <= 1) keep_state(f, s, f->now);
    } else if (op == 1) {
        s = some_state(f);
        if (!f->v3) CALL("fmi2SetFMUstate", fmi2SetFMUstate(f->inst, s));
        else CALL("fmi3SetFMUState", fmi3SetFMUState(f->inst, s));
        if (last_status == 0) f->now = state_time(f, s);
    } else if (op == 2) {
        void *was = s = some_state(f);
        if (!f->v3) CALL("fmi2FreeFMUstate", fmi2FreeFMUstate(f->inst, &s));
        else CALL("fmi3FreeFMUState", fmi3FreeFMUState(f->inst, &s));
        if (last_status == 0 && was != NULL) {
            if (s != NULL) violation("FreeFMUState left the freed state pointer set");
            drop_state(f, was);
            f->stale = was;
        }
    } else {
        s = some_state(f);
        if (!f->v3) CALL("fmi2SerializedFMUstateSize", fmi2SerializedFMUstateSize(f->inst, s, &size));
        else CALL("fmi3SerializedFMUStateSize", fmi3SerializedFMUStateSize(f->inst, s, &size));
        if (last_status != 0 || size == 0 || size > (1u << 24)) return;
        if (below(8) == 0) size += (size_t)below(3) - 1;
        bytes = malloc(size);
        memset(bytes, 0, size);
        if (!f->v3) CALL("fmi2SerializeFMUstate", fmi2SerializeFMUstate(f->inst, s, (fmi2Byte *)bytes, size));
        else CALL("fmi3SerializeFMUState", fmi3SerializeFMUState(f->inst, s, bytes, size));
        {
            double t = state_time(f, s);
            if (chance(0.7)) corrupt(bytes, size);
            s = chance(0.3) ? some_state(f) : NULL;
            if (s != NULL && below(4) != 0) s = NULL;
            if (!f->v3) CALL("fmi2DeSerializeFMUstate",
                             fmi2DeSerializeFMUstate(f->inst, (const fmi2Byte *)bytes, size, &s));
            else CALL("fmi3DeserializeFMUState", fmi3DeserializeFMUState(f->inst, bytes, size, &s));
            if (last_status == 0) keep_state(f, s, t);
        }
        free(bytes);
    }
}

static void fuzz_directional(Fuzz *f)
{
    size_t nu = (size_t)below(5), nk = (size_t)below(5), j;
    unsigned int *unk = nu ? malloc(nu * sizeof *unk) : NULL, *kn = nk ? malloc(nk * sizeof *kn) : NULL;
    double *seed = nk ? malloc(nk * sizeof *seed) : NULL, *sens = nu ? malloc(nu * sizeof *sens) : NULL;
    for (j = 0; j < nu; j++) unk[j] = random_real_vr();
    for (j = 0; j < nk; j++) {
        kn[j] = random_real_vr();
        seed[j] = random_real(-1);
    }
    if (!f->v3) {
        CALL("fmi2GetDirectionalDerivative", fmi2GetDirectionalDerivative(f->inst, unk, nu, kn, nk, seed, sens));
    } else {
        CALL("fmi3GetDirectionalDerivative",
             fmi3GetDirectionalDerivative(f->inst, unk, nu, kn, nk, seed, nk, sens, nu));
    }
    free(unk);
    free(kn);
    free(seed);
    free(sens);
}

static void fuzz_me(Fuzz *f)
{
    size_t n = random_count(f->me ? (size_t)(IS_DISCRETE ? 0 : NX) : 0), nz = random_count((size_t)NZ), j;
    double *x = n ? malloc(n * sizeof *x) : NULL, *z = nz ? malloc(nz * sizeof *z) : NULL;
    for (j = 0; j < n; j++) x[j] = random_real(VR_X + (int)(j % (NX > 0 ? NX : 1)));
    switch (below(10)) {
    case 0:
        if (!f->v3) CALL("fmi2EnterEventMode", fmi2EnterEventMode(f->inst));
        else CALL("fmi3EnterEventMode", fmi3EnterEventMode(f->inst));
        break;
    case 1:
        if (!f->v3) {
            fmi2EventInfo info;
            CALL("fmi2NewDiscreteStates", fmi2NewDiscreteStates(f->inst, below(20) ? &info : NULL));
        } else {
            fmi3Boolean a, b, c, d, e;
            fmi3Float64 t;
            CALL("fmi3UpdateDiscreteStates", fmi3UpdateDiscreteStates(f->inst, &a, &b, chance(0.9) ? &c : NULL, &d,
                                                                      &e, &t));
        }
        break;
    case 2:
        if (!f->v3) CALL("fmi2EnterContinuousTimeMode", fmi2EnterContinuousTimeMode(f->inst));
        else CALL("fmi3EnterContinuousTimeMode", fmi3EnterContinuousTimeMode(f->inst));
        break;
    case 3:
        f->now = chance(0.8) ? f->now + random_step() : random_time(f->now);
        if (!f->v3) CALL("fmi2SetTime", fmi2SetTime(f->inst, f->now));
        else CALL("fmi3SetTime", fmi3SetTime(f->inst, f->now));
        if (last_status != 0) f->now = 0.0;
        break;
    case 4:
        if (!f->v3) CALL("fmi2SetContinuousStates", fmi2SetContinuousStates(f->inst, below(30) ? x : NULL, n));
        else CALL("fmi3SetContinuousStates", fmi3SetContinuousStates(f->inst, below(30) ? x : NULL, n));
        break;
    case 5:
        if (!f->v3) CALL("fmi2GetContinuousStates", fmi2GetContinuousStates(f->inst, x, n));
        else CALL("fmi3GetContinuousStates", fmi3GetContinuousStates(f->inst, x, n));
        break;
    case 6:
        if (!f->v3) CALL("fmi2GetDerivatives", fmi2GetDerivatives(f->inst, x, n));
        else CALL("fmi3GetContinuousStateDerivatives", fmi3GetContinuousStateDerivatives(f->inst, x, n));
        break;
    case 7:
        if (!f->v3) CALL("fmi2GetEventIndicators", fmi2GetEventIndicators(f->inst, z, nz));
        else CALL("fmi3GetEventIndicators", fmi3GetEventIndicators(f->inst, z, nz));
        break;
    case 8:
        if (!f->v3) {
            fmi2Boolean enter, term;
            CALL("fmi2CompletedIntegratorStep",
                 fmi2CompletedIntegratorStep(f->inst, fmi2True, &enter, below(20) ? &term : NULL));
        } else {
            fmi3Boolean enter, term;
            CALL("fmi3CompletedIntegratorStep",
                 fmi3CompletedIntegratorStep(f->inst, fmi3True, &enter, below(20) ? &term : NULL));
        }
        break;
    default:
        if (!f->v3) CALL("fmi2GetNominalsOfContinuousStates", fmi2GetNominalsOfContinuousStates(f->inst, x, n));
        else {
            size_t count;
            CALL("fmi3GetNominalsOfContinuousStates", fmi3GetNominalsOfContinuousStates(f->inst, x, n));
            CALL("fmi3GetNumberOfEventIndicators", fmi3GetNumberOfEventIndicators(f->inst, &count));
            if (last_status == 0 && count != (size_t)NZ) violation("fmi3GetNumberOfEventIndicators: %zu", count);
        }
        break;
    }
    free(x);
    free(z);
}

static void fuzz_step(Fuzz *f)
{
    double t, h = random_step();
    if (chance(0.5)) { /* a master that reads the FMU's time (value reference 0) before it steps */
        unsigned int vr = 0;
        double value = 0.0;
        if (!f->v3) CALL("fmi2GetReal(time)", fmi2GetReal(f->inst, &vr, 1, &value));
        else CALL("fmi3GetFloat64(time)", fmi3GetFloat64(f->inst, &vr, 1, &value, 1));
        if (last_status == 0) f->now = value;
    }
    t = chance(0.9) ? f->now : random_time(f->now);
    if (chance(0.2) && f->n_states < MAX_STATES) {
        void *s = NULL;
        if (!f->v3) CALL("fmi2GetFMUstate", fmi2GetFMUstate(f->inst, &s));
        else CALL("fmi3GetFMUState", fmi3GetFMUState(f->inst, &s));
        if (last_status == 0) keep_state(f, s, f->now);
    }
    if (!f->v3) {
        CALL("fmi2DoStep", fmi2DoStep(f->inst, t, h, chance(0.5)));
        steps_ok += last_status == 0 && h > 0.0;
        if (last_status == 0) f->now = t + h;
        if (last_status == 2) {
            fmi2Real last = 0.0;
            CALL("fmi2GetRealStatus", fmi2GetRealStatus(f->inst, fmi2LastSuccessfulTime, &last));
            f->now = last;
        }
    } else {
        fmi3Boolean event = fmi3False, term = fmi3False, early = fmi3False;
        fmi3Float64 last = 0.0;
        int with = below(10) > 0;
        CALL("fmi3DoStep", fmi3DoStep(f->inst, t, h, chance(0.5), with ? &event : NULL, with ? &term : NULL,
                                      with ? &early : NULL, &last));
        steps_ok += last_status == 0 && h > 0.0;
        if (last_status == 0 || last_status == 2) f->now = last;
    }
}

static void fuzz_misc(Fuzz *f)
{
    const char *cats[4];
    size_t n;
    int on = chance(0.5);
    int null_cats = below(20) == 0;
    switch (below(12)) {
    case 0:
        pick_categories(cats, &n);
        /* first: an unknown category is reported with the categories the same call set before it */
        if (!null_cats || n == 0) mirror_logging(on, cats, n); /* NULL with n > 0: an Error, nothing changed */
        if (!f->v3) CALL("fmi2SetDebugLogging", fmi2SetDebugLogging(f->inst, on, n, null_cats ? NULL : cats));
        else CALL("fmi3SetDebugLogging", fmi3SetDebugLogging(f->inst, on, n, null_cats ? NULL : cats));
        break;
    case 1:
        if (!f->v3) {
            fmi2Status s;
            fmi2Real r;
            fmi2Integer i;
            fmi2Boolean b;
            fmi2String str;
            int kind = below(7);
            switch (below(5)) {
            case 0: CALL("fmi2GetStatus", fmi2GetStatus(f->inst, (fmi2StatusKind)kind, below(20) ? &s : NULL)); break;
            case 1: CALL("fmi2GetRealStatus", fmi2GetRealStatus(f->inst, (fmi2StatusKind)kind, &r)); break;
            case 2: CALL("fmi2GetIntegerStatus", fmi2GetIntegerStatus(f->inst, (fmi2StatusKind)kind, &i)); break;
            case 3: CALL("fmi2GetBooleanStatus", fmi2GetBooleanStatus(f->inst, (fmi2StatusKind)kind, &b)); break;
            default: CALL("fmi2GetStringStatus", fmi2GetStringStatus(f->inst, (fmi2StatusKind)kind, &str)); break;
            }
        } else {
            size_t count;
            CALL("fmi3GetNumberOfContinuousStates", fmi3GetNumberOfContinuousStates(f->inst, below(20) ? &count : NULL));
        }
        break;
    case 2:
        if (!f->v3) CALL("fmi2CancelStep", fmi2CancelStep(f->inst));
        else CALL("fmi3EnterStepMode", fmi3EnterStepMode(f->inst));
        break;
    case 3: {
        unsigned int vr = random_real_vr();
        n = (size_t)below(2);
        if (!f->v3) {
            fmi2Boolean b[1];
            fmi2String s[1] = {"x"};
            switch (below(4)) {
            case 0: CALL("fmi2GetBoolean", fmi2GetBoolean(f->inst, &vr, n, b)); break;
            case 1: CALL("fmi2SetBoolean", fmi2SetBoolean(f->inst, &vr, n, b)); break;
            case 2: CALL("fmi2GetString", fmi2GetString(f->inst, &vr, n, s)); break;
            default: CALL("fmi2SetString", fmi2SetString(f->inst, &vr, n, s)); break;
            }
        } else {
            fmi3Boolean b[1] = {fmi3False};
            fmi3Clock clk[1] = {fmi3False};
            fmi3Float64 d[1] = {0.0};
            fmi3UInt64 c[1] = {0}, r[1] = {0};
            fmi3IntervalQualifier q[1];
            switch (below(6)) {
            case 0: CALL("fmi3GetBoolean", fmi3GetBoolean(f->inst, &vr, n, b, n)); break;
            case 1: CALL("fmi3SetClock", fmi3SetClock(f->inst, &vr, n, clk)); break;
            case 2: CALL("fmi3GetIntervalDecimal", fmi3GetIntervalDecimal(f->inst, &vr, n, d, q)); break;
            case 3: CALL("fmi3GetShiftFraction", fmi3GetShiftFraction(f->inst, &vr, n, c, r)); break;
            case 4: CALL("fmi3GetAdjointDerivative", fmi3GetAdjointDerivative(f->inst, &vr, n, &vr, n, d, n, d, n));
                break;
            default: CALL("fmi3EvaluateDiscreteStates", fmi3EvaluateDiscreteStates(f->inst)); break;
            }
        }
        break;
    }
    case 4:
        if (!f->v3) {
            fmi2Integer order[1] = {1};
            fmi2Real value[1] = {0.0};
            unsigned int vr = random_real_vr();
            CALL("fmi2SetRealInputDerivatives", fmi2SetRealInputDerivatives(f->inst, &vr, (size_t)below(2), order,
                                                                            value));
        } else {
            CALL("fmi3EnterConfigurationMode", fmi3EnterConfigurationMode(f->inst));
        }
        break;
    default:
        fuzz_directional(f);
        break;
    }
}

static void life_cycle(Fuzz *f)
{
    switch (below(8)) {
    case 0:
        if (!f->v3) CALL("fmi2SetupExperiment", fmi2SetupExperiment(f->inst, chance(0.5), uniform(), random_time(0.0),
                                                                    chance(0.5), uniform() * 10));
        else CALL("fmi3EnterInitializationMode", fmi3EnterInitializationMode(f->inst, chance(0.5), uniform(),
                                                                              chance(0.9) ? 0.0 : random_time(0.0),
                                                                              chance(0.5), 10.0));
        if (last_status == 0 && f->v3) f->now = 0.0;
        break;
    case 1:
    case 2:
        if (!f->v3) CALL("fmi2EnterInitializationMode", fmi2EnterInitializationMode(f->inst));
        else CALL("fmi3ExitInitializationMode", fmi3ExitInitializationMode(f->inst));
        break;
    case 3:
    case 4:
        if (!f->v3) CALL("fmi2ExitInitializationMode", fmi2ExitInitializationMode(f->inst));
        else CALL("fmi3EnterInitializationMode", fmi3EnterInitializationMode(f->inst, fmi3False, 0.0, 0.0, fmi3False,
                                                                              0.0));
        if (last_status == 0 && f->v3) f->now = 0.0;
        break;
    case 5:
        if (!f->v3) CALL("fmi2Terminate", fmi2Terminate(f->inst));
        else CALL("fmi3Terminate", fmi3Terminate(f->inst));
        break;
    default:
        if (!f->v3) CALL("fmi2Reset", fmi2Reset(f->inst));
        else CALL("fmi3Reset", fmi3Reset(f->inst));
        f->now = 0.0;
        break;
    }
}

/* A normal start, so that most sequences reach the interesting modes. */
static void initialize(Fuzz *f)
{
    f->now = 0.0;
    if (!f->v3) {
        CALL("fmi2SetupExperiment", fmi2SetupExperiment(f->inst, fmi2False, 0.0, 0.0, fmi2False, 0.0));
        CALL("fmi2EnterInitializationMode", fmi2EnterInitializationMode(f->inst));
    } else {
        CALL("fmi3EnterInitializationMode", fmi3EnterInitializationMode(f->inst, fmi3False, 0.0, 0.0, fmi3False, 0.0));
    }
    if (chance(0.5)) {
        hostile = 0;
        fuzz_values(f, 1, 0);
        fuzz_values(f, 1, 1);
        hostile = 1;
    }
    if (!f->v3) CALL("fmi2ExitInitializationMode", fmi2ExitInitializationMode(f->inst));
    else CALL("fmi3ExitInitializationMode", fmi3ExitInitializationMode(f->inst));
    if (f->me && chance(0.8)) {
        if (!f->v3) CALL("fmi2EnterContinuousTimeMode", fmi2EnterContinuousTimeMode(f->inst));
        else CALL("fmi3EnterContinuousTimeMode", fmi3EnterContinuousTimeMode(f->inst));
    }
}

static void recover(Fuzz *f)
{
    if (f->n_states > 0 && chance(0.6)) {
        void *s = f->states[below(f->n_states)];
        if (!f->v3) CALL("fmi2SetFMUstate", fmi2SetFMUstate(f->inst, s));
        else CALL("fmi3SetFMUState", fmi3SetFMUState(f->inst, s));
        if (last_status == 0) {
            f->now = state_time(f, s);
            return;
        }
    }
    if (!f->v3) CALL("fmi2Reset", fmi2Reset(f->inst));
    else CALL("fmi3Reset", fmi3Reset(f->inst));
    if (chance(0.9)) initialize(f);
}

static void free_instance(Fuzz *f)
{
    if (!f->v3) fmi2FreeInstance(f->inst);
    else fmi3FreeInstance(f->inst);
    f->inst = NULL;
    f->n_states = 0;
    f->stale = NULL;
}

static void self_test(const char *fault)
{
    volatile char *p;
    if (strcmp(fault, "crash") == 0) raise(SIGSEGV);
    if (strcmp(fault, "hang") == 0) {
        volatile unsigned long spin = 0;
        for (;;) spin++; /* busy: the CPU limit ends it */
    }
    if (strcmp(fault, "violation") == 0) violation("self-test");
    if (strcmp(fault, "overflow") == 0) {
        p = malloc(4);
        p[4] = 1; /* a heap overflow for AddressSanitizer */
        free((void *)p);
        raise(SIGSEGV); /* without the sanitizer: a crash all the same */
    }
}

static void sequence(uint64_t seed, long k, int max_calls)
{
    Fuzz f;
    int j, n_calls;
    memset(&f, 0, sizeof f);
    rng = seed * 0x100000001B3ull + (uint64_t)k;
    f.v3 = chance(0.5);
    f.me = HAS_MODEL_EXCHANGE && chance(0.5);
    if (!HAS_MODEL_EXCHANGE && below(30) == 0) f.me = 1; /* must be refused at instantiation */
    if (verbose) fprintf(stderr, "sequence %ld: FMI %d %s\n", k, f.v3 ? 3 : 2, f.me ? "ME" : "CS");
    f.inst = instantiate(&f);
    if (f.inst == NULL) return;
    if (chance(0.85)) initialize(&f);
    n_calls = 1 + below(max_calls);
    for (j = 0; j < n_calls; j++) {
        int what = below(100);
        if (last_status == 3 && chance(0.7)) {
            recover(&f); /* as a master would: roll back to a saved state, or reset and start again */
            continue;
        }
        hostile = chance(0.4); /* most calls are a normal master's, some a hostile one's */
        if (what < 25) fuzz_step(&f);
        else if (what < 40) fuzz_values(&f, 1, 0);
        else if (what < 52) fuzz_values(&f, 0, 0);
        else if (what < 57) fuzz_values(&f, chance(0.5), 1);
        else if (what < 67) fuzz_state(&f);
        else if (what < 82) fuzz_me(&f);
        else if (what < 92) fuzz_misc(&f);
        else if (what < 98) life_cycle(&f);
        else {
            free_instance(&f);
            f.inst = instantiate(&f);
            if (f.inst == NULL) return;
            if (chance(0.7)) initialize(&f);
        }
    }
    free_instance(&f);
}

/* ------------------------------------------------------------------------------------------------ */
/* the driver: one forked child per sequence                                                        */
/* ------------------------------------------------------------------------------------------------ */

int main(int argc, char **argv)
{
    uint64_t seed = 1;
    long first = 0, n = 100, k, ok = 0, violations = 0, crashes = 0, hangs = 0, sanitizer = 0;
    int max_calls = 60, timeout = 10, j;
    const char *fault = NULL;
    for (j = 1; j < argc; j++) {
        if (strcmp(argv[j], "--seed") == 0 && j + 1 < argc) seed = strtoull(argv[++j], NULL, 10);
        else if (strcmp(argv[j], "--sequences") == 0 && j + 1 < argc) n = strtol(argv[++j], NULL, 10);
        else if (strcmp(argv[j], "--first") == 0 && j + 1 < argc) first = strtol(argv[++j], NULL, 10);
        else if (strcmp(argv[j], "--calls") == 0 && j + 1 < argc) max_calls = atoi(argv[++j]);
        else if (strcmp(argv[j], "--timeout") == 0 && j + 1 < argc) timeout = atoi(argv[++j]);
        else if (strcmp(argv[j], "--verbose") == 0) verbose = 1;
        else if (strcmp(argv[j], "--self-test") == 0 && j + 1 < argc) fault = argv[++j];
        else {
            fprintf(stderr, "usage: %s [--seed S] [--sequences N] [--first K] [--calls L] [--timeout T] [--verbose] "
                    "[--self-test crash|hang|violation|overflow]\n", argv[0]);
            return 2;
        }
    }
    setvbuf(stdout, NULL, _IOLBF, 0);
    for (k = first; k < first + n; k++) {
        int status;
        pid_t pid;
        fflush(stdout);
        fflush(stderr);
        pid = fork();
        if (pid < 0) {
            perror("fork");
            return 2;
        }
        if (pid == 0) {
            struct rlimit cpu;
            cpu.rlim_cur = (rlim_t)timeout;
            cpu.rlim_max = (rlim_t)timeout + 1;
            setrlimit(RLIMIT_CPU, &cpu);
            alarm((unsigned)(10 * timeout));
            if (fault != NULL && k == first) self_test(fault);
            sequence(seed, k, max_calls);
            printf("STATS calls=%ld ok=%ld warning=%ld discard=%ld error=%ld steps=%ld\n", calls, by_status[0],
                   by_status[1], by_status[2], by_status[3], steps_ok);
            exit(0);
        }
        if (waitpid(pid, &status, 0) < 0) {
            perror("waitpid");
            return 2;
        }
        if (WIFEXITED(status) && WEXITSTATUS(status) == 0) {
            ok++;
        } else if (WIFSIGNALED(status) && (WTERMSIG(status) == SIGXCPU || WTERMSIG(status) == SIGALRM)) {
            hangs++;
            printf("FAIL seq=%ld hang (past %d s of %s)\n", k, WTERMSIG(status) == SIGXCPU ? timeout : 10 * timeout,
                   WTERMSIG(status) == SIGXCPU ? "CPU time" : "wall time");
        } else if (WIFEXITED(status) && WEXITSTATUS(status) == EXIT_VIOLATION) {
            violations++;
            printf("FAIL seq=%ld violation\n", k);
        } else if (WIFEXITED(status) && (WEXITSTATUS(status) == EXIT_ASAN || WEXITSTATUS(status) == EXIT_UBSAN)) {
            sanitizer++;
            printf("FAIL seq=%ld sanitizer (exit %d)\n", k, WEXITSTATUS(status));
        } else {
            crashes++;
            if (WIFSIGNALED(status)) printf("FAIL seq=%ld crash (signal %d)\n", k, WTERMSIG(status));
            else printf("FAIL seq=%ld crash (exit %d)\n", k, WEXITSTATUS(status));
        }
    }
    printf("FUZZ model=%s seed=%llu sequences=%ld ok=%ld violations=%ld crashes=%ld hangs=%ld sanitizer=%ld\n",
           MODEL_NAME, (unsigned long long)seed, n, ok, violations, crashes, hangs, sanitizer);
    return ok == n ? 0 : 1;
}
