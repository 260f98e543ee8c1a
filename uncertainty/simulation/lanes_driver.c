/* Driver of the lane-vectorised roll-out (appended by uncertainty/simulation/lane_source.py to the generated kernels).
 *
 * Expects, defined above it: W (lanes), NP (parameters), NX (state: x, then any sensitivities),
 * NX0 (entries of NX taken from x0; the rest start at 0), NY (outputs), NY1 (outputs written to
 * out_y1; the others go to out_y2), ND (directions of the sensitivities, at least 1), and the kernels
 *   lanes_step(state, r3, p, p_model, s, dt, directions, state_next)   (dt: the step's size)
 *   lanes_output(state, r, p, p_model, s, directions, y)
 * which read and write lane-major arrays (entry j of lane l at [j * W + l]) for the lane-varying
 * state, p and results, and plain arrays for the inputs shared by all lanes.
 */

#define LANES_ALIGNED __attribute__((aligned(64)))

/* n RK4 steps of *h from x into out (x unchanged; scratch holds the states between), the reference of
 * step j at r + 12 j.  With n = 1 the one call the roll-out made before it took substeps. */
static void lanes_advance(const double *x, double *out, double *scratch, const double *r, long long n,
                          const double *h, const double *p, const double *p_model, const double *s,
                          const double *directions)
{
    const double *from = x;
    for (long long j = 0; j < n; ++j) {
        double *to = (n - 1 - j) % 2 == 0 ? out : scratch;  /* the last step writes out */
        lanes_step(from, r + 12 * j, p, p_model, s, h, directions, to);
        from = to;
    }
}

/* Lanes of the runs of rows[0..n_valid-1]; the other lanes repeat the last row and are not written.
 *
 * Output interval k (t_k to t_k + dt) takes substeps[k] >= 1 RK4 steps of dt / substeps[k]; with
 * F = substeps[0] + ... + substeps[n_steps - 1] steps in all, r is the 6 x (2 F + 1) reference,
 * column-major, at their stage times (t_0, t_0 + h_0/2, t_0 + h_0, ...): step i reads its three stage
 * columns, 18 contiguous numbers from column 2i, and the outputs at t_k read column 2 (substeps[0] +
 * ... + substeps[k - 1]).  plants is (n_rows, NP) row-major; out_states (may be NULL), out_y1 (may be
 * NULL) and out_y2 (NULL when NY == NY1) are row-major (n_rows, width, n_steps + 1) with width NX0, NY1
 * and (NY - NY1) / ND * n_columns: each output's time series is contiguous, as the analysis reads it.
 * The kernel's ND directions are columns first_column.. of the caller's n_columns: output j of
 * out_y2's (NY - NY1) / ND goes to its rows j * n_columns + first_column + (0..ND-1), so that
 * kernels of a few directions each fill one array of all of them.
 *
 * A probe of the local discretisation error when out_local is not NULL: r_half is then the reference
 * of twice the substeps in every interval (6 x (4 F + 1)), and out_local (n_rows, NX0, n_steps)
 * row-major receives, per interval, the state after 2 substeps[k] steps of half the size minus the
 * state after substeps[k] steps, both from the run's state at t_k (the run itself goes on with the
 * latter).
 * Returns 0, or 1 for invalid arguments.
 */
int fivebar_lanes_rollout(long long n_steps, long long n_valid, const long long *rows,
                          const double *x0, const double *r, const double *plants, const double *p_model,
                          const double *s, const double *dt, const double *directions,
                          double *out_states, double *out_y1, double *out_y2,
                          long long n_columns, long long first_column,
                          const long long *substeps, const double *r_half, double *out_local)
{
    double p[NP * W] LANES_ALIGNED;
    double state[2][NX * W] LANES_ALIGNED;
    double scratch[NX * W] LANES_ALIGNED;
    double probe[NX * W] LANES_ALIGNED;
    double y[NY * W] LANES_ALIGNED;
    long long row[W];
    const long long n_instants = n_steps + 1;
    const long long rows_y2 = (NY - NY1) / ND * n_columns;
    long long fine = 0;

    if (n_steps < 1 || n_valid < 1 || n_valid > W || (NY > NY1 && !out_y2) || !substeps)
        return 1;
    if (NY > NY1 && (first_column < 0 || first_column + ND > n_columns))
        return 1;
    if (out_local && !r_half)
        return 1;
    for (long long k = 0; k < n_steps; ++k)
        if (substeps[k] < 1)
            return 1;
    for (int lane = 0; lane < W; ++lane)
        row[lane] = rows[lane < n_valid ? lane : n_valid - 1];
    for (int j = 0; j < NP; ++j)
        for (int lane = 0; lane < W; ++lane)
            p[j * W + lane] = plants[row[lane] * NP + j];
    for (int j = 0; j < NX; ++j)
        for (int lane = 0; lane < W; ++lane)
            state[0][j * W + lane] = j < NX0 ? x0[j] : 0.0;

    for (long long k = 0;; ++k) {
        const double *x = state[k & 1];
        lanes_output(x, r + 12 * fine, p, p_model, s, directions, y);
        for (long long lane = 0; lane < n_valid; ++lane) {
            const long long at = row[lane];
            if (out_states)
                for (int j = 0; j < NX0; ++j)
                    out_states[(at * NX0 + j) * n_instants + k] = x[j * W + lane];
            if (out_y1)
                for (int j = 0; j < NY1; ++j)
                    out_y1[(at * NY1 + j) * n_instants + k] = y[j * W + lane];
            for (int j = NY1; j < NY; ++j) {
                const long long to = (j - NY1) / ND * n_columns + first_column + (j - NY1) % ND;
                out_y2[(at * rows_y2 + to) * n_instants + k] = y[j * W + lane];
            }
        }
        if (k == n_steps)
            break;
        const double h = dt[0] / (double)substeps[k];
        lanes_advance(x, state[(k + 1) & 1], scratch, r + 12 * fine, substeps[k], &h, p, p_model, s, directions);
        if (out_local) {
            const double h_half = dt[0] / (double)(2 * substeps[k]);
            lanes_advance(x, probe, scratch, r_half + 24 * fine, 2 * substeps[k], &h_half, p, p_model, s,
                          directions);
            for (long long lane = 0; lane < n_valid; ++lane)
                for (int j = 0; j < NX0; ++j)
                    out_local[(row[lane] * NX0 + j) * n_steps + k] =
                        probe[j * W + lane] - state[(k + 1) & 1][j * W + lane];
        }
        fine += substeps[k];
    }
    return 0;
}

/* The lane count, for the caller to check the library it loaded. */
int fivebar_lanes_width(void) { return W; }
