/* The observer's per-sample arithmetic in C: the compiled twin of MomentumObserver.step.
 *
 * Why: inside the FMU the numpy path spends ~20 us per sample on ~40 numpy calls on
 * 7-vectors, whose arithmetic is nothing. This file does the same arithmetic, in the
 * same order (observer.py is the reference; tests hold the two within 1e-10), so that a
 * step costs pinocchio's three calls plus two ctypes calls.
 *
 * One sample is two calls with pinocchio's calls in between (made from Python on the
 * arrays qf, qdf this kernel fills):
 *   cobs_pre   input sanity, measurement correction, friction estimate (compiled
 *              friction basis, model.CompiledFriction.one), prefilter (filters.LowPass,
 *              first-order hold, eq. 19)
 *   -- pinocchio: computeGeneralizedGravity (data.g), crba (data.M), computeCoriolisMatrix
 *      (data.C), all read through their data views --
 *   cobs_post  p = (M + diag(I_rotor)) qd, beta = tau - tau_f + C^T qd - G, the exact
 *              first-order-hold momentum update (observer.py, module docstring) or, with
 *              kalman set, the Kalman momentum observer's step (observer_kalman.py), residual,
 *              the rest bias (rest_bias.py: with rest_bias_time > 0 the flags see r - b), the flag
 *              logic of flags.FlagState (standstill widening only at rest, latching), contact link,
 *              FMU outputs.
 * Time (observer.MomentumObserver.time_check): a sample not later than the last one (or at a
 * time that is not finite) is a TIME_FAULT, an exact repeat (same time, same inputs) a SKIP;
 * after time went backwards, the next later sample returns RESTART (the caller resets the
 * observer keeping its latched flags, flags.FlagState.restart, and calls again). Inputs equal to
 * the last processed ones since stale_time or longer are STALE (MomentumObserver.stale_check).
 *
 * Build: cc -O2 -std=c99 -fPIC -shared -ffp-contract=off observer_kernel.c -lm
 * (no FMA contraction, no fast-math: the same roundings as numpy's.)
 */
#include "observer_kernel.h"

int cobs_abi(void) { return COBS_ABI; }
int cobs_sizeof(void) { return (int)sizeof(cobs_t); }

static int same_step(double h, double h_ref, int valid)
{
    return valid && fabs(h - h_ref) <= STEP_RTOL * h_ref;
}

/* tau_f = w_pos P + w_neg N, P, N: basis rows times coefficients, summed per branch. */
static void friction(const cobs_t *o, const double *q, const double *qd, double *tau_f)
{
    const int n = o->n, K = o->n_exp, rows = N_BASIS + K;
    double *ph = o->phi;
    for (int j = 0; j < n; j++) {
        if (!o->compensate) { tau_f[j] = 0.0; continue; }
        const double sq = sin(q[j]), cq = cos(q[j]);
        double s2 = sq * cq;
        s2 += s2;                                   /* sin 2q = 2 sin q cos q */
        double c2 = cq * cq;
        c2 -= sq * sq;                              /* cos 2q = cos^2 q - sin^2 q */
        const double qd2 = qd[j] * qd[j];
        double both[2];
        for (int b = 0; b < 2; b++) {
            double *p = ph + b * rows;
            p[0] = qd[j]; p[1] = 1.0; p[2] = sq; p[3] = cq; p[4] = s2; p[5] = c2;
            for (int k = 0; k < K; k++)
                p[N_BASIS + k] = exp(o->neg_d[(b * K + k) * n + j] * qd2);
            const double *L = o->L2 + b * rows * n;
            double s = L[j] * p[0];
            for (int k = 1; k < rows; k++)
                s += L[k * n + j] * p[k];
            both[b] = s;
        }
        /* branch weights max(+-sigma, 0), sigma = clip(qd/band, -1, 1) (friction.branch_weights) */
        double sg;
        if (o->band <= 0.0) {
            sg = qd[j] > 0.0 ? 1.0 : (qd[j] < 0.0 ? -1.0 : 0.0);
        } else {
            sg = qd[j] * (1.0 / o->band);
            sg = sg > -1.0 ? sg : -1.0;
            sg = sg < 1.0 ? sg : 1.0;
        }
        const double pos = both[0] * (sg > 0.0 ? sg : 0.0);
        const double neg = both[1] * (-sg > 0.0 ? -sg : 0.0);
        tau_f[j] = pos + neg;
    }
}

/* filters.LowPass.__call__ on u (3n), in place into y. */
static void lowpass(cobs_t *o, const double *u, double h)
{
    const int m = 3 * o->n;
    if (o->filter_tau == 0.0 || !o->filter_started) {
        memcpy(o->y, u, m * sizeof(double));
        memcpy(o->u_prev, u, m * sizeof(double));
        o->filter_started = 1;
        return;
    }
    if (!same_step(h, o->filter_h, o->filter_h > 0.0)) {
        const double a = (1.0 / o->filter_tau) * h;
        o->filter_e = exp(-a);
        o->filter_g = 1.0 + expm1(-a) / a;
        o->filter_h = h;
    }
    const double e = o->filter_e, g = o->filter_g, ce = 1.0 - e;
    for (int i = 0; i < m; i++) {
        o->y[i] = o->y[i] * e + (ce * o->u_prev[i] + g * (u[i] - o->u_prev[i]));
        o->u_prev[i] = u[i];
    }
}

/* the inputs equal (as numbers) those of the last processed sample */
static int same_inputs(const cobs_t *o)
{
    for (int i = 0; i < 3 * o->n; i++)
        if (o->in[i] != o->in_prev[i])
            return 0;
    return 1;
}

/* Input sanity, friction, prefilter for the sample of time t. No state changes on FAULT/SKIP/
 * STALE; on OK the filter has advanced and cobs_post must follow (the two are one step). */
int cobs_pre(cobs_t *o, double t)
{
    const int n = o->n;
    const double *in = o->in;
    for (int i = 0; i < 3 * n; i++)
        if (!(fabs(in[i]) <= o->in_limit[i]))      /* NaN lands here too */
            return COBS_FAULT;
    if (!isfinite(t))
        return COBS_TIME_FAULT;
    if (o->restart_pending) {
        if (t > o->restart_after)
            return COBS_RESTART;
        o->restart_after = t;
        return COBS_TIME_FAULT;
    }
    if (o->has_prev && !(t > o->t_prev)) {
        if (t == o->t_prev && memcmp(in, o->in_prev, 3 * n * sizeof(double)) == 0)
            return COBS_SKIP;
        if (t < o->t_prev) {
            o->restart_pending = 1;
            o->restart_after = t;
        }
        return COBS_TIME_FAULT;
    }
    const int same = o->has_prev && same_inputs(o);
    if (same && o->stale_time > 0.0 && t - o->changed_at >= o->stale_time - TIME_EPS)
        return COBS_STALE;
    if (!same)
        o->changed_at = t;
    memcpy(o->in_prev, in, 3 * n * sizeof(double));
    const double *q = in, *qd = in + n, *tau = in + 2 * n;
    double *u = o->u;
    o->h = o->has_prev ? t - o->t_prev : 0.0;
    o->t_cur = t;
    for (int j = 0; j < n; j++) {
        u[j] = q[j];
        u[n + j] = qd[j];
        u[2 * n + j] = o->measurement ? (tau[j] - o->offset[j]) / o->scale[j] : tau[j];
    }
    if (o->friction_on_raw) {
        friction(o, q, qd, o->tau_f);
        for (int j = 0; j < n; j++)
            u[2 * n + j] -= o->tau_f[j];
    }
    lowpass(o, u, o->h);
    memcpy(o->qfd, o->y, 2 * n * sizeof(double));
    if (o->friction_on_raw) {
        memcpy(o->net, o->y + 2 * n, n * sizeof(double));
    } else {
        friction(o, o->y, o->y + n, o->tau_f);
        for (int j = 0; j < n; j++)
            o->net[j] = o->y[2 * n + j] - o->tau_f[j];
    }
    return COBS_OK;
}

/* The outputs of the current state into the FMU's variable arrays. */
void cobs_outputs(cobs_t *o)
{
    const int n = o->n;
    uint8_t any = 0, ep = 0;
    for (int j = 0; j < n; j++) {
        o->out_r[j] = o->r[j];
        o->out_tau_f[j] = o->tau_f[j];
        o->out_col[j] = o->collision[j];
        o->out_con[j] = o->contact[j];
        o->out_episode[j] = o->episode[j];
        any |= o->collision[j];
        ep |= o->episode[j];
    }
    *o->out_col_any = any;
    *o->out_episode_any = ep;
    *o->out_con_any = o->contact_link > 0;
    *o->out_fault = 0;
    *o->out_link = o->contact_link;
    for (int i = 0; i < 3; i++)
        o->out_F[i] = o->force[i];
}

/* observer_kalman.kalman_step for joint j, in its order of operations. */
static void kalman_joint(cobs_t *o, int j, double h, double z, double beta)
{
    const double bm = (o->beta_prev[j] + beta) * 0.5;
    const double d = o->r_prime[j];
    const double p_m = o->p_hat[j] + h * (bm + d);
    const double sd2 = o->k_d[j];
    const double th = o->k_tau[j] * h;
    const double hc = h * o->P_dd[j];
    const double a = (o->P_pp[j] + h * ((o->P_pd[j] + o->P_pd[j]) + hc)) + (th * th + sd2 * h * h * h / 3.0);
    const double b = (o->P_pd[j] + hc) + sd2 * h * h * 0.5;
    const double c = o->P_dd[j] + sd2 * h;
    const double S = a + o->k_p[j] * o->k_p[j];
    const double k1 = a / S, k2 = b / S;
    const double nu = z - p_m;
    o->p_hat[j] = p_m + k1 * nu;
    o->r_prime[j] = d + k2 * nu;
    o->P_pp[j] = a - k1 * a;
    o->P_pd[j] = b - k1 * b;
    o->P_dd[j] = c - k2 * b;
}

/* Momentum update, residual, flags; returns the contact link (1-based, 0 = none). */
int64_t cobs_post(cobs_t *o)
{
    const int n = o->n;
    const double *qf = o->qfd, *qdf = o->qfd + n;
    const double *M = o->pin_M, *C = o->pin_C, *G = o->pin_g;
    const double h = o->h;
    const int update = o->has_prev;
    if (update && !o->kalman && !same_step(h, o->obs_h, o->obs_h > 0.0)) {
        for (int j = 0; j < n; j++) {
            const double a = o->K_r[j] * h;
            o->e[j] = exp(-a);
            o->g[j] = 1.0 + expm1(-a) / a;
            o->A[j] = (1.0 - o->e[j]) / h;
            o->B[j] = o->g[j] - (1.0 - o->e[j]);
        }
        o->obs_h = h;
    }
    int64_t link = 0;
    for (int j = 0; j < n; j++) {
        /* p_j = sum_i M[j, i] qd_i + I_j qd_j from M's upper triangle (all pinocchio fills);
         * (C^T qd)_j = sum_i C[i, j] qd_i, column j of C. Element (r, c) is at r + c n. */
        double p = 0.0, ctq = 0.0;
        if (o->pin_ctq) {                      /* the caller computed C^T qd (native FMU) */
            for (int i = 0; i < n; i++)
                p += (i >= j ? M[j + i * n] : M[i + j * n]) * qdf[i];
            ctq = o->pin_ctq[j];
        } else {
            for (int i = 0; i < n; i++) {
                p += (i >= j ? M[j + i * n] : M[i + j * n]) * qdf[i];
                ctq += C[i + j * n] * qdf[i];
            }
        }
        p += o->rotor[j] * qdf[j];
        const double beta = o->net[j] + (ctq - G[j]);
        const int biased = o->rest_bias_time > 0.0;
        if (!update && biased)                 /* rest bias: the arm taken at rest at its first sample */
            o->r_prime[j] = -beta;
        if (o->kalman) {
            if (update) {
                kalman_joint(o, j, h, p, beta);
            } else {                           /* KalmanState.start */
                o->p_hat[j] = p;
                o->P_pp[j] = o->k_p[j] * o->k_p[j];
                o->P_pd[j] = 0.0;
                o->P_dd[j] = 0.0;
            }
        } else if (update) {
            double rp = o->e[j] * o->r_prime[j];
            rp += o->A[j] * (p - o->p_prev[j]);
            rp += o->B[j] * o->beta_prev[j];
            rp -= o->g[j] * beta;
            o->r_prime[j] = rp;
        }
        o->p_prev[j] = p;
        o->beta_prev[j] = beta;
        const double r_raw = o->K[j] * o->r_prime[j];
        o->r[j] = r_raw;
        o->q_filtered[j] = qf[j];
        o->qd_filtered[j] = qdf[j];
        /* flags.FlagState.rest_ok: where the widening may apply (ok), where the joint holds a pose */
        const double t = o->t_cur;
        const int still = fabs(qdf[j]) < o->standstill_velocity;
        int ok, hold;
        if (o->has_command) {
            const int cmd_rest = fabs(o->cmd[n + j]) < o->standstill_velocity;   /* NaN: moving */
            o->stalled[j] = (uint8_t)((o->stalled[j] || (still && !cmd_rest)) && still);
            hold = still && !o->stalled[j] && cmd_rest;
            ok = hold && fabs(o->in[j] - o->cmd[j]) <= o->command_tolerance;
        } else {
            if (still && (!o->resting[j] || fabs(qf[j] - o->anchor[j]) > o->position_tolerance)) {
                o->anchor[j] = qf[j];
                o->rest_since[j] = t;
            }
            o->resting[j] = (uint8_t)still;
            hold = still;
            ok = still && t - o->rest_since[j] >= o->dwell - TIME_EPS;
        }
        /* rest_bias.RestBias.residual: the start, rest onsets (the flags of the sample before), r - b */
        if (biased) {
            const double L = o->rb_limit[j];
            const double clipped = r_raw < -L ? -L : (r_raw > L ? L : r_raw);
            if (!o->bias_started)
                o->bias[j] = clipped;
            else if (hold && !o->was_hold[j] && !o->held[j] && !o->episode[j])
                o->bias[j] = clipped;
            o->r[j] = r_raw - o->bias[j];
            if (o->out_bias)                   /* the level taken out of this sample's r */
                o->out_bias[j] = o->bias[j];
        }
        const double a = fabs(o->r[j]);
        double widen = 0.0;
        if (o->widen && ok) {
            double w = fabs(qdf[j]);
            w *= -1.0 / o->standstill_velocity;
            w += 1.0;
            widen = (w > 0.0 ? w : 0.0) * o->ssm[j];
        }
        o->widen_now[j] = widen;
        const int raw = a > o->th[j] + widen;
        o->contact[j] = a > o->cth[j] + widen;
        const int above = raw || a > o->cth[j];
        if (above && o->last_above[j] != INFINITY)      /* +inf: latched across a restart */
            o->last_above[j] = t;
        if (o->acknowledge) {
            o->held[j] = (uint8_t)raw;
            o->last_above[j] = above ? t : -INFINITY;
        } else {
            o->held[j] = (uint8_t)(raw || (o->held[j] && (above || t - o->last_above[j] < o->hold_time - TIME_EPS)));
        }
        /* contact episode: released at the (widened) threshold where the joint holds a pose */
        const int ep_above = raw || a > (hold ? o->th[j] : o->cth[j]) + widen;
        if (ep_above)
            o->episode_above[j] = t;
        o->episode[j] = (uint8_t)(raw || (o->episode[j] && (ep_above || t - o->episode_above[j] < o->release_time - TIME_EPS)));
        o->collision[j] = o->held[j];
        if (biased) {                          /* rest_bias.RestBias.update */
            if (hold && !o->episode[j]) {
                const double L = o->rb_limit[j];
                const double moved = o->bias[j] + (-expm1(-h / o->rest_bias_time)) * (r_raw - o->bias[j]);
                o->bias[j] = moved < -L ? -L : (moved > L ? L : moved);
            }
            o->was_hold[j] = (uint8_t)hold;
        }
        if (o->contact[j])
            link = j + 1;
    }
    o->has_prev = 1;
    if (o->rest_bias_time > 0.0)
        o->bias_started = 1;
    o->t_prev = o->t_cur;
    o->contact_link = link;
    if (!link || !o->has_force)
        o->force[0] = o->force[1] = o->force[2] = 0.0;
    cobs_outputs(o);
    return link;
}
