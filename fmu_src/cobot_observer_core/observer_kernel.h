/* The observer kernel's state and entry points (observer_kernel.c; mirrored by kernel._Cobs).
 * Shared with the native FMU's C layer (cobot_observer/native), which calls cobs_pre/cobs_post
 * around its generated model terms instead of pinocchio's. */
#ifndef COBS_OBSERVER_KERNEL_H
#define COBS_OBSERVER_KERNEL_H
#include <math.h>
#include <stdint.h>
#include <string.h>

#define COBS_ABI 6
#define N_BASIS 6            /* effects.BASIS: qd, 1, sin q, cos q, sin 2q, cos 2q */
#define STEP_RTOL 1e-9       /* filters.STEP_RTOL */
#define TIME_EPS 1e-9        /* flags.TIME_EPS */

/* TIME_FAULT: time not finite or not after the last sample's; STALE: q, qd, tau unchanged for stale_time */
enum { COBS_OK = 0, COBS_FAULT = 1, COBS_SKIP = 2, COBS_TIME_FAULT = 3, COBS_RESTART = 4, COBS_STALE = 5 };

typedef struct {
    int32_t abi, n, n_exp;
    int32_t compensate, friction_on_raw, measurement, widen, has_force, has_command, acknowledge;
    double band, filter_tau, standstill_velocity, position_tolerance, dwell, hold_time, command_tolerance;
    /* friction basis (CompiledFriction): L2[2][6 + n_exp][n], neg_d[2][n_exp][n] */
    const double *L2, *neg_d;
    const double *offset, *scale, *rotor;
    const double *K_r, *K, *th, *cth, *ssm;   /* ssm: the widening, capped by the friction model */
    const double *in_limit;          /* 3n */
    /* FMU I/O: in -> q, qd, tau (3n consecutive); cmd -> q_d, qd_d (2n, read if has_command) */
    const double *in, *cmd;
    double *out_r, *out_tau_f, *out_F;
    uint8_t *out_col, *out_col_any, *out_con, *out_con_any, *out_fault;
    int64_t *out_link;
    /* pinocchio data views, column-major n x n */
    const double *pin_g, *pin_M, *pin_C;
    /* work: qf (n) then qdf (n), passed to pinocchio; u (3n); basis (2 (6 + n_exp)); net (n) */
    double *qfd, *u, *phi, *net;
    /* state */
    int32_t has_prev, filter_started, restart_pending;
    int64_t contact_link;
    double t_prev, t_cur, h, filter_h, filter_e, filter_g, obs_h, restart_after;
    double *y, *u_prev;                        /* filter, 3n */
    double *p_prev, *beta_prev, *r_prime, *r, *tau_f, *q_filtered, *qd_filtered;
    double *e, *g, *A, *B;                     /* momentum update coefficients for obs_h */
    uint8_t *collision, *contact;
    double *force;                             /* 3: F_hat, filled from Python in contact */
    double *in_prev;                           /* 3n: inputs of the last processed sample */
    uint8_t *resting, *held, *stalled;         /* flags.FlagState */
    double *anchor, *rest_since, *last_above, *widen_now;
    /* optional (ABI 3): C(q, qd)^T qd (n) computed by the caller; when set, pin_C is not read */
    const double *pin_ctq;
    /* ABI 4: observer type (0 momentum, 1 Kalman, observer_kalman.py); the Kalman settings
     * sigma_tau, sigma_p, q_d (n each) and state (n each; r_prime holds d_hat) */
    const double *k_tau, *k_p, *k_d;
    double *p_hat, *P_pp, *P_pd, *P_dd;
    int32_t kalman;
    /* ABI 5: stale-input watchdog (stale_time, 0 = off; changed_at: first sample of the current
     * identical inputs) and contact episodes (flags.py: release_time, per-joint state, outputs) */
    double stale_time, release_time, changed_at;
    uint8_t *episode;
    double *episode_above;
    uint8_t *out_episode, *out_episode_any;
    /* ABI 6: rest bias (rest_bias.py): rest_bias_time (0 = off), limit (n), state: bias (n, the level
     * taken out of r), was_hold (n), bias_started; out_bias (n) the level taken out of this sample's r */
    double rest_bias_time;
    int32_t bias_started;
    const double *rb_limit;
    double *bias;
    uint8_t *was_hold;
    double *out_bias;
} cobs_t;

int cobs_abi(void);
int cobs_sizeof(void);
int cobs_pre(cobs_t *o, double t);
int64_t cobs_post(cobs_t *o);
void cobs_outputs(cobs_t *o);

#endif
