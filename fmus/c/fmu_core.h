/* Shared FMI core: per-instance memory, variable access, solvers, state events, FMU state.
 *
 * Model independent. Everything model specific comes from the generated
 * "model_config.h" (sizes, value-reference layout, variable tables) and the
 * CasADi-generated functions mdl_f, mdl_g, mdl_v, mdl_z, mdl_r and mdl_jvp.
 *
 * The FMI 2.0 glue (fmi2_glue.c) and the FMI 3.0 glue (fmi3_glue.c) are thin
 * translations of the FMI calls onto the functions declared here. The build is
 * a unity build: fmi2_glue.c / fmi3_glue.c include fmu_core.c, so every symbol
 * except the FMI functions is static and no global state exists.
 */
#ifndef FMU_CORE_H
#define FMU_CORE_H

#include <stddef.h>
#include "model_config.h"

/* Status codes: numerically identical to fmi2Status and fmi3Status. */
typedef enum { ST_OK = 0, ST_WARNING = 1, ST_DISCARD = 2, ST_ERROR = 3, ST_FATAL = 4 } Status;

/* The instance state machine (union of the FMI 2.0 and 3.0 states we use). */
typedef enum {
    MODE_INSTANTIATED = 0,
    MODE_INIT = 1,
    MODE_STEP = 2,        /* CS: stepComplete / Step Mode */
    MODE_EVENT = 3,       /* ME: Event Mode */
    MODE_CONTINUOUS = 4,  /* ME: Continuous-Time Mode */
    MODE_TERMINATED = 5,
    MODE_ERROR = 6
} Mode;

/* Kinds of real variables, generated per value reference in model_config.h. */
enum {
    KIND_INDEPENDENT = 0,
    KIND_STATE = 1,
    KIND_DERIVATIVE = 2,
    KIND_INPUT = 3,
    KIND_FIXED = 4,
    KIND_TUNABLE = 5,
    KIND_OUTPUT = 6,
    KIND_INDICATOR = 7
};

/* Log categories (indices into Instance.category_on). */
enum { CAT_ERROR = 0, CAT_DISCARD = 1, CAT_WARNING = 2, CAT_CALLS = 3, N_CATEGORIES = 4 };

/* Solver selection (value of the Integer parameter "solver"). */
enum { SOLVER_RK4 = 1, SOLVER_DOPRI5 = 2 };

typedef void (*LogFunction)(void *instance, int status, const char *category, const char *message);

/* Everything that FMU state get/set/serialize must restore. Plain data only,
 * so that a snapshot is a memcpy and serialization is bytes + header. The 8-byte
 * fields come first, so that the layout has no inner padding. */
typedef struct {
    double r[N_REAL];          /* all Float64 variables, indexed by value reference */
    double m[NZ_ALLOC];        /* modes: m[j] = 1 while event indicator j was > 0 at the last event, else 0 */
    double start_time;
    double last_successful_time;
    double h_next;             /* DOPRI5 step size proposal carried between doSteps */
    long long sample_index;    /* discrete-time models: index k of the next sample to process */
    int i[N_INT_ALLOC];        /* Integer variables, indexed by vr - VR_INT0 */
    int mode;
    int outputs_valid;         /* r[VR_Y..] is up to date with x, u, p (always true for held discrete outputs) */
    int derivatives_valid;     /* r[VR_DX..] is up to date with x, u, p */
    int validity_checked;      /* the validity margins passed for the current x, u, p */
    int indicators_valid;      /* r[VR_Z..] is up to date with x, u, p */
} Snapshot;

/* An FMU state handed to the importer: a snapshot in the instance's list of allocated states. */
typedef struct StateNode {
    Snapshot s;
    struct StateNode *next;
} StateNode;

typedef struct {
    Snapshot s;
    StateNode *states;        /* every FMU state allocated by this instance (freed by FreeInstance) */
    int is_cosimulation;
    int logging_on;
    int category_on[N_CATEGORIES];
    char instance_name[128];
    LogFunction log_function; /* glue-specific: forwards to the importer's callback */
    void *glue;               /* glue-specific data (callbacks, environment) */
    /* CasADi work vectors, sized at build time from the generated functions */
    const double *arg[SZ_ARG];
    double *res[SZ_RES];
    long long int iw[SZ_IW];
    double w[SZ_W];
    /* integrator scratch */
    double k[7][NX_ALLOC];
    double xs[NX_ALLOC];
    double xn[NX_ALLOC];
    /* event location: the state and indicators at the start of the step (xa, za), at the earliest
     * crossing found so far (xe, ze) and at a trial point (xt, zt) */
    double za[NZ_ALLOC], ze[NZ_ALLOC], zt[NZ_ALLOC];
    double xe[NX_ALLOC], xt[NX_ALLOC];
    /* evaluations land here first: only finite values reach the instance's variables */
    double y_tmp[NY_ALLOC], dx_tmp[NX_ALLOC];
    double u_eff[NU_ALLOC];   /* discrete free run: the inputs with the fed-back outputs in place */
    double seed_x[NX_ALLOC], seed_u[NU_ALLOC], seed_p[NP_ALLOC];
    double sens_dx[NX_ALLOC], sens_y[NY_ALLOC];
    double margin[NV_ALLOC];
} Instance;

#endif
