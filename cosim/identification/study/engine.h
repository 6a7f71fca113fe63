/* The study's time loops in C: the on-line pass and the free run of a stack of networks (engine.py declares these).
 *
 * Declarations only (this header is also the cffi declaration). Arrays are C-contiguous float64 (long for
 * indices), laid out as the stacked weights of cosim.identification.fann: W1 (B, n_h, n_x), b1 (B, n_h),
 * W2 (B, n_y, n_h), b2 (B, n_y); sequences X (G, N, n_x) and T (G, N, n_y), network b on sequence group[b].
 */

typedef struct {
    long B, N, n_x, n_h, n_y;
    const double *X, *T;
    const long *group;         /* B sequence indices, or NULL: every network on sequence 0 */
    double *W1, *b1, *W2, *b2; /* in: initial weights; out: final weights (zero once diverged) */
    double *gamma;             /* B learning rates (0 once diverged) */
    const double *hidden_mask; /* B x n_h of 0 / 1, or NULL */
    const double *input_mask;  /* B x n_x of 0 / 1, or NULL */
    const long *start;         /* B first rows that learn, or NULL */
    double limit;              /* weight magnitude counted as divergence */
    long check_every;
    int tanh;                  /* 1: tanh hidden layer; 0: exp(-n^2) */
    double *sq;                /* out: B x n_y sums of squared errors (NaN once diverged) */
    char *diverged;            /* out: B flags */
    double *work;              /* scratch of 4 (n_h (n_x + n_y + 5) + 3 n_x + 4 n_y) doubles (4 lanes) */
    long *index;               /* scratch of n_h + n_x longs */
} cosim_online_batch;

void cosim_online_run(const cosim_online_batch *o);

typedef struct {
    long B, N, n_xu, n_h, n_y, k0, n_oc;
    const double *Xu;          /* G x N x n_xu: the input part of the regressor, rows k0 .. */
    const double *Y0;          /* G x k0 x n_y: the measured outputs before */
    const double *Y_rest;      /* G x N x n_y: the measured outputs of rows k0 .., with start; or NULL */
    const long *group;         /* B, or NULL */
    const long *start;         /* B rows from which each network simulates, or NULL */
    const long *channel, *lag; /* n_oc output columns of the regressor */
    const double *W1, *b1, *W2, *b2;
    const double *hidden_mask; /* B x n_h, or NULL */
    int tanh;
    double *out;               /* out: B x N x n_y predictions; all NaN for a network that blew up */
    double *buf;               /* scratch of 4 (n_h (n_xu + n_oc + n_y + 4) + n_xu + n_oc + n_y + (k0 + N) n_y) doubles */
    long *index;               /* scratch of n_h + n_xu + n_oc longs */
} cosim_freerun_batch;

void cosim_freerun(const cosim_freerun_batch *f);
