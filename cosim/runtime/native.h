/* The runtime's native code: the structs and entry points that native.c implements and Python declares (cffi).
 *
 * This header is also the cffi declaration (cosim/runtime/native.py reads it), so it holds declarations
 * only: no preprocessor lines, standard C types, one anonymous enum of constants.
 *
 * Every block kernel has one of two signatures, called by the compiled run loop (cosim_run) and, through
 * cffi, by the block's own Python methods:
 *     int evaluate(void *ctx, double t);          refresh the feedthrough outputs at t
 *     int step(void *ctx, double t, double h);    advance from t to t + h
 * returning 0 (OK) or 1 (Warning), or a code >= 2 that the block's Python side resolves (an FMU's Discard,
 * event or terminate request, a failed call, a full buffer...); the loop stops there and hands it over.
 */

enum {
    /* FMU kernel codes */
    COSIM_FMU_CALL_FAILED = 16,  /* a setter or getter returned a status above Warning (failed, failed_status) */
    COSIM_FMU_STEP_UNUSUAL = 17, /* doStep returned above Warning or raised an FMI 3 flag (step_status) */
    /* generated-C kernels (NARX, learner) */
    COSIM_KERNEL_FAILED = 32,    /* a generated CasADi function returned non-zero */
    COSIM_LEARN_FULL = 33,       /* the learner's estimate buffer is full: grow it, then call again */
    COSIM_LEARN_NONFINITE = 34,  /* a non-finite sample reached the learner */
    COSIM_LEARN_ESTIMATE = 0,    /* cosim_learner_learn: an estimate was made (yout) */
    COSIM_LEARN_FILLING = 1,     /* cosim_learner_learn: the delay line is still filling, no estimate */
    /* value types of FMU channels */
    COSIM_F64 = 0, COSIM_F32 = 1, COSIM_I8 = 2, COSIM_U8 = 3, COSIM_I16 = 4, COSIM_U16 = 5, COSIM_I32 = 6,
    COSIM_U32 = 7, COSIM_I64 = 8, COSIM_BOOL_INT = 9, COSIM_BOOL = 10,
    /* run-loop operations */
    COSIM_OP_COPY = 0, COSIM_OP_RECORD = 1, COSIM_OP_EVALUATE = 2, COSIM_OP_STEP = 3,
    COSIM_OP_LOAD_PENDING = 4, COSIM_OP_HOLD = 5, COSIM_OP_STORE_PENDING = 6
};

typedef int (*cosim_evaluate_fn)(void *ctx, double t);
typedef int (*cosim_step_fn)(void *ctx, double t, double h);
/* a Python block called back by the loop: phase 0 evaluate, 1 step; returns 0, 1 or 2 (look at Python) */
typedef int (*cosim_callback_fn)(int block, int phase, double t, double h);
/* the batch driver <f>_batch of a generated CasADi function (fmus.codegen) */
typedef int (*cosim_casadi_fn)(long n, const double **args, const long *strides, double **res);

/* ---- FMU ------------------------------------------------------------------------------------------- */

/* The values of one FMI type crossing the C interface in one direction. */
typedef struct {
    int ctype;                 /* COSIM_F64 ... COSIM_BOOL */
    void *call;                /* the FMU's setter or getter (fmi2SetReal, fmi3GetInt8, ...) */
    const unsigned int *vr;    /* value references */
    size_t n_vr;
    size_t n;                  /* values (an FMI 3 array variable holds several) */
    const long *pos;           /* positions in the block's u (setter) or y (getter); NULL: values is the buffer */
    void *values;              /* n values of ctype, or (pos NULL, COSIM_F64) the block's buffer itself */
} cosim_channel;

/* One co-simulation FMU instance: set inputs, doStep, get outputs in one call. */
typedef struct {
    int version;               /* 2 or 3 */
    void *instance;
    void *do_step;             /* fmi2DoStep / fmi3DoStep */
    int no_prior;              /* noSetFMUStatePriorToCurrentPoint */
    const double *u;           /* the block's inputs (setters with pos read them) */
    double *y;                 /* the block's outputs (getters with pos write them) */
    int n_in, n_out;
    cosim_channel *in, *out;
    int step_status;           /* the last doStep's status */
    _Bool event, terminate, early;  /* FMI 3 doStep: eventHandlingNeeded, terminateSimulation, earlyReturn */
    double last;               /* FMI 3 doStep: lastSuccessfulTime */
    int failed, failed_status; /* the channel (in: 0.., out: n_in..) of a failed call and its status */
} cosim_fmu;

int cosim_fmu_set(cosim_fmu *f);
int cosim_fmu_get(cosim_fmu *f);
int cosim_fmu_do_step(cosim_fmu *f, double t, double h);
int cosim_fmu_evaluate(void *ctx, double t);
int cosim_fmu_step(void *ctx, double t, double h);

/* ---- small kernels ---------------------------------------------------------------------------------- */

/* A table resampled onto the master's grid: y = grid[round((t + h - t0) / h0)], the last row held. */
typedef struct {
    const double *grid;
    long rows, cols;
    double t0, h0;
    double *y;
} cosim_table;

int cosim_table_step(void *ctx, double t, double h);

/* Error feedback: y = K (ref - meas) + ff, K of n_y x n_e row-major (a PD law). */
typedef struct {
    long n_e, n_y;
    const double *K, *ref, *meas, *ff;
    double *e, *y;
} cosim_feedback;

int cosim_feedback_evaluate(void *ctx, double t);

/* ---- NARX --------------------------------------------------------------------------------------------- */

/* A NARX network as its generated streaming predictor narx_step(u_new, y_new, state) -> (y_hat, state_next)
 * (symbolic.narx.network): at sample k, u_new = u(k), y_new = y(k-1) and state the older samples. */
typedef struct {
    cosim_casadi_fn narx_step;
    long n_u, n_y, n_s;
    double *state, *state_next;  /* the past samples, and the scratch the next ones go to */
    double *y_last;            /* y(k-1) */
    double *y_scratch;
    const double *u_in;        /* u(k), the block's input */
    const double *y_feedback;  /* y(k) at the step: the measured input, or y itself (free run) */
    double *y;                 /* y_hat, the block's output */
    int feedthrough;           /* y_hat(k) depends on u(k): evaluated at the communication point */
} cosim_narx;

int cosim_narx_predict(cosim_narx *n);
int cosim_narx_evaluate(void *ctx, double t);
int cosim_narx_step(void *ctx, double t, double h);

/* The on-line learner: one generated narx_online_stream call per sample, with its bookkeeping. */
typedef struct {
    cosim_casadi_fn stream;
    double *w[2], *line[2];    /* two buffers each, used in turn as input and output */
    double *sample, *off, *sc, *gamma, *limit, *yhat, *yout, *scaled, *ok;
    long n_u, n_y, n_w, k0, n_line;
    int a, b;                  /* w[a] holds the current weights, line[b] the current delay line */
    int diverged, diverged_here;
    long seen;                 /* samples seen, up to k0 (the line fills first) */
    long m, capacity;          /* estimates stored since the last commit, and room for them */
    double rate;               /* the learning rate once the line is full */
    double *E, *T;             /* capacity x n_y estimates and targets (scaled units) */
    const double *u_in;        /* the block's input [u, y] */
    double *y;                 /* the block's output y_hat */
} cosim_learner;

int cosim_learner_learn(cosim_learner *L, const double *sample);
int cosim_learner_step(void *ctx, double t, double h);

/* ---- the compiled run loop ----------------------------------------------------------------------------- */

typedef struct {
    int kind;                  /* COSIM_OP_* */
    int rate;                  /* the op runs at macro steps k with k % rate == 0 */
    int block;                 /* index of the block (timers, pending flags, callbacks) */
    long n;                    /* values copied */
    double *dst;
    const double *src;
    double *aux;               /* STORE_PENDING: the pending buffer (dst: y, src: the hold buffer) */
    long offset;               /* RECORD: the first column in the row */
    cosim_evaluate_fn evaluate;  /* EVALUATE, or NULL: the Python callback */
    cosim_step_fn step;          /* STEP, or NULL: the Python callback */
    void *ctx;
} cosim_op;

typedef struct {
    cosim_op *ops;
    long n_ops;
    double t0, h;
    double *data;              /* the recorded rows */
    long width;
    long k, op;                /* the next op to run: op of macro step k */
    long k_stop, op_stop;      /* stop before this position */
    long warnings;             /* steps that returned Warning */
    double *timers;            /* seconds per block, or NULL */
    char *pending;             /* per block: a slow block's outputs wait in its pending buffer */
    cosim_callback_fn callback;
} cosim_plan;

int cosim_run(cosim_plan *p);
