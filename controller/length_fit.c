/* The length fit's hot arithmetic (controller/adaptation.py), in C: a window's terms
 * (length_fit_terms: _Record.terms), the linear pendulum driven by its recorded
 * end-effector path at many pole lengths (length_fit_simulate: _Pendulum.simulate), the
 * residual sums of squares of its sway offsets against it with the nuisances profiled
 * out (length_fit_residuals: LengthEstimator._residuals), and the residuals' lag-one
 * correlation at one length (length_fit_correlation: LengthEstimator._correlation).
 * Built with the machine's C compiler and loaded with ctypes by
 * controller/length_fit_kernel.py. The numpy code in controller/adaptation.py is the same
 * arithmetic and the reference; the two differ in rounding only (the order of sums, the
 * 2x2 transitions' products taken in sequence, a reciprocal for a few divisions, a
 * Cholesky factor for numpy's LU, Householder reflections for its SVD, the rates'
 * quadratics in closed form for a pseudo-inverse).
 *
 * Shapes: n_k knots (the position samples), n_k - 1 intervals between them, n_s sway
 * samples, n_p kicks (velocity changes of the sphere at knots), n_l lengths. Arrays are
 * C-ordered doubles (int64 for indices). Units: s, m, m/s, m/s^2.
 *
 * At one length l, per interval j the stiffness is k_j = (a0 + a1 z''_B)/h_j, with
 * h_j = sqrt(max(l^2 - r2_j, l^2/4)) the pole's height read off the sway's square and
 * z''_B = lift_j + sign h''_j the sphere's vertical acceleration; the offset swings
 * freely within the interval, [o, o'] <- [[c, s/w], [sign w s, c]] [o, o'] with
 * w = sqrt(max(sign k_j, 1e-9)), c, s = cosh, sinh (sign +1: inverted) or cos, sin
 * (sign -1: hanging) of w dt_j. The products P_i (knot 0 to knot i) give the bases
 * y1 = P_i[0][0] (unit offset), y2 = P_i[0][1] (unit rate), and a rate jump d_j at knot j
 * moves the offset at knot i >= j by y2_i y1_j d_j - y1_i y2_j d_j.
 */

#include <math.h>
#include <stdint.h>
#include <stdlib.h>

/* max(x, y) as np.maximum for a y that is never NaN: x if it is NaN */
static inline double larger(double x, double y) { return x < y ? y : x; }

/* A window's record, as _Record.terms gives it (controller/adaptation.py's _Terms). */
typedef struct {
    int64_t n_k;            /* knots */
    int64_t n_s;            /* sway samples */
    int64_t n_p;            /* kicks */
    const double *h;        /* (n_k - 1,) s: the knots' spacing */
    const double *jumps;    /* (n_k, 3) m/s: the offset rate's jumps at the knots (x, y,
                               and a steady unit push's, 1 m/s^2) */
    const double *bend;     /* (n_k, 2) m: the knots' move (the chords off the path) */
    const double *r2;       /* (n_k - 1,) m^2: the sway's square per interval */
    const double *r2_dot;   /* (n_k - 1,) m^2/s: its rate */
    const double *r2_ddot;  /* (n_k - 1,) m^2/s^2: its second rate */
    const double *lift;     /* (n_k - 1,) m/s^2: the end-effector's vertical acceleration */
    const int64_t *kicks;   /* (n_p,): the knots of the kicks, increasing */
    const int64_t *at;      /* (n_s,): each sway sample's interval */
    const double *weight;   /* (n_s,): its share of the way along it */
    const double *offsets;  /* (n_s, 2) m: the sway offsets measured */
} length_fit_record;

/* np.interp(x, xp, fp) at one x (xp (n,) increasing, n >= 1), as numpy computes it. */
static double interpolated(double x, int64_t n, const double *xp, const double *fp)
{
    if (x < xp[0])
        return fp[0];
    if (x >= xp[n - 1])
        return fp[n - 1];
    int64_t lo = 0, hi = n - 1; /* the last j with xp[j] <= x: xp[lo] <= x < xp[hi] */
    while (hi - lo > 1) {
        const int64_t mid = lo + (hi - lo) / 2;
        if (xp[mid] <= x)
            lo = mid;
        else
            hi = mid;
    }
    if (xp[lo] == x)
        return fp[lo];
    const double slope = (fp[lo + 1] - fp[lo]) / (xp[lo + 1] - xp[lo]);
    double y = slope * (x - xp[lo]) + fp[lo];
    if (isnan(y)) {
        y = slope * (x - xp[lo + 1]) + fp[lo + 1];
        if (isnan(y) && fp[lo] == fp[lo + 1])
            y = fp[lo];
    }
    return y;
}

/* adaptation._rates: the first and second rates first, second (n,) of f (n,) sampled
 * every `step` s, from least-squares quadratics over centred windows of 2m + 1 samples
 * (m = round(width / 2), at least 1, at most (n - 1) / 2; the end windows' quadratics at
 * the ends); zeros for fewer than three samples. The quadratic's coefficients in closed
 * form (numpy takes them from a pseudo-inverse: the same to rounding). */
static void rates(int64_t n, const double *f, double step, double width, double *first,
                  double *second)
{
    const double half = nearbyint(0.5 * width); /* round half to even, as Python's round */
    const int64_t most = (n - 1) / 2;
    int64_t m = half < 1.0 ? 1 : half > (double)most ? most : (int64_t)half;
    if (m > most)
        m = most;
    if (m < 1) {
        for (int64_t i = 0; i < n; i++)
            first[i] = second[i] = 0.0;
        return;
    }
    const double count = (double)(2 * m + 1), mm = (double)m;
    const double s2 = mm * (mm + 1.0) * (2.0 * mm + 1.0) / 3.0; /* sum of x^2 over -m..m */
    const double s4 = mm * (mm + 1.0) * (2.0 * mm + 1.0) * (3.0 * mm * mm + 3.0 * mm - 1.0) / 15.0;
    const double det = count * s4 - s2 * s2;
    double a1 = 0.0, a2 = 0.0;
    for (int64_t w = 0; w + 2 * m < n; w++) { /* the window about sample w + m */
        double sy = 0.0, sxy = 0.0, sxxy = 0.0;
        for (int64_t i = -m; i <= m; i++) {
            const double y = f[w + m + i], x = (double)i;
            sy += y;
            sxy += x * y;
            sxxy += x * x * y;
        }
        a1 = sxy / s2;
        a2 = (count * sxxy - s2 * sy) / det;
        first[w + m] = a1;
        second[w + m] = 2.0 * a2;
        if (w == 0)
            for (int64_t i = 0; i < m; i++) {
                first[i] = a1 + 2.0 * a2 * (double)(i - m);
                second[i] = 2.0 * a2;
            }
    }
    for (int64_t i = n - m; i < n; i++) { /* the last window's, about n - 1 - m */
        first[i] = a1 + 2.0 * a2 * (double)(i - (n - 1 - m));
        second[i] = 2.0 * a2;
    }
    for (int64_t i = 0; i < n; i++) {
        first[i] /= step;
        second[i] /= step * step;
    }
}

/* _Record.terms, into the record's buffers: from the sway samples' times (n_s,) s and
 * offsets (n_s, 2) m, the knots (n_k,) s and the end-effector's positions there (n_k, 3) m,
 * and the pushes' times (n_pushes,) s, with the rates over smoothing_s s. Writes, in
 * doubles, h (n_k - 1), jumps (n_k, 3), bend (n_k, 2), r2, r2_dot, r2_ddot, lift (n_k - 1
 * each), weight (n_s), offsets (n_s, 2); in indices the kicks (n_p <= n_pushes) then at
 * (n_s); work: scratch of 4 n_k doubles. Returns n_p, or -3 with fewer than two knots. */
int64_t length_fit_terms(int64_t n_k, int64_t n_s, int64_t n_pushes, const double *knots,
                         const double *positions, const double *times, const double *offsets,
                         const double *pushes, double smoothing_s, double *doubles,
                         int64_t *indices, double *work)
{
    if (n_k < 2 || n_s < 1)
        return -3;
    const int64_t n_int = n_k - 1;
    double *h = doubles, *jumps = h + n_int, *bend = jumps + 3 * n_k;
    double *r2 = bend + 2 * n_k, *r2_dot = r2 + n_int, *r2_ddot = r2_dot + n_int;
    double *lift = r2_ddot + n_int, *weight = lift + n_int, *copied = weight + n_s;
    double *at_knots = work, *first = work + n_k, *second = work + 2 * n_k, *z = work + 3 * n_k;
    double total = 0.0;
    for (int64_t i = 0; i < n_int; i++) {
        h[i] = knots[i + 1] - knots[i];
        total += h[i];
    }
    const double step = total / (double)n_int; /* the mean spacing */
    /* the chords' move: h^2 p''/12 of the path off it, the knots moved by as much */
    for (int a = 0; a < 2; a++) {
        bend[a] = bend[2 * n_int + a] = 0.0;
        for (int64_t i = 1; i < n_int; i++) {
            const double later = positions[3 * (i + 1) + a] - positions[3 * i + a];
            const double earlier = positions[3 * i + a] - positions[3 * (i - 1) + a];
            bend[2 * i + a] = (later - earlier) / 12.0;
        }
    }
    /* the rate's jumps at the knots: the path's velocity changes, and a unit push's share
     * of the intervals either side */
    for (int64_t i = 0; i < n_k; i++)
        jumps[3 * i] = jumps[3 * i + 1] = jumps[3 * i + 2] = 0.0;
    double before[2] = {0.0, 0.0};
    for (int64_t i = 0; i < n_int; i++) {
        for (int a = 0; a < 2; a++) {
            const double moved = (positions[3 * (i + 1) + a] - bend[2 * (i + 1) + a])
                                 - (positions[3 * i + a] - bend[2 * i + a]);
            const double velocity = moved / h[i];
            jumps[3 * i + a] = i == 0 ? -velocity : -(velocity - before[a]);
            before[a] = velocity;
        }
        jumps[3 * i + 2] += 0.5 * h[i];
    }
    for (int64_t i = 1; i < n_k; i++)
        jumps[3 * i + 2] += 0.5 * h[i - 1];
    /* the sway's square at the knots, its rates, and the end-effector's vertical
     * acceleration; per interval, their means at its ends */
    for (int64_t s = 0; s < n_s; s++) {
        copied[2 * s] = offsets[2 * s];
        copied[2 * s + 1] = offsets[2 * s + 1];
    }
    double *squares = weight; /* the samples' |o|^2, until the weights are written */
    for (int64_t s = 0; s < n_s; s++)
        squares[s] = offsets[2 * s] * offsets[2 * s] + offsets[2 * s + 1] * offsets[2 * s + 1];
    for (int64_t i = 0; i < n_k; i++)
        at_knots[i] = interpolated(knots[i], n_s, times, squares);
    const double width = smoothing_s / step;
    rates(n_k, at_knots, step, width, first, second);
    for (int64_t i = 0; i < n_int; i++) {
        r2[i] = 0.5 * (at_knots[i + 1] + at_knots[i]);
        r2_dot[i] = 0.5 * (first[i + 1] + first[i]);
        r2_ddot[i] = 0.5 * (second[i + 1] + second[i]);
    }
    for (int64_t i = 0; i < n_k; i++)
        z[i] = positions[3 * i + 2];
    rates(n_k, z, step, width, first, second);
    for (int64_t i = 0; i < n_int; i++)
        lift[i] = 0.5 * (second[i + 1] + second[i]);
    /* each sway sample's interval and its share of the way along it */
    int64_t *at = indices + n_pushes; /* (after the kicks, moved up below) */
    for (int64_t s = 0; s < n_s; s++) {
        int64_t lo = 0, hi = n_k; /* the knots at or before the sample: lo */
        while (lo < hi) {
            const int64_t mid = lo + (hi - lo) / 2;
            if (knots[mid] <= times[s])
                lo = mid + 1;
            else
                hi = mid;
        }
        int64_t j = lo - 1;
        j = j < 0 ? 0 : j > n_int - 1 ? n_int - 1 : j;
        at[s] = j;
        weight[s] = (times[s] - knots[j]) / h[j];
    }
    /* the kicks: the knot at or after each push (the last at most), once each */
    int64_t n_p = 0;
    for (int64_t q = 0; q < n_pushes; q++) {
        const double t = pushes[q] - 1e-9;
        int64_t lo = 0, hi = n_k; /* the knots before t: lo */
        while (lo < hi) {
            const int64_t mid = lo + (hi - lo) / 2;
            if (knots[mid] < t)
                lo = mid + 1;
            else
                hi = mid;
        }
        const int64_t knot = lo < n_k - 1 ? lo : n_k - 1;
        int64_t i = n_p; /* insert in order, skipping a repeat */
        while (i > 0 && indices[i - 1] > knot)
            i--;
        if (i > 0 && indices[i - 1] == knot)
            continue;
        for (int64_t k = n_p; k > i; k--)
            indices[k] = indices[k - 1];
        indices[i] = knot;
        n_p++;
    }
    for (int64_t s = 0; s < n_s; s++) /* the intervals right after the kicks */
        indices[n_p + s] = at[s];
    return n_p;
}

/* The columns at a knot: the forced offsets (2), then the bases (4 + n_p): the free
 * motion from a unit offset and from a unit rate, the unit push from still, the unit
 * push from its lean at rest, the kicks. */
#define FORCED 2

/* Whether the record's indices are within its knots: each sway sample's interval in
 * [0, n_k - 2], each kick's knot in [0, n_k - 1]. */
static int valid(const length_fit_record *r)
{
    if (r->n_k < 2 || r->n_s < 0 || r->n_p < 0)
        return 0;
    for (int64_t s = 0; s < r->n_s; s++)
        if (r->at[s] < 0 || r->at[s] > r->n_k - 2)
            return 0;
    for (int64_t q = 0; q < r->n_p; q++)
        if (r->kicks[q] < 0 || r->kicks[q] > r->n_k - 1)
            return 0;
    return 1;
}

/* Fill knotted (n_k, 6 + n_p) with the columns at every knot for length `length` m;
 * a0 = k0 l (m/s^2), a1 = k1 l (1), sign = +1 (inverted) or -1 (hanging). Two passes:
 * the intervals' transitions (independent of each other), written into the rows' spare
 * columns 2, 3, 4 (c, s/w, sign w s), then their products and the sums in sequence. */
static void knots_at(const length_fit_record *r, double length, double a0, double a1,
                     double sign, double *knotted)
{
    const int64_t n_k = r->n_k, width = FORCED + 4 + r->n_p;
    const double squared = length * length;
    double k_first = 1.0;
    for (int64_t j = 0; j < n_k - 1; j++) { /* interval j's, into row j + 1 */
        const double pole = sqrt(larger(squared - r->r2[j], 0.25 * squared));
        const double over = 1.0 / pole, half_over = 0.5 * over; /* (a division each) */
        const double h_dot = -r->r2_dot[j] * half_over;
        const double h_ddot = -r->r2_ddot[j] * half_over - h_dot * h_dot * over;
        const double sphere_lift = r->lift[j] + sign * h_ddot;
        const double k = (a0 + a1 * sphere_lift) * over;
        const double root = sqrt(larger(sign * k, 1e-9));
        const double phase = root * r->h[j];
        double c, s;
        if (sign > 0.0) { /* cosh, sinh from one expm1 (accurate for a small phase) */
            const double e = expm1(phase), grown = 1.0 + e;
            c = 1.0 + 0.5 * e * e / grown;
            s = 0.5 * (e + e / grown);
        } else {
            c = cos(phase);
            s = sin(phase);
        }
        double *row = knotted + (j + 1) * width;
        row[2] = c;
        row[3] = s / root;
        row[4] = sign * root * s;
        if (j == 0)
            k_first = k;
    }
    const double lean = 1.0 / k_first; /* the offset a unit push leans it by, m */
    double p00 = 1.0, p01 = 0.0, p10 = 0.0, p11 = 1.0; /* P_0: the identity */
    double s1[3] = {0.0, 0.0, 0.0}, s2[3] = {0.0, 0.0, 0.0}; /* sums of y1 d, y2 d */
    for (int64_t i = 0; i < n_k; i++) {
        double *row = knotted + i * width;
        if (i > 0) { /* P_i = M_{i-1} P_{i-1} */
            const double c = row[2], m01 = row[3], m10 = row[4];
            const double q00 = c * p00 + m01 * p10, q01 = c * p01 + m01 * p11;
            const double q10 = m10 * p00 + c * p10, q11 = m10 * p01 + c * p11;
            p00 = q00, p01 = q01, p10 = q10, p11 = q11;
        }
        const double y1 = p00, y2 = p01;
        double forced[3];
        for (int a = 0; a < 3; a++) {
            const double d = r->jumps[3 * i + a];
            s1[a] += d * y1;
            s2[a] += d * y2;
            forced[a] = y2 * s1[a] - y1 * s2[a];
        }
        row[0] = forced[0] - r->bend[2 * i];
        row[1] = forced[1] - r->bend[2 * i + 1];
        row[2] = y1;
        row[3] = y2;
        row[4] = forced[2];
        /* the push's response from its own lean at rest: k o + f = 0 at the start */
        row[5] = forced[2] - y1 * lean;
    }
    for (int64_t q = 0; q < r->n_p; q++) { /* a unit kick of the sphere's velocity */
        const int64_t j = r->kicks[q];
        const double y1j = knotted[j * width + 2], y2j = knotted[j * width + 3];
        for (int64_t i = 0; i < n_k; i++) {
            double *row = knotted + i * width;
            row[6 + q] = i < j ? 0.0 : row[3] * y1j - row[2] * y2j;
        }
    }
}

/* The columns at sway sample s (6 + n_p,): straight between the knots. */
static inline void sampled_at(const length_fit_record *r, const double *knotted, int64_t s,
                              double *out)
{
    const int64_t width = FORCED + 4 + r->n_p;
    const double w = r->weight[s];
    const double *before = knotted + r->at[s] * width, *after = before + width;
    for (int64_t c = 0; c < width; c++)
        out[c] = (1.0 - w) * before[c] + w * after[c];
}

/* _Pendulum.simulate: forced (n_s, n_l, 2) m and bases (n_s, n_l, 4 + n_p) at the sway
 * samples for each of lengths (n_l,) m. Returns 0, or -1 if out of memory. */
int length_fit_simulate(const length_fit_record *r, int64_t n_l, const double *lengths,
                        double a0, double a1, double sign, double *forced, double *bases)
{
    if (!valid(r))
        return -3;
    const int64_t width = FORCED + 4 + r->n_p, n_b = 4 + r->n_p;
    double *knotted = malloc(sizeof(double) * (size_t)(r->n_k * width + width));
    if (!knotted)
        return -1;
    double *v = knotted + r->n_k * width;
    for (int64_t l = 0; l < n_l; l++) {
        knots_at(r, lengths[l], a0, a1, sign, knotted);
        for (int64_t s = 0; s < r->n_s; s++) {
            sampled_at(r, knotted, s, v);
            double *f = forced + (s * n_l + l) * FORCED, *b = bases + (s * n_l + l) * n_b;
            f[0] = v[0];
            f[1] = v[1];
            for (int64_t c = 0; c < n_b; c++)
                b[c] = v[FORCED + c];
        }
    }
    free(knotted);
    return 0;
}

/* Solve g x = b in place (g (n, n) symmetric positive definite, b (n, 2)) by Cholesky;
 * returns 0, or -1 if g is not positive definite. */
static int cholesky_solve(int64_t n, double *g, double *b)
{
    for (int64_t j = 0; j < n; j++) {
        double d = g[j * n + j];
        for (int64_t k = 0; k < j; k++)
            d -= g[j * n + k] * g[j * n + k];
        if (!(d > 0.0))
            return -1;
        d = sqrt(d);
        g[j * n + j] = d;
        for (int64_t i = j + 1; i < n; i++) {
            double e = g[i * n + j];
            for (int64_t k = 0; k < j; k++)
                e -= g[i * n + k] * g[j * n + k];
            g[i * n + j] = e / d;
        }
    }
    for (int a = 0; a < 2; a++) { /* L z = b, then L^T x = z */
        for (int64_t i = 0; i < n; i++) {
            double e = b[2 * i + a];
            for (int64_t k = 0; k < i; k++)
                e -= g[i * n + k] * b[2 * k + a];
            b[2 * i + a] = e / g[i * n + i];
        }
        for (int64_t i = n - 1; i >= 0; i--) {
            double e = b[2 * i + a];
            for (int64_t k = i + 1; k < n; k++)
                e -= g[k * n + i] * b[2 * k + a];
            b[2 * i + a] = e / g[i * n + i];
        }
    }
    return 0;
}

/* The bases' normal matrix gram (n_b, n_b, its lower triangle), their products cross
 * (n_b, 2) with the offsets the forced motion leaves, and those offsets' sum of squares,
 * over the sway samples (v: scratch (6 + n_p,)). */
static double normal_equations(const length_fit_record *r, const double *knotted, double *v,
                               double *gram, double *cross)
{
    const int64_t n_b = 4 + r->n_p;
    for (int64_t i = 0; i < n_b * n_b; i++)
        gram[i] = 0.0;
    for (int64_t i = 0; i < 2 * n_b; i++)
        cross[i] = 0.0;
    double total = 0.0;
    for (int64_t s = 0; s < r->n_s; s++) {
        sampled_at(r, knotted, s, v);
        const double e0 = r->offsets[2 * s] - v[0], e1 = r->offsets[2 * s + 1] - v[1];
        total += e0 * e0 + e1 * e1;
        const double *b = v + FORCED;
        for (int64_t i = 0; i < n_b; i++) {
            cross[2 * i] += b[i] * e0;
            cross[2 * i + 1] += b[i] * e1;
            for (int64_t j = 0; j <= i; j++)
                gram[i * n_b + j] += b[i] * b[j];
        }
    }
    return total;
}

/* The bases a start's nuisances take (adaptation._nuisances), into columns (c,): at rest
 * (1) the push from its lean and the kicks, free (0) the start's offset and rate, the
 * push and the kicks. Returns c. */
static int64_t start_columns(int64_t at_rest, int64_t n_p, int64_t *columns)
{
    int64_t c = 0;
    if (at_rest) {
        columns[c++] = 3;
    } else {
        columns[c++] = 0;
        columns[c++] = 1;
        columns[c++] = 2;
    }
    for (int64_t q = 0; q < n_p; q++)
        columns[c++] = 4 + q;
    return c;
}

/* The least-squares coefficients x (c, 2) of the columns (c,) for both axes, from the
 * normal equations (gram, cross of normal_equations), the diagonal raised by 1e-12 of
 * its trace (as numpy's _explained); sub: scratch (c, c). Returns 0, or -2 if the matrix
 * is not positive definite. */
static int coefficients(int64_t n_b, const double *gram, const double *cross, int64_t c,
                        const int64_t *columns, double *sub, double *x)
{
    double trace = 0.0;
    for (int64_t i = 0; i < c; i++)
        trace += gram[columns[i] * n_b + columns[i]];
    for (int64_t i = 0; i < c; i++) {
        for (int64_t j = 0; j <= i; j++) /* columns increase: the lower triangle */
            sub[i * c + j] = sub[j * c + i] = gram[columns[i] * n_b + columns[j]];
        sub[i * c + i] += 1e-12 * trace;
        x[2 * i] = cross[2 * columns[i]];
        x[2 * i + 1] = cross[2 * columns[i] + 1];
    }
    return cholesky_solve(c, sub, x) == 0 ? 0 : -2;
}

/* The most nuisance columns (4 + n_p bases; n_p at most 2 MOST_PUSHES = 8 in use). */
#define MOST_BASES 64

/* LengthEstimator._residuals: the residual sums of squares rss (n_starts, n_l) m^2 of the
 * offsets against the pendulum at each of lengths (n_l,) m, the nuisances profiled out by
 * least squares, per start of starts (n_starts,): 1 at rest, 0 free (start_columns); the
 * sum of squares the columns explain taken off the offsets', as numpy's _explained.
 * Returns 0, -1 if out of memory, -2 if a normal matrix is not positive definite or
 * there are too many kicks (the caller falls back to numpy). */
int length_fit_residuals(const length_fit_record *r, int64_t n_l, const double *lengths,
                         double a0, double a1, double sign, int64_t n_starts,
                         const int64_t *starts, double *rss)
{
    if (!valid(r))
        return -3;
    const int64_t width = FORCED + 4 + r->n_p, n_b = 4 + r->n_p;
    if (n_b > MOST_BASES)
        return -2;
    double *knotted = malloc(sizeof(double) * (size_t)(r->n_k * width + width + 2 * n_b * n_b + 4 * n_b));
    if (!knotted)
        return -1;
    double *v = knotted + r->n_k * width;
    double *gram = v + width, *cross = gram + n_b * n_b, *sub = cross + 2 * n_b;
    double *x = sub + n_b * n_b;
    int64_t columns[MOST_BASES];
    int status = 0;
    for (int64_t l = 0; l < n_l && status == 0; l++) {
        knots_at(r, lengths[l], a0, a1, sign, knotted);
        const double total = normal_equations(r, knotted, v, gram, cross);
        for (int64_t t = 0; t < n_starts && status == 0; t++) {
            const int64_t c = start_columns(starts[t], r->n_p, columns);
            status = coefficients(n_b, gram, cross, c, columns, sub, x);
            double explained = 0.0;
            for (int64_t i = 0; i < c; i++)
                explained += cross[2 * columns[i]] * x[2 * i] + cross[2 * columns[i] + 1] * x[2 * i + 1];
            const double left = total - explained;
            rss[t * n_l + l] = left < 0.0 ? 0.0 : left; /* NaN kept, as np.maximum */
        }
    }
    free(knotted);
    return status;
}

/* Overwrite y (n, 2) with its residual after least squares in the columns of a (n, c),
 * both row-major (a is overwritten): Householder reflections of [a | y], the fitted rows
 * zeroed, reflected back (the residual as numpy's lstsq gives it, to rounding; a column
 * that is nought past the others, below 1e-15 of the largest column's norm, is left out,
 * as lstsq's cut-off leaves out a singular direction). */
static void least_squares_residual(int64_t n, int64_t c, double *a, double *y)
{
    double largest = 0.0;
    for (int64_t k = 0; k < c; k++) {
        double norm = 0.0;
        for (int64_t i = 0; i < n; i++)
            norm += a[i * c + k] * a[i * c + k];
        largest = larger(norm, largest);
    }
    double beta[MOST_BASES];  /* reflection t: H = I - v v^T / beta[t] */
    int64_t held[MOST_BASES]; /* ... its v in column held[t], rows t.. */
    int64_t rank = 0;
    for (int64_t k = 0; k < c && rank < n; k++) {
        const int64_t t = rank;
        double norm = 0.0;
        for (int64_t i = t; i < n; i++)
            norm += a[i * c + k] * a[i * c + k];
        if (!(norm > 1e-30 * largest)) /* (squared norms: 1e-15 of the norm) */
            continue;
        /* v = x - alpha e_t, alpha = -sign(x_t) |x|: no cancellation */
        const double alpha = a[t * c + k] < 0.0 ? sqrt(norm) : -sqrt(norm);
        a[t * c + k] -= alpha;
        const double b = -alpha * a[t * c + k]; /* v^T v / 2 */
        for (int64_t j = k + 1; j < c; j++) {
            double dot = 0.0;
            for (int64_t i = t; i < n; i++)
                dot += a[i * c + k] * a[i * c + j];
            const double f = dot / b;
            for (int64_t i = t; i < n; i++)
                a[i * c + j] -= f * a[i * c + k];
        }
        for (int m = 0; m < 2; m++) {
            double dot = 0.0;
            for (int64_t i = t; i < n; i++)
                dot += a[i * c + k] * y[2 * i + m];
            const double f = dot / b;
            for (int64_t i = t; i < n; i++)
                y[2 * i + m] -= f * a[i * c + k];
        }
        beta[t] = b;
        held[t] = k;
        rank++;
    }
    for (int64_t t = 0; t < rank; t++) /* the fitted part */
        y[2 * t] = y[2 * t + 1] = 0.0;
    for (int64_t t = rank - 1; t >= 0; t--) { /* back through H_{rank-1}, ..., H_0 */
        const int64_t k = held[t];
        for (int m = 0; m < 2; m++) {
            double dot = 0.0;
            for (int64_t i = t; i < n; i++)
                dot += a[i * c + k] * y[2 * i + m];
            const double f = dot / beta[t];
            for (int64_t i = t; i < n; i++)
                y[2 * i + m] -= f * a[i * c + k];
        }
    }
}

/* LengthEstimator._correlation's residuals: at one length m, the offsets' residuals
 * against the pendulum with the start's nuisances (at_rest 1 or 0) fitted by least
 * squares (least_squares_residual); out (2,): their sum of squares m^2 and their lag-one
 * sum (residual s times residual s - 1, both axes) m^2. Returns 0, -1 if out of memory,
 * -3 if the record's indices are outside its knots. */
int length_fit_correlation(const length_fit_record *r, double length, double a0, double a1,
                           double sign, int64_t at_rest, double *out)
{
    if (!valid(r))
        return -3;
    const int64_t width = FORCED + 4 + r->n_p, n_b = 4 + r->n_p, n_s = r->n_s;
    if (n_b > MOST_BASES)
        return -2;
    double *knotted = malloc(sizeof(double) * (size_t)(r->n_k * width + width + n_s * (n_b + 2)));
    if (!knotted)
        return -1;
    double *v = knotted + r->n_k * width, *a = v + width, *y = a + n_s * n_b;
    int64_t columns[MOST_BASES];
    knots_at(r, length, a0, a1, sign, knotted);
    const int64_t c = start_columns(at_rest, r->n_p, columns);
    for (int64_t s = 0; s < n_s; s++) {
        sampled_at(r, knotted, s, v);
        y[2 * s] = r->offsets[2 * s] - v[0];
        y[2 * s + 1] = r->offsets[2 * s + 1] - v[1];
        for (int64_t i = 0; i < c; i++)
            a[s * c + i] = v[FORCED + columns[i]];
    }
    least_squares_residual(n_s, c, a, y);
    double power = 0.0, lag = 0.0;
    for (int64_t s = 0; s < n_s; s++) {
        power += y[2 * s] * y[2 * s] + y[2 * s + 1] * y[2 * s + 1];
        if (s > 0)
            lag += y[2 * s] * y[2 * s - 2] + y[2 * s + 1] * y[2 * s - 1];
    }
    out[0] = power;
    out[1] = lag;
    free(knotted);
    return 0;
}

/* _parabola's least-squares quadratic: the coefficients out (3,) = (c2, c1, c0) of
 * c2 x^2 + c1 x + c0 through the points (x (n,), f (n,)), n >= 3, by Householder
 * reflections of the columns x^2, x, 1 (numpy's polyfit takes them by SVD: the same to
 * rounding). Returns 0, or -2 if the columns are dependent (fewer than three distinct x). */
int length_fit_quadratic(int64_t n, const double *x, const double *f, double *out)
{
    if (n < 3 || n > 64)
        return -2;
    double a[64 * 3], y[64];
    for (int64_t i = 0; i < n; i++) {
        a[3 * i] = x[i] * x[i];
        a[3 * i + 1] = x[i];
        a[3 * i + 2] = 1.0;
        y[i] = f[i];
    }
    double r[3];
    for (int64_t k = 0; k < 3; k++) {
        double norm = 0.0, column = 0.0;
        for (int64_t i = k; i < n; i++)
            norm += a[3 * i + k] * a[3 * i + k];
        for (int64_t i = 0; i < n; i++)
            column += a[3 * i + k] * a[3 * i + k];
        if (!(norm > 1e-28 * column))
            return -2;
        const double alpha = a[3 * k + k] < 0.0 ? sqrt(norm) : -sqrt(norm);
        a[3 * k + k] -= alpha;
        const double b = -alpha * a[3 * k + k]; /* v^T v / 2 */
        for (int64_t j = k + 1; j < 3; j++) {
            double dot = 0.0;
            for (int64_t i = k; i < n; i++)
                dot += a[3 * i + k] * a[3 * i + j];
            const double g = dot / b;
            for (int64_t i = k; i < n; i++)
                a[3 * i + j] -= g * a[3 * i + k];
        }
        double dot = 0.0;
        for (int64_t i = k; i < n; i++)
            dot += a[3 * i + k] * y[i];
        const double g = dot / b;
        for (int64_t i = k; i < n; i++)
            y[i] -= g * a[3 * i + k];
        r[k] = alpha; /* the diagonal of R; above it, a's rows 0..2 past the diagonal */
    }
    double c[3];
    for (int64_t k = 2; k >= 0; k--) {
        double e = y[k];
        for (int64_t j = k + 1; j < 3; j++)
            e -= a[3 * k + j] * c[j];
        c[k] = e / r[k];
    }
    out[0] = c[0];
    out[1] = c[1];
    out[2] = c[2];
    return 0;
}
