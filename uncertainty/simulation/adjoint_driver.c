/* Driver of the lane-vectorised adjoint sweep (appended by uncertainty/simulation/adjoint.py to the generated kernels).
 *
 * Expects, defined above it: W (lanes), NP (parameters), NS (seeds per run), MAX_SUBSTEPS (the most
 * RK4 steps in one output interval), and the kernels
 *   lanes_step(x, r3, p, p_model, s, dt, directions, x_next)   (the roll-out's step; no directions)
 *   lanes_step_adjoint(x, r3, p, p_model, s, dt, lam, lam_prev, g)
 *       lam_prev = (d x_next / d x)^T lam and g = (d x_next / d p)^T lam, lam 6 x NS,
 *   lanes_output_adjoint(x, r, p, p_model, s, w, lam, g)
 *       lam = (d y / d x)^T w and g = (d y / d p)^T w, w 6 x NS,
 * which read and write lane-major arrays (entry j of lane l at [j * W + l]) for the lane-varying
 * x, p, lam, w and results, and plain arrays for the inputs shared by all lanes.  Matrices are
 * column-major (entry (i, c) of lam at i + 6 c, of g at i + NP c).
 */

/* The kernels are compiled at the command line's level (-O1); this small loop nest at -O3, which
 * unrolls its loops over the lanes and seeds (measured: the sweep of the payload variant took 5 % longer
 * with it at -O1 or -O2, the same bits). */
#pragma GCC optimize ("O3")

#define LANES_ALIGNED __attribute__((aligned(64)))

/* d(w_c^T y(t_k))/dp for the runs of rows[0..n_valid-1] (the other lanes repeat the last row and are not written).
 *
 * states is (n_rows, 6, n_instants) row-major, the roll-out's states of every run at every instant
 * (each quantity's time series contiguous); targets[row] is the instant k of that run's outputs
 * (0 <= k < n_instants); seeds (n_rows, NS, 6) row-major holds its weights w_c of the 6 outputs;
 * output interval k takes substeps[k] RK4 steps of dt / substeps[k] (as in lanes_driver.c) and r is
 * the 6 x (2 F + 1) reference at the stage times of all F of them, column-major.  The states inside
 * an interval are computed again from the one at its start.  out_grad (n_rows, NS, NP) row-major
 * receives the gradients with respect to every plant parameter.
 * Returns 0, or 1 for invalid arguments.
 */
int fivebar_lanes_adjoint(long long n_instants, long long n_valid, const long long *rows, const long long *targets,
                          const double *states, const double *r, const double *plants, const double *p_model,
                          const double *s, const double *dt, const double *seeds, double *out_grad,
                          const long long *substeps)
{
    double p[NP * W] LANES_ALIGNED;
    double x[6 * W] LANES_ALIGNED;
    double w[6 * NS * W] LANES_ALIGNED;
    double lam[2][6 * NS * W] LANES_ALIGNED;
    double lam_out[6 * NS * W] LANES_ALIGNED;
    double g[NP * NS * W] LANES_ALIGNED;
    double g_step[NP * NS * W] LANES_ALIGNED;
    double inside[MAX_SUBSTEPS][6 * W] LANES_ALIGNED;
    long long row[W], target[W];
    long long last = 0, fine = 0;
    int current = 0;

    if (n_instants < 1 || n_valid < 1 || n_valid > W)
        return 1;
    for (int lane = 0; lane < W; ++lane) {
        row[lane] = rows[lane < n_valid ? lane : n_valid - 1];
        target[lane] = targets[row[lane]];
        if (target[lane] < 0 || target[lane] >= n_instants)
            return 1;
        if (target[lane] > last)
            last = target[lane];
    }
    for (long long k = 0; k < last; ++k) {
        if (substeps[k] < 1 || substeps[k] > MAX_SUBSTEPS)
            return 1;
        fine += substeps[k];  /* the step at which interval `last` starts */
    }
    for (int j = 0; j < NP; ++j)
        for (int lane = 0; lane < W; ++lane)
            p[j * W + lane] = plants[row[lane] * NP + j];
    for (int j = 0; j < 6 * NS * W; ++j)
        lam[0][j] = 0.0;
    for (int j = 0; j < NP * NS * W; ++j)
        g[j] = 0.0;

    for (long long k = last;; --k) {
        int seeded = 0;
        for (int lane = 0; lane < W; ++lane)
            seeded |= target[lane] == k;
        if (seeded) {
            /* The outputs at t_k of the lanes whose target is k enter the sweep here. */
            for (int i = 0; i < 6; ++i)
                for (int lane = 0; lane < W; ++lane)
                    x[i * W + lane] = states[(row[lane] * 6 + i) * n_instants + k];
            for (int c = 0; c < NS; ++c)
                for (int i = 0; i < 6; ++i)
                    for (int lane = 0; lane < W; ++lane)
                        w[(i + 6 * c) * W + lane] = target[lane] == k ? seeds[(row[lane] * NS + c) * 6 + i] : 0.0;
            lanes_output_adjoint(x, r + 12 * fine, p, p_model, s, w, lam_out, g_step);
            for (int j = 0; j < 6 * NS * W; ++j)
                lam[current][j] += lam_out[j];
            for (int j = 0; j < NP * NS * W; ++j)
                g[j] += g_step[j];
        }
        if (k == 0)
            break;
        /* Interval k - 1 -> k: the sensitivity of x_k flows back through its steps to x_{k-1} and to the plant. */
        const long long n = substeps[k - 1];
        const double h = dt[0] / (double)n;
        fine -= n;
        for (int i = 0; i < 6; ++i)
            for (int lane = 0; lane < W; ++lane)
                inside[0][i * W + lane] = states[(row[lane] * 6 + i) * n_instants + k - 1];
        for (long long j = 0; j + 1 < n; ++j)
            lanes_step(inside[j], r + 12 * (fine + j), p, p_model, s, &h, p_model, inside[j + 1]);
        for (long long j = n - 1; j >= 0; --j) {
            lanes_step_adjoint(inside[j], r + 12 * (fine + j), p, p_model, s, &h, lam[current], lam[1 - current],
                               g_step);
            current = 1 - current;
            for (int i = 0; i < NP * NS * W; ++i)
                g[i] += g_step[i];
        }
    }
    for (long long lane = 0; lane < n_valid; ++lane)
        for (int c = 0; c < NS; ++c)
            for (int j = 0; j < NP; ++j)
                out_grad[(row[lane] * NS + c) * NP + j] = g[(j + NP * c) * W + lane];
    return 0;
}

/* The lane count, for the caller to check the library it loaded. */
int fivebar_lanes_width(void) { return W; }
