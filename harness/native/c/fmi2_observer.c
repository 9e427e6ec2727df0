/* FMI 2.0 co-simulation layer of the native CollisionObserver FMU (no Python, libc + libm only).
 *
 * The behaviour is that of the pythonfmu FMU (cobot_observer_core/observer_fmu.py, ObserverFmu,
 * with its compiled step kernel.CompiledStep): the same variables and value references
 * (cobs_model.h, generated from ObserverFmu), the same observer kernel (observer_kernel.c), and
 * G, M, C^T qd from the generated model (cobs_model.c, cobs_dynamics.c) in place of pinocchio's.
 *
 *   fail-safe     whenever the observer cannot vouch for its residual, `fault` and every collision
 *                 flag are asserted until it can again: before the first processed sample, for a
 *                 refused step, bad inputs, time that is not finite or does not advance, stale inputs
 *   doStep(t, h)  processes the input sample of time t; the outputs are that sample's residual.
 *                 h <= 0, not initialised, an unusable parameter: fmi2Error, the state unchanged,
 *                 outputs fail-safe. Bad inputs (NaN, Inf, absurd), time that is not finite or does
 *                 not advance, inputs unchanged for stale_input_time: fmi2OK with the outputs
 *                 fail-safe and the state held (one warning per fault episode); an exact repeat is
 *                 skipped; after time went backwards the observer restarts at the next later sample
 *                 (flags latched then stay until acknowledged). contact_episode[i]: the non-latching
 *                 contact episodes (flags.py). rest_bias_time > 0: the rest bias (rest_bias.py), the
 *                 flags see r - rest_bias (kept across a restart).
 *   observer      observer_type 0: first-order momentum observer, 1: Kalman momentum observer
 *                 (observer_kalman.py) with its kalman_* settings; both in observer_kernel.c
 *   parameters    fixed ones (K_r, K, filter_tau, compiled_kernel, command_inputs, observer_type,
 *                 kalman_*, rest_bias_*) set after
 *                 initialisation are refused: fmi2Error, the value in use stays. Invalid values fail
 *                 fmi2ExitInitializationMode with fmi2Error and a message naming the parameter (the
 *                 instance stays usable); an invalid value of a tunable one set later is refused at
 *                 once (fmi2Error, the value in use stays). After fmi2Terminate every set is refused.
 *   state         fmi2Get/SetFMUstate, fmi2Serialize/DeSerializeFMUstate hold the whole state
 *                 (variables, observer, filter, flags, the mode); restoring re-derives the model's
 *                 constants and the parameters in use from the state's variable values. Serialized
 *                 bytes carry the joint count, the GUID and a checksum; bytes that do not match are
 *                 refused (fmi2Error). fmi2Reset returns to the instantiated state.
 * Each instance owns all of its memory: any number of instances per process.
 *
 * Compiled with -DCOBS_TRIVIAL it is the benchmark's floor: the same interface, a doStep that does
 * nothing.
 */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "observer_kernel.h"
#include "cobs_native.h"
#include "cobs_model.h"

#define N COBS_N
#define NV COBS_NVARS
#define NBASIS (6 + COBS_N_EXP)
#define STATE_MAGIC 0x53424f43u      /* "COBS" */
#define STATE_VERSION 4u           /* 3: episodes, stale watchdog, the mode, a checksum; 4: rest bias */

#if COBS_N > COBS_NMAX
#error "more joints than COBS_NMAX"
#endif

enum { MODE_INSTANTIATED, MODE_INIT, MODE_STEP, MODE_TERMINATED };

/* everything an FMU state holds (fmi2GetFMUstate copies it whole) */
typedef struct {
    double reals[NV];
    uint8_t bools[NV];
    int64_t ints[NV];
    double K_r[N], K[N], th[N], cth[N], ssm[N];
    double qfd[2 * N], u[3 * N], phi[2 * NBASIS], net[N];
    double y[3 * N], u_prev[3 * N];
    double p_prev[N], beta_prev[N], r_prime[N], r[N], tau_f[N], q_filtered[N], qd_filtered[N];
    double e[N], g[N], A[N], B[N];
    double k_tau[N], k_p[N], k_d[N], p_hat[N], P_pp[N], P_pd[N], P_dd[N];
    uint8_t collision[N], contact[N], resting[N], held[N], stalled[N];
    double force[3], in_prev[3 * N];
    double anchor[N], rest_since[N], last_above[N], widen_now[N];
    double G[N], M[N * N], ctq[N];
    uint8_t episode[N];
    double episode_above[N];
    double rb_limit[N], bias[N];     /* rest bias: its limit in use, its level */
    uint8_t was_hold[N];
    double filter_tau;               /* the prefilter's time constant in use */
    double last_time;                /* t + h of the last completed doStep (fmi2LastSuccessfulTime) */
    int32_t mode, faulted, dirty;
    cobs_t k;                        /* scalars; its constants and pointers are re-derived after a copy */
} state_t;

typedef struct {
    state_t s;
    cobs_kin_t kin;
    int logging_on;
    char *name;
    fmi2CallbackFunctions cb;
} inst_t;

typedef struct {
    uint32_t magic, version, size, n;
    char guid[64];
    uint64_t checksum;               /* FNV-1a over the state's bytes */
} state_header_t;

#define INITIALIZED(o) ((o)->s.mode == MODE_STEP || (o)->s.mode == MODE_TERMINATED)

/* -- logging --------------------------------------------------------------------------------- */
static void logf_(inst_t *o, fmi2Status status, const char *fmt, ...)
{
    if (!o->cb.logger || (status == fmi2OK && !o->logging_on))
        return;
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    static const char *cats[] = {"logAll", "logStatusWarning", "logStatusDiscard", "logStatusError",
                                 "logStatusFatal", "logAll"};
    /* an FMI logger treats the message as a printf format: escape '%' */
    char esc[2 * sizeof msg];
    size_t j = 0;
    for (size_t i = 0; msg[i] && j < sizeof esc - 2; i++) {
        if (msg[i] == '%')
            esc[j++] = '%';
        esc[j++] = msg[i];
    }
    esc[j] = 0;
    o->cb.logger(o->cb.componentEnvironment, o->name, status,
                 cats[(unsigned)status <= (unsigned)fmi2Pending ? status : 0], esc);
}

/* -- the kernel's arrays and constants --------------------------------------------------------- */
static void bind(inst_t *o)
{
    state_t *s = &o->s;
    cobs_t *k = &s->k;
    k->L2 = COBS_L2; k->neg_d = COBS_NEG_D;
    k->offset = COBS_OFFSET; k->scale = COBS_SCALE; k->rotor = COBS_ROTOR;
    k->K_r = s->K_r; k->K = s->K; k->th = s->th; k->cth = s->cth; k->ssm = s->ssm;
    k->in_limit = COBS_IN_LIMIT;
    k->in = s->reals + VR_Q;
    k->cmd = s->reals + VR_Q_D;
    k->out_r = s->reals + VR_R;
    k->out_tau_f = s->reals + VR_TAU_F;
    k->out_F = s->reals + VR_F_EST;
    k->out_col = s->bools + VR_COLLISION;
    k->out_col_any = s->bools + VR_COLLISION_ANY;
    k->out_con = s->bools + VR_CONTACT;
    k->out_con_any = s->bools + VR_CONTACT_ANY;
    k->out_fault = s->bools + VR_FAULT;
    k->out_link = s->ints + VR_CONTACT_LINK;
    k->pin_g = s->G; k->pin_M = s->M; k->pin_C = s->M; k->pin_ctq = s->ctq;
    k->qfd = s->qfd; k->u = s->u; k->phi = s->phi; k->net = s->net;
    k->y = s->y; k->u_prev = s->u_prev;
    k->p_prev = s->p_prev; k->beta_prev = s->beta_prev; k->r_prime = s->r_prime; k->r = s->r;
    k->tau_f = s->tau_f; k->q_filtered = s->q_filtered; k->qd_filtered = s->qd_filtered;
    k->e = s->e; k->g = s->g; k->A = s->A; k->B = s->B;
    k->k_tau = s->k_tau; k->k_p = s->k_p; k->k_d = s->k_d;
    k->p_hat = s->p_hat; k->P_pp = s->P_pp; k->P_pd = s->P_pd; k->P_dd = s->P_dd;
    k->collision = s->collision; k->contact = s->contact;
    k->force = s->force; k->in_prev = s->in_prev;
    k->resting = s->resting; k->held = s->held; k->stalled = s->stalled;
    k->anchor = s->anchor; k->rest_since = s->rest_since; k->last_above = s->last_above;
    k->widen_now = s->widen_now;
    k->episode = s->episode; k->episode_above = s->episode_above;
    k->out_episode = s->bools + VR_CONTACT_EPISODE;
    k->out_episode_any = s->bools + VR_CONTACT_EPISODE_ANY;
    k->rb_limit = s->rb_limit; k->bias = s->bias; k->was_hold = s->was_hold;
    k->out_bias = s->reals + VR_REST_BIAS;
}

/* the model's constants in the kernel (never taken from a state's bytes) */
static void constants(cobs_t *k)
{
    k->abi = COBS_ABI; k->n = N; k->n_exp = COBS_N_EXP;
    k->friction_on_raw = COBS_FRICTION_ON_RAW;
    k->measurement = COBS_MEASUREMENT;
    k->has_force = COBS_HAS_FORCE;
    k->band = COBS_BAND;
    k->standstill_velocity = COBS_STANDSTILL_VELOCITY;
}

/* fault and every collision flag asserted: the observer cannot vouch for its residual */
static void fail_safe_outputs(state_t *s)
{
    for (int j = 0; j < N; j++)
        s->bools[VR_COLLISION + j] = 1;
    s->bools[VR_COLLISION_ANY] = 1;
    s->bools[VR_FAULT] = 1;
}

/* filters.LowPass.reset */
static void filter_reset(state_t *s)
{
    memset(s->y, 0, sizeof s->y);
    memset(s->u_prev, 0, sizeof s->u_prev);
    s->k.filter_started = 0;
    s->k.filter_h = 0.0;
    s->k.filter_e = s->k.filter_g = 0.0;
}

/* MomentumObserver.reset (+ CompiledStep.from_observer): the observer's state, not its settings;
 * keep_latch: the restart after time went backwards, latched flags stay until acknowledged
 * (flags.FlagState.restart) */
static void observer_reset(state_t *s, int keep_latch)
{
    cobs_t *k = &s->k;
    uint8_t held[N];
    memcpy(held, s->held, sizeof held);
    filter_reset(s);
    k->has_prev = 0; k->t_prev = 0.0; k->t_cur = 0.0; k->h = 0.0;
    k->restart_pending = 0; k->restart_after = 0.0;
    k->contact_link = 0;
    k->obs_h = 0.0;
#define Z(a) memset(s->a, 0, sizeof s->a)
    Z(p_prev); Z(beta_prev); Z(r_prime); Z(r); Z(tau_f); Z(q_filtered); Z(qd_filtered);
    Z(e); Z(g); Z(A); Z(B); Z(collision); Z(contact); Z(resting); Z(held); Z(stalled);
    Z(force); Z(in_prev); Z(anchor); Z(rest_since); Z(widen_now);
    Z(p_hat); Z(P_pp); Z(P_pd); Z(P_dd); Z(episode);
    if (!keep_latch) {                       /* rest_bias.RestBias.restart keeps the level */
        Z(bias);
        k->bias_started = 0;
    }
#undef Z
    memset(s->was_hold, 1, sizeof s->was_hold);
    k->changed_at = 0.0;
    for (int j = 0; j < N; j++) {
        s->held[j] = keep_latch ? held[j] : 0;
        s->collision[j] = s->held[j];
        s->last_above[j] = s->held[j] ? INFINITY : -INFINITY;
        s->episode_above[j] = -INFINITY;
    }
}

/* a freshly instantiated FMU: start values, the model's settings, a fresh observer */
static void instance_reset(inst_t *o)
{
    state_t *s = &o->s;
    memset(s, 0, sizeof *s);
    for (int i = 0; i < NV; i++) {
        s->reals[i] = COBS_START_REAL[i];
        s->bools[i] = COBS_START_BOOL[i];
        s->ints[i] = COBS_START_INT[i];
    }
    cobs_t *k = &s->k;
    constants(k);
    s->filter_tau = s->reals[VR_FILTER_TAU];
    k->filter_tau = s->filter_tau;
    bind(o);
    observer_reset(s, 0);
    fail_safe_outputs(s);                    /* nothing processed yet */
    s->faulted = 0;
    s->dirty = 1;
    s->mode = MODE_INSTANTIATED;
}

/* -- parameters (ObserverFmu._apply_parameters + CompiledStep.load_settings) -------------------- */
/* why v is not a valid value of variable vr (NULL: it is); ObserverFmu's PARAMETER_RULES */
static const char *value_problem(fmi2ValueReference vr, double v)
{
    switch (COBS_VAR_RULE[vr]) {
    case 1: return isfinite(v) && v >= 0.0 ? NULL : "must be >= 0";
    case 2: return isfinite(v) && v > 0.0 ? NULL : "must be > 0";
    case 3: return v == 0.0 || v == 1.0 ? NULL : "0 = momentum, 1 = kalman";
    default: return NULL;
    }
}

static double value_of(const state_t *s, int vr)
{
    return COBS_VAR_KIND[vr] == 'i' ? (double)s->ints[vr] : COBS_VAR_KIND[vr] == 'r' ? s->reals[vr] : 0.0;
}

/* the first invalid parameter, logged; 0 if all are valid */
static int check_parameters(inst_t *o)
{
    for (int vr = 0; vr < NV; vr++) {
        const double v = value_of(&o->s, vr);
        const char *why = value_problem((fmi2ValueReference)vr, v);
        if (why) {
            logf_(o, fmi2Error, "parameter %s = %.17g is invalid (%s)", COBS_VAR_NAME[vr], v, why);
            return 1;
        }
    }
    return 0;
}

static int apply_parameters(inst_t *o, int initial)
{
    state_t *s = &o->s;
    cobs_t *k = &s->k;
    const double *R = s->reals;
    if (check_parameters(o))
        return 1;
    const int64_t otype = s->ints[VR_OBSERVER_TYPE];
    const double ftau = R[VR_FILTER_TAU];
    if (initial) {
        if (memcmp(s->K_r, R + VR_K_R, sizeof s->K_r) != 0)
            k->obs_h = 0.0;                  /* coefficients of the old gain: recompute */
        memcpy(s->K_r, R + VR_K_R, sizeof s->K_r);
        memcpy(s->K, R + VR_K, sizeof s->K);
        memcpy(s->k_tau, R + VR_KALMAN_TORQUE_NOISE, sizeof s->k_tau);
        memcpy(s->k_p, R + VR_KALMAN_MOMENTUM_NOISE, sizeof s->k_p);
        memcpy(s->k_d, R + VR_KALMAN_DISTURBANCE_INTENSITY, sizeof s->k_d);
        k->kalman = (int32_t)otype;
        k->rest_bias_time = R[VR_REST_BIAS_TIME];
        memcpy(s->rb_limit, R + VR_REST_BIAS_LIMIT, sizeof s->rb_limit);
        if (ftau != s->filter_tau) {         /* MomentumObserver.set_filter_tau: a new filter */
            s->filter_tau = ftau;
            filter_reset(s);
        }
    }
    if (k->filter_tau != s->filter_tau) {
        k->filter_h = 0.0;
        k->filter_tau = s->filter_tau;
    }
    memcpy(s->th, R + VR_THRESHOLD, sizeof s->th);
    memcpy(s->cth, R + VR_CONTACT_THRESHOLD, sizeof s->cth);
    k->position_tolerance = R[VR_STANDSTILL_POSITION_TOLERANCE];
    k->command_tolerance = R[VR_STANDSTILL_COMMAND_TOLERANCE];
    k->dwell = R[VR_STANDSTILL_DWELL];
    k->hold_time = R[VR_HOLD_TIME];
    k->stale_time = R[VR_STALE_INPUT_TIME];
    k->release_time = R[VR_CONTACT_RELEASE_TIME];
    int any = 0;
    for (int j = 0; j < N; j++) {            /* the widening never exceeds the static friction */
        const double m = R[VR_STANDSTILL_MARGIN + j];
        s->ssm[j] = m < COBS_STATIC_LEVEL[j] ? m : COBS_STATIC_LEVEL[j];
        any |= s->ssm[j] != 0.0;
    }
    k->widen = COBS_STANDSTILL_VELOCITY > 0.0 && any;
    k->compensate = s->bools[VR_FRICTION_COMPENSATION];
    s->dirty = 0;
    return 0;
}

/* -- the step ------------------------------------------------------------------------------------ */
/* ObserverFmu._check: the first bad input, named */
static void input_problem(inst_t *o, char *buf, size_t size)
{
    static const char *base[3] = {"q", "qd", "tau"};
    const double *in = o->s.reals + VR_Q;
    for (int i = 0; i < 3 * N; i++) {
        const double v = in[i], lim = COBS_IN_LIMIT[i];
        if (!isfinite(v)) {
            snprintf(buf, size, "input %s[%d] = %g", base[i / N], i % N + 1, v);
            return;
        }
        if (fabs(v) > lim) {
            snprintf(buf, size, "input %s[%d] = %.17g is absurd (|%s| > %g)", base[i / N], i % N + 1, v,
                     base[i / N], lim);
            return;
        }
    }
    snprintf(buf, size, "input rejected");
}

static fmi2Status fault(inst_t *o, double t, const char *problem)
{
    state_t *s = &o->s;
    if (!s->faulted)
        logf_(o, fmi2Warning, "t=%.17g: fault, %s; outputs fail-safe (collision asserted)", t, problem);
    s->faulted = 1;
    fail_safe_outputs(s);
    return fmi2OK;
}

/* a step that is not taken: fmi2Error, the state unchanged, the outputs fail-safe */
static fmi2Status refused(inst_t *o, double t, const char *problem)
{
    logf_(o, fmi2Error, "t=%.17g: %s; outputs fail-safe (fault, collision asserted)", t, problem);
    o->s.faulted = 1;
    fail_safe_outputs(&o->s);
    return fmi2Error;
}

static fmi2Status do_step(inst_t *o, double t, double h)
{
    state_t *s = &o->s;
    cobs_t *k = &s->k;
    if (!(h > 0.0)) {
        char why[128];
        snprintf(why, sizeof why, "doStep: communication step size must be > 0, got %.17g", h);
        return refused(o, t, why);
    }
    if (s->dirty && apply_parameters(o, 0))
        return refused(o, t, "doStep: a parameter is invalid (see the message before)");
    k->has_command = s->bools[VR_COMMAND_INPUTS];
    k->acknowledge = s->bools[VR_ACKNOWLEDGE];
    int status = cobs_pre(k, t);
    if (status == COBS_RESTART) {            /* time went backwards before: start afresh here */
        observer_reset(s, 1);
        status = cobs_pre(k, t);
    }
    if (status == COBS_FAULT) {
        char why[256];
        input_problem(o, why, sizeof why);
        s->last_time = t + h;
        return fault(o, t, why);
    }
    if (status == COBS_TIME_FAULT) {
        char why[256];
        if (!isfinite(t))
            snprintf(why, sizeof why, "communication point %g is not finite", t);
        else
            snprintf(why, sizeof why, "time %.17g s does not advance past the last sample's %.17g s "
                     "(or went backwards before)", t, k->t_prev);
        s->last_time = t + h;
        return fault(o, t, why);
    }
    if (status == COBS_STALE) {
        char why[256];
        snprintf(why, sizeof why, "stale inputs: q, qd, tau unchanged since t=%.6g s (%.3g s >= "
                 "stale_input_time %g s; a frozen sensor or master?)", k->changed_at, t - k->changed_at,
                 k->stale_time);
        s->last_time = t + h;
        return fault(o, t, why);
    }
    if (status == COBS_OK) {
        const double *qf = s->qfd, *qdf = s->qfd + N;
        cobs_kinematics(&COBS_DYN, qf, &o->kin);
        cobs_terms(&COBS_DYN, &o->kin, qdf, s->G, s->M, s->ctq);
        const int64_t link = cobs_post(k);
        if (link && COBS_HAS_FORCE) {
            double tau_ext[N];
            for (int j = 0; j < N; j++)
                tau_ext[j] = s->r[j] / s->K[j];
            cobs_force_estimate(&COBS_DYN, &o->kin, tau_ext, (int)link, s->force);
            memcpy(s->reals + VR_F_EST, s->force, sizeof s->force);
        }
    }
    if (s->faulted) {
        logf_(o, fmi2OK, "t=%.17g: inputs sane again, fault cleared", t);
        s->faulted = 0;
        if (status == COBS_SKIP)
            cobs_outputs(k);
    }
    s->last_time = t + h;
    return fmi2OK;
}

/* -- FMI 2.0 ------------------------------------------------------------------------------------- */
#define INST(c) inst_t *o = (inst_t *)(c); if (!o) return fmi2Error

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    INST(c);
    (void)nCategories; (void)categories;
    o->logging_on = loggingOn != 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    (void)fmuResourceLocation; (void)visible;
    if (!functions || !functions->logger)
        return NULL;
    const char *name = instanceName ? instanceName : "";
    if (fmuType != fmi2CoSimulation) {
        functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                          "this FMU supports co-simulation only");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, COBS_GUID) != 0) {
        functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                          "wrong GUID %s, expected %s", fmuGUID ? fmuGUID : "(null)", COBS_GUID);
        return NULL;
    }
    inst_t *o = (inst_t *)calloc(1, sizeof *o);
    if (!o)
        return NULL;
    o->name = (char *)malloc(strlen(name) + 1);
    if (!o->name) {
        free(o);
        return NULL;
    }
    strcpy(o->name, name);
    o->cb = *functions;
    o->logging_on = loggingOn != 0;
    instance_reset(o);
    logf_(o, fmi2OK, "native observer FMU %s: %s", COBS_MODEL_IDENTIFIER, COBS_MODEL_SUMMARY);
    return o;
}

void fmi2FreeInstance(fmi2Component c)
{
    inst_t *o = (inst_t *)c;
    if (!o)
        return;
    free(o->name);
    free(o);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    INST(c);
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (o->s.mode != MODE_INSTANTIATED) {
        logf_(o, fmi2Error, "fmi2SetupExperiment: not in the instantiated state");
        return fmi2Error;
    }
    o->s.last_time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    INST(c);
    if (o->s.mode != MODE_INSTANTIATED) {
        logf_(o, fmi2Error, "fmi2EnterInitializationMode: not in the instantiated state");
        return fmi2Error;
    }
    o->s.mode = MODE_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    INST(c);
    if (o->s.mode != MODE_INIT) {
        logf_(o, fmi2Error, "fmi2ExitInitializationMode: not in initialization mode");
        return fmi2Error;
    }
    if (apply_parameters(o, 1))
        return fmi2Error;                    /* still in initialization mode: fix and retry */
    o->s.mode = MODE_STEP;
#ifdef COBS_TRIVIAL
    logf_(o, fmi2OK, "observer step: none (trivial FMU, the benchmark's floor)");
#else
    if (!o->s.bools[VR_COMPILED_KERNEL])
        logf_(o, fmi2Warning, "compiled_kernel = false: the native FMU has no numpy step; it runs its "
              "compiled step (the same outputs)");
    logf_(o, fmi2OK, "observer step: native (observer_kernel.c, generated model terms)");
#endif
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    INST(c);
    o->s.mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    INST(c);
    instance_reset(o);
    return fmi2OK;
}

/* vr (nvr of them) all variables of this kind, and value non-NULL when there are any */
static int check_vrs(inst_t *o, const fmi2ValueReference vr[], size_t nvr, const void *value, char kind,
                     const char *what)
{
    if (nvr && (!vr || !value)) {
        logf_(o, fmi2Error, "%s: %s is NULL", what, !vr ? "the value reference array" : "the value array");
        return 1;
    }
    for (size_t i = 0; i < nvr; i++)
        if (vr[i] >= NV || COBS_VAR_KIND[vr[i]] != kind) {
            logf_(o, fmi2Error, "%s: value reference %u is not a variable of this type", what,
                  (unsigned)vr[i]);
            return 1;
        }
    return 0;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    INST(c);
    if (check_vrs(o, vr, nvr, value, 'r', "fmi2GetReal"))
        return fmi2Error;
    for (size_t i = 0; i < nvr; i++)
        value[i] = o->s.reals[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    INST(c);
    if (check_vrs(o, vr, nvr, value, 'i', "fmi2GetInteger"))
        return fmi2Error;
    for (size_t i = 0; i < nvr; i++)
        value[i] = (fmi2Integer)o->s.ints[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    INST(c);
    if (check_vrs(o, vr, nvr, value, 'b', "fmi2GetBoolean"))
        return fmi2Error;
    for (size_t i = 0; i < nvr; i++)
        value[i] = o->s.bools[vr[i]] ? fmi2True : fmi2False;
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    INST(c);
    return check_vrs(o, vr, nvr, value, 's', "fmi2GetString") ? fmi2Error : fmi2OK;
}

/* which of these values may be set now (ok[i]): inputs always, parameters (fixed ones only before
 * the end of initialisation, tunable ones only with a valid value after it), nothing after
 * fmi2Terminate; refused ones are named in error messages. `values` (or NULL: Booleans) are the
 * new values as doubles, for the validity check. Returns whether any was refused. */
static int settable(inst_t *o, const fmi2ValueReference vr[], size_t nvr, const double *values, uint8_t *ok)
{
    if (o->s.mode == MODE_TERMINATED) {
        logf_(o, fmi2Error, "set after fmi2Terminate: the FMU is terminated; value(s) not set");
        memset(ok, 0, nvr);
        return nvr > 0;
    }
    char names[512];
    int len = 0, refused_fixed = 0, refused = 0, invalid = 0;
    names[0] = 0;
    for (size_t i = 0; i < nvr; i++) {
        const fmi2ValueReference v = vr[i];
        const char caus = COBS_VAR_CAUSALITY[v];
        ok[i] = (uint8_t)(caus != 'o' && !(INITIALIZED(o) && COBS_VAR_FIXED[v]));
        if (!ok[i]) {
            if (caus == 'o')
                refused = 1;
            else
                refused_fixed = 1;
            if (len < (int)sizeof names - 64)
                len += snprintf(names + len, sizeof names - len, "%s%s", len ? ", " : "", COBS_VAR_NAME[v]);
            continue;
        }
        const char *why = INITIALIZED(o) && caus == 'p' && values ? value_problem(v, values[i]) : NULL;
        if (why) {
            ok[i] = 0;
            invalid = 1;
            logf_(o, fmi2Error, "parameter %s = %.17g is invalid (%s); value not set (still the one in use)",
                  COBS_VAR_NAME[v], values[i], why);
        }
    }
    if (refused_fixed && !refused)
        logf_(o, fmi2Error, "parameter(s) %s are fixed: they cannot change after initialisation; value not "
              "set (still the one in use)", names);
    else if (refused)
        logf_(o, fmi2Error, "%s: outputs or fixed parameters after initialisation cannot be set; value "
              "not set", names);
    return refused_fixed || refused || invalid;
}

/* Set the settable values among vr (Reals from `reals`, Booleans from `bools` or Integers from
 * `ints`), in chunks of the `ok` buffer; refused ones are logged by settable(). A parameter change
 * marks the settings dirty (the acknowledge input is read per step and does not). */
static fmi2Status set_values(inst_t *o, const fmi2ValueReference vr[], size_t nvr, const fmi2Real *reals,
                             const fmi2Boolean *bools, const fmi2Integer *ints)
{
    uint8_t ok[64];
    double as_double[64];
    int refused = 0;
    for (size_t i0 = 0; i0 < nvr; i0 += sizeof ok) {
        const size_t m = nvr - i0 < sizeof ok ? nvr - i0 : sizeof ok;
        for (size_t k = 0; k < m; k++)
            as_double[k] = reals ? reals[i0 + k] : ints ? (double)ints[i0 + k] : 0.0;
        refused |= settable(o, vr + i0, m, bools ? NULL : as_double, ok);
        for (size_t k = 0; k < m; k++) {
            const fmi2ValueReference v = vr[i0 + k];
            if (!ok[k])
                continue;
            if (reals)
                o->s.reals[v] = reals[i0 + k];
            else if (ints)
                o->s.ints[v] = ints[i0 + k];
            else
                o->s.bools[v] = bools[i0 + k] != fmi2False;
            if (COBS_VAR_CAUSALITY[v] == 'p')
                o->s.dirty = 1;
        }
    }
    return refused ? fmi2Error : fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    INST(c);
    /* the common case first: the inputs q, qd, tau in order, every step of most masters */
    if (nvr == 3 * N && vr && value && vr[0] == VR_Q && vr[nvr - 1] == VR_Q + 3 * N - 1
        && o->s.mode != MODE_TERMINATED) {
        size_t i = 0;
        while (i < nvr && vr[i] == VR_Q + i)
            i++;
        if (i == nvr) {
            memcpy(o->s.reals + VR_Q, value, 3 * N * sizeof(double));
            return fmi2OK;
        }
    }
    if (check_vrs(o, vr, nvr, value, 'r', "fmi2SetReal"))
        return fmi2Error;
    return set_values(o, vr, nvr, value, NULL, NULL);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    INST(c);
    if (check_vrs(o, vr, nvr, value, 'i', "fmi2SetInteger"))
        return fmi2Error;
    return set_values(o, vr, nvr, NULL, NULL, value);   /* observer_type; contact_link is refused */
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    INST(c);
    if (check_vrs(o, vr, nvr, value, 'b', "fmi2SetBoolean"))
        return fmi2Error;
    return set_values(o, vr, nvr, NULL, value, NULL);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    INST(c);
    return check_vrs(o, vr, nvr, value, 's', "fmi2SetString") ? fmi2Error : fmi2OK;
}

/* -- state ------------------------------------------------------------------------------------- */
/* FNV-1a, 64 bit: the serialized state's checksum */
static uint64_t fnv1a(const uint8_t *p, size_t size)
{
    uint64_t h = 1469598103934665603ull;
    for (size_t i = 0; i < size; i++) {
        h ^= p[i];
        h *= 1099511628211ull;
    }
    return h;
}

/* Take over a state (from fmi2GetFMUstate or deserialised): the model's constants and every
 * pointer re-derived, the mode restored, and for an initialised state the parameters in use
 * re-derived from its variable values. A state that does not fit leaves the instance as it was. */
static fmi2Status restore_state(inst_t *o, const state_t *st, const char *what)
{
    if (st->mode < MODE_INSTANTIATED || st->mode > MODE_TERMINATED) {
        logf_(o, fmi2Error, "%s: not a state of this FMU (mode %d)", what, (int)st->mode);
        return fmi2Error;
    }
    state_t *before = (state_t *)malloc(sizeof *before);
    if (!before) {
        logf_(o, fmi2Error, "%s: out of memory", what);
        return fmi2Error;
    }
    *before = o->s;
    o->s = *st;
    constants(&o->s.k);
    bind(o);
    if (INITIALIZED(o) && apply_parameters(o, 1)) {
        o->s = *before;
        bind(o);
        free(before);
        logf_(o, fmi2Error, "%s: the state's parameters are invalid (see the message before); not restored",
              what);
        return fmi2Error;
    }
    o->s.dirty = !INITIALIZED(o);
    free(before);
    return fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    INST(c);
    if (!FMUstate) {
        logf_(o, fmi2Error, "fmi2GetFMUstate: FMUstate is NULL");
        return fmi2Error;
    }
    state_t *st = (state_t *)*FMUstate;
    if (!st && !(st = (state_t *)malloc(sizeof *st))) {
        logf_(o, fmi2Error, "fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    *st = o->s;
    *FMUstate = st;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    INST(c);
    if (!FMUstate) {
        logf_(o, fmi2Error, "fmi2SetFMUstate: no state");
        return fmi2Error;
    }
    return restore_state(o, (const state_t *)FMUstate, "fmi2SetFMUstate");
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    INST(c);
    if (FMUstate) {
        free(*FMUstate);
        *FMUstate = NULL;
    }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    INST(c);
    (void)FMUstate;
    if (!size) {
        logf_(o, fmi2Error, "fmi2SerializedFMUstateSize: size is NULL");
        return fmi2Error;
    }
    *size = sizeof(state_header_t) + sizeof(state_t);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size)
{
    INST(c);
    if (!FMUstate || !serializedState || size < sizeof(state_header_t) + sizeof(state_t)) {
        logf_(o, fmi2Error, "fmi2SerializeFMUstate: no state, no buffer or a buffer too small");
        return fmi2Error;
    }
    state_header_t hd;
    memset(&hd, 0, sizeof hd);
    hd.magic = STATE_MAGIC; hd.version = STATE_VERSION; hd.size = (uint32_t)sizeof(state_t); hd.n = N;
    strncpy(hd.guid, COBS_GUID, sizeof hd.guid - 1);
    memcpy(serializedState + sizeof hd, FMUstate, sizeof(state_t));
    hd.checksum = fnv1a((const uint8_t *)serializedState + sizeof hd, sizeof(state_t));
    memcpy(serializedState, &hd, sizeof hd);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    INST(c);
    state_header_t hd;
    if (!serializedState || !FMUstate || size != sizeof hd + sizeof(state_t)) {
        logf_(o, fmi2Error, "fmi2DeSerializeFMUstate: %zu bytes are not a state of this FMU", size);
        return fmi2Error;
    }
    memcpy(&hd, serializedState, sizeof hd);
    if (hd.magic != STATE_MAGIC || hd.version != STATE_VERSION || hd.size != sizeof(state_t) || hd.n != N
        || strncmp(hd.guid, COBS_GUID, sizeof hd.guid) != 0) {
        logf_(o, fmi2Error, "fmi2DeSerializeFMUstate: the bytes are a state of another FMU or version");
        return fmi2Error;
    }
    if (fnv1a((const uint8_t *)serializedState + sizeof hd, sizeof(state_t)) != hd.checksum) {
        logf_(o, fmi2Error, "fmi2DeSerializeFMUstate: checksum mismatch (corrupted bytes); not restored");
        return fmi2Error;
    }
    state_t *st = (state_t *)*FMUstate;
    if (!st && !(st = (state_t *)malloc(sizeof *st)))
        return fmi2Error;
    memcpy(st, serializedState + sizeof hd, sizeof *st);
    *FMUstate = st;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    INST(c);
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    logf_(o, fmi2Error, "fmi2GetDirectionalDerivative is not provided");
    return fmi2Error;
}

/* -- co-simulation ------------------------------------------------------------------------------- */
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    INST(c);
    (void)vr; (void)nvr; (void)order; (void)value;
    logf_(o, fmi2Error, "fmi2SetRealInputDerivatives: inputs are not interpolated");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    INST(c);
    (void)vr; (void)nvr; (void)order; (void)value;
    logf_(o, fmi2Error, "fmi2GetRealOutputDerivatives: output derivatives are not provided");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    INST(c);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (o->s.mode != MODE_STEP)
        return refused(o, currentCommunicationPoint, o->s.mode == MODE_TERMINATED ? "fmi2DoStep after fmi2Terminate"
                       : "fmi2DoStep: the FMU is not initialised");
#ifdef COBS_TRIVIAL
    (void)communicationStepSize;
    return fmi2OK;
#else
    return do_step(o, currentCommunicationPoint, communicationStepSize);
#endif
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    INST(c);
    logf_(o, fmi2Error, "fmi2CancelStep: steps are not asynchronous");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    INST(c);
    (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    INST(c);
    if (s == fmi2LastSuccessfulTime && value) {
        *value = o->s.last_time;             /* t + h of the last completed doStep */
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    INST(c);
    (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    INST(c);
    (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    INST(c);
    (void)s; (void)value;
    return fmi2Discard;
}

/* model-exchange entry points are not provided: this is a co-simulation FMU */
