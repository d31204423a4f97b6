/* The delay identification's period (controller/delay.py's DelayIdentifier.update), in
 * C: the numpy code there is the same arithmetic and the reference; the two differ in
 * rounding only (the order of the small products' sums). Built with the machine's C
 * compiler and loaded with ctypes by controller/delay_kernel.py, which lays out the
 * state below and fills the inputs.
 *
 * Shapes: n candidate delays 0 ... n - 1 (control periods), rows = 2 n + spare rows of
 * the force changes' buffers. Arrays are C-ordered doubles. Units: N, m/s, m.
 */

#include <math.h>
#include <stdint.h>

/* The identification's state, at the start of one buffer of doubles; the arrays follow
 * it in this order: b (rows, 3), b2 (rows,), sums (2 n,), the inputs (13 + 3 (n + 1),). */
typedef struct {
    int64_t n;              /* candidates */
    int64_t rows;           /* rows of b and b2 */
    int64_t choose_every;   /* differences between two comparisons of the candidates */
    int64_t p;              /* b's row of the newest candidate (d = 0) */
    int64_t updates;        /* periods seen */
    int64_t since;          /* differences since the last comparison */
    int64_t has_expected;   /* whether expected holds the last period's */
    int64_t has_e_prev;     /* whether e_prev does */
    double decay;           /* the forgetting factor per period */
    double min_correlation; /* a candidate is taken above this ... */
    double margin;          /* ... and the current one's by this much */
    double ee;              /* the forgetting sum of |de|^2 */
    double expected[3];     /* v_k + (A - I)_v x_k: v_{k+1} if u held, m/s */
    double e_prev[3];       /* the last e, m/s */
    double a_v[30];         /* (A - I)[VEL] (3, 10) */
    double b_v[9];          /* B[VEL] (3, 3) */
} delay_state;

/* The flags of delay_update. */
enum { MEASURED = 1, GAP = 2 };

/* The normalised correlation of candidate d (DelayIdentifier.correlations). */
static double correlation(const delay_state *s, const double *sums, int64_t d)
{
    double q = sums[s->n + d] * s->ee;
    return sums[d] / sqrt(q < 1e-300 ? 1e-300 : q); /* np.maximum: a NaN stays */
}

/* np.argmax's pick among the candidates' correlations: the first largest, or the first
 * NaN (worked out one by one: no array of n on the stack). */
static int64_t largest(const delay_state *s, const double *sums)
{
    int64_t best = 0;
    double top = correlation(s, sums, 0);
    for (int64_t i = 0; i < s->n; i++) {
        double x = i ? correlation(s, sums, i) : top;
        if (isnan(x))
            return i;
        if (x > top) {
            best = i;
            top = x;
        }
    }
    return best;
}

/* One period's update (DelayIdentifier.update): the inputs are the velocity measured
 * (3, if flags has MEASURED), the state estimate (10) and the forces sent, newest first
 * (n + 1 of them (3,) each after a gap (flags has GAP), else 2). Returns the delay to
 * use, periods (steps: the one used now). Plain ints: ctypes passes Python ints so. */
int delay_update(delay_state *s, int steps, int flags)
{
    const int64_t n = s->n;
    double *b = (double *)(s + 1), *b2 = b + 3 * s->rows, *sums = b2 + s->rows;
    const double *in = sums + 2 * n, *velocity = in, *x_hat = in + 3, *forces = in + 13;
    const double *B = s->b_v;
    s->updates++;
    int64_t p;
    int64_t fresh; /* the rows of b computed now, from p on */
    if (flags & GAP) {
        p = s->rows - n;
        fresh = n;
    } else {
        p = s->p - 1;
        if (p < n) { /* the newest n - 1 rows go back to the buffers' end (last first:
                        the two overlap when n exceeds the spare rows) */
            int64_t end = s->rows - n + 1;
            for (int64_t i = n - 2; i >= 0; i--) {
                for (int64_t j = 0; j < 3; j++)
                    b[3 * (end + i) + j] = b[3 * (n + i) + j];
                b2[end + i] = b2[n + i];
            }
            p = end - 1;
        }
        fresh = 1;
    }
    s->p = p;
    for (int64_t d = 0; d < fresh; d++) { /* b_d = B_v (u_{k-1-d} - u_{k-2-d}) */
        const double *u = forces + 3 * d;
        double du[3] = {u[0] - u[3], u[1] - u[4], u[2] - u[5]};
        double *row = b + 3 * (p + d), sq = 0.0;
        for (int64_t i = 0; i < 3; i++) {
            row[i] = B[3 * i] * du[0] + B[3 * i + 1] * du[1] + B[3 * i + 2] * du[2];
            sq += row[i] * row[i];
        }
        b2[p + d] = sq;
    }
    if (!(flags & MEASURED)) {
        s->has_expected = s->has_e_prev = 0;
        return steps;
    }
    if (s->has_expected && s->updates > n + 1) {
        double e[3];
        for (int64_t i = 0; i < 3; i++)
            e[i] = velocity[i] - s->expected[i];
        if (s->has_e_prev) {
            double de[3] = {e[0] - s->e_prev[0], e[1] - s->e_prev[1], e[2] - s->e_prev[2]};
            const double lam = s->decay;
            for (int64_t d = 0; d < n; d++) { /* b_d . de, into the n rows before p */
                const double *row = b + 3 * (p + d);
                b2[p - n + d] = row[0] * de[0] + row[1] * de[1] + row[2] * de[2];
            }
            for (int64_t i = 0; i < 2 * n; i++)
                sums[i] = lam * sums[i] + b2[p - n + i];
            s->ee = lam * s->ee + (de[0] * de[0] + de[1] * de[1] + de[2] * de[2]);
            if (++s->since >= s->choose_every) {
                s->since = 0;
                int64_t best = largest(s, sums);
                double top = correlation(s, sums, best);
                if (top > s->min_correlation && top > correlation(s, sums, steps) + s->margin)
                    steps = best;
            }
        }
        for (int64_t i = 0; i < 3; i++)
            s->e_prev[i] = e[i];
        s->has_e_prev = 1;
    }
    for (int64_t i = 0; i < 3; i++) {
        const double *a = s->a_v + 10 * i;
        double x = 0.0;
        for (int64_t j = 0; j < 10; j++)
            x += a[j] * x_hat[j];
        s->expected[i] = velocity[i] + x;
    }
    s->has_expected = 1;
    return steps;
}
