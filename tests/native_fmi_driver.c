/* FMI 2.0 call sequences against the native CollisionObserver FMU (issue 23), in C.
 *
 * Compiled by tests/test_native_sanitizers.py together with the FMU's own sources/ under
 * -fsanitize=address,undefined (any memory error, leak or undefined behaviour aborts the run).
 * It includes fmi2_observer.c, so that it reaches the state's layout to forge serialized states
 * with a valid checksum. Each check prints one line "<check> key=value ...", which the test reads;
 * the numbers are counts of samples, the physics is the FMU's own (a resting arm of the model the
 * FMU was generated for, tau = G(q) - tau_ext, so r -> K tau_ext).
 *
 * Usage: native_fmi_driver [random calls] [seed]
 */
#include "fmi2_observer.c"

#include <stddef.h>

static int n_errors;                 /* logged messages at fmi2Error or worse */
static char last_message[1024];

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    (void)env; (void)name; (void)category;
    va_list ap;
    va_start(ap, message);
    vsnprintf(last_message, sizeof last_message, message ? message : "", ap);
    va_end(ap);
    if (status >= fmi2Error)
        n_errors++;
}

static const fmi2CallbackFunctions CB = {logger, calloc, free, NULL, NULL};

/* -- a resting arm: q0, its gravity torque, deterministic noise ------------------------------- */
static double Q0[N], G0[N];
static uint64_t rng_state = 88172645463325252ull;

static uint64_t rnd(void)
{
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return rng_state;
}

static double uniform(void) { return (double)(rnd() >> 11) * (1.0 / 9007199254740992.0); }

static void rest_pose(void)
{
    static cobs_kin_t kin;
    double qd0[N] = {0}, M[N * N], ctq[N];
    for (int j = 0; j < N; j++)
        Q0[j] = 0.3 + 0.1 * j;
    cobs_kinematics(&COBS_DYN, Q0, &kin);
    cobs_terms(&COBS_DYN, &kin, qd0, G0, M, ctq);
}

static fmi2ValueReference VR_IN[3 * N];

static fmi2Component make(void)
{
    return fmi2Instantiate("driver", fmi2CoSimulation, COBS_GUID, "", &CB, fmi2False, fmi2True);
}

static fmi2Status init(fmi2Component c)
{
    fmi2Status s = fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    if (s == fmi2OK)
        s = fmi2EnterInitializationMode(c);
    return s == fmi2OK ? fmi2ExitInitializationMode(c) : s;
}

/* the arm at rest under an external torque tau_ext[0] on joint 1 (0 elsewhere) */
static fmi2Status rest_step(fmi2Component c, double t, double h, double tau_ext1)
{
    double x[3 * N];
    for (int j = 0; j < N; j++) {
        x[j] = Q0[j];
        x[N + j] = 0.0;
        x[2 * N + j] = G0[j] + 0.02 * (2.0 * uniform() - 1.0) - (j == 0 ? tau_ext1 : 0.0);
    }
    fmi2SetReal(c, VR_IN, 3 * N, x);
    return fmi2DoStep(c, t, h, fmi2True);
}

static int get_bool(fmi2Component c, fmi2ValueReference vr)
{
    fmi2Boolean b = fmi2False;
    fmi2GetBoolean(c, &vr, 1, &b);
    return b != fmi2False;
}

static double get_real(fmi2Component c, fmi2ValueReference vr)
{
    double v = NAN;
    fmi2GetReal(c, &vr, 1, &v);
    return v;
}

static fmi2Status set_real(fmi2Component c, fmi2ValueReference vr, double v)
{
    return fmi2SetReal(c, &vr, 1, &v);
}

#define H 1e-3

/* item 1: a state saved before initialisation, restored after it */
static void check_pre_init_state(void)
{
    fmi2Component c = make();
    fmi2FMUstate s0 = NULL;
    fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0);
    fmi2GetFMUstate(c, &s0);
    init(c);
    for (int k = 0; k < 50; k++)
        rest_step(c, k * H, H, 0.0);
    fmi2SetFMUstate(c, s0);
    int refused = 0, failsafe = 0;
    for (int k = 50; k < 100; k++) {
        refused += rest_step(c, k * H, H, 200.0) == fmi2Error;
        failsafe += get_bool(c, VR_FAULT) && get_bool(c, VR_COLLISION_ANY);
    }
    const fmi2Status reinit = init(c);           /* the restored mode: instantiated, initialise again */
    int flagged = 0, steps = 0;
    for (int k = 100; k < 1100; k++) {
        rest_step(c, k * H, H, k >= 300 ? 200.0 : 0.0);
        if (k >= 400) {
            steps++;
            flagged += get_bool(c, VR_COLLISION_ANY) && !get_bool(c, VR_FAULT);
        }
    }
    printf("pre_init_state refused=%d failsafe=%d reinit=%d K_r1=%g flagged=%d of=%d\n", refused, failsafe,
           (int)reinit, get_real(c, VR_K_R), flagged, steps);
    fmi2FreeFMUstate(c, &s0);
    fmi2FreeInstance(c);
}

/* item 2: one time stamp 2 ms backwards while a relaxed contact (10 -> 5 N·m) is latched */
static void check_backwards_time(void)
{
    fmi2Component c = make();
    init(c);
    int before = 0, after = 0, after_n = 0, released = 0;
    double t = 0.0;
    for (int k = 0; k < 4500; k++) {
        const double ext = k < 800 ? 0.0 : k < 1200 ? 10.0 : 5.0;
        if (k == 2000)
            t -= 2e-3;                         /* the master's clock steps back once */
        if (k == 4000)
            fmi2SetBoolean(c, (fmi2ValueReference[]){VR_ACKNOWLEDGE}, 1, (fmi2Boolean[]){fmi2True});
        if (k == 4001)
            fmi2SetBoolean(c, (fmi2ValueReference[]){VR_ACKNOWLEDGE}, 1, (fmi2Boolean[]){fmi2False});
        rest_step(c, t, H, ext);
        t += H;
        const int col = get_bool(c, VR_COLLISION);    /* joint 1 */
        if (k >= 1500 && k < 2000)
            before += col;
        if (k >= 2000 && k < 4000) {
            after += col;
            after_n++;
        }
        if (k >= 4001)
            released += !col;
    }
    printf("backwards_time latched_before=%d flagged_after=%d of=%d released_after_ack=%d\n",
           before, after, after_n, released);
    fmi2FreeInstance(c);
}

/* item 3: an invalid tunable value during the run, and a refused step */
static void check_invalid_tunable(void)
{
    fmi2Component c = make();
    init(c);
    for (int k = 0; k < 100; k++)
        rest_step(c, k * H, H, 0.0);
    const fmi2Status set = set_real(c, VR_HOLD_TIME, -1.0);
    const double hold = get_real(c, VR_HOLD_TIME);
    int flagged = 0;
    for (int k = 100; k < 700; k++) {
        rest_step(c, k * H, H, k >= 200 ? 50.0 : 0.0);
        flagged += k >= 300 && get_bool(c, VR_COLLISION_ANY) && !get_bool(c, VR_FAULT);
    }
    rest_step(c, 0.7, H, 0.0);
    const fmi2Status zero = rest_step(c, 0.701, 0.0, 0.0);
    const int failsafe = get_bool(c, VR_FAULT) && get_bool(c, VR_COLLISION_ANY);
    const fmi2Status next = rest_step(c, 0.702, H, 0.0);
    printf("invalid_tunable set_status=%d hold_time=%g flagged=%d zero_step_status=%d failsafe=%d "
           "next_status=%d fault_after=%d\n", (int)set, hold, flagged, (int)zero, failsafe, (int)next,
           get_bool(c, VR_FAULT));
    fmi2FreeInstance(c);
}

/* item 4: rollback after a tunable write restores the parameters in use */
static void check_rollback_tunable(void)
{
    fmi2Component c = make();
    init(c);
    for (int k = 0; k < 100; k++)
        rest_step(c, k * H, H, 0.0);
    fmi2ValueReference th[N];
    double low[N], high[N];
    for (int j = 0; j < N; j++) {
        th[j] = VR_THRESHOLD + j;
        low[j] = 0.5;
        high[j] = 7.0;
    }
    fmi2SetReal(c, th, N, low);
    fmi2FMUstate s = NULL;
    fmi2GetFMUstate(c, &s);
    fmi2SetReal(c, th, N, high);
    fmi2SetFMUstate(c, s);
    const double back = get_real(c, VR_THRESHOLD);
    int flagged = 0;                             /* after the observer's transient (0.1 s) */
    for (int k = 100; k < 699; k++) {
        rest_step(c, k * H, H, 3.0);
        flagged += k >= 200 && get_bool(c, VR_COLLISION_ANY);
    }
    printf("rollback_tunable threshold1=%g flagged=%d\n", back, flagged);
    fmi2FreeFMUstate(c, &s);
    fmi2FreeInstance(c);
}

/* item 6: a NaN communication point */
static void check_nan_time(void)
{
    fmi2Component c = make();
    init(c);
    for (int k = 0; k < 100; k++)
        rest_step(c, k * H, H, 0.0);
    rest_step(c, NAN, H, 0.0);
    const int fault_nan = get_bool(c, VR_FAULT);
    int faults_after = 0;
    for (int k = 101; k < 400; k++) {
        rest_step(c, k * H, H, 0.0);
        faults_after += get_bool(c, VR_FAULT);
    }
    printf("nan_time fault_at_nan=%d faults_after=%d\n", fault_nan, faults_after);
    fmi2FreeInstance(c);
}

/* item 8: corrupted serialized states */
static void check_corrupted_states(void)
{
    fmi2Component a = make(), b = make();
    init(a);
    init(b);
    for (int k = 0; k < 300; k++) {
        const uint64_t keep = rng_state;
        rest_step(a, k * H, H, k > 150 ? 12.0 : 0.0);
        rng_state = keep;
        rest_step(b, k * H, H, k > 150 ? 12.0 : 0.0);
    }
    fmi2FMUstate s = NULL;
    fmi2GetFMUstate(a, &s);
    size_t size = 0;
    fmi2SerializedFMUstateSize(a, s, &size);
    fmi2Byte *blob = (fmi2Byte *)malloc(size), *bad = (fmi2Byte *)malloc(size);
    fmi2SerializeFMUstate(a, s, blob, size);
    state_header_t hd;
    const size_t n_at = sizeof hd + offsetof(state_t, k) + offsetof(cobs_t, n);
    fmi2FMUstate t = NULL;
    int st[6];
    /* a large joint count in the header, in the payload (checksum stale), a flipped byte, a short blob */
    memcpy(bad, blob, size);
    ((state_header_t *)bad)->n = 100000;
    st[0] = fmi2DeSerializeFMUstate(b, bad, size, &t);
    memcpy(bad, blob, size);
    *(int32_t *)(bad + n_at) = 100000;
    st[1] = fmi2DeSerializeFMUstate(b, bad, size, &t);
    memcpy(bad, blob, size);
    bad[sizeof hd + size / 3] ^= 0x40;
    st[2] = fmi2DeSerializeFMUstate(b, bad, size, &t);
    st[3] = fmi2DeSerializeFMUstate(b, blob, size - 1, &t);
    /* forged: a large joint count with a valid checksum: the constants are re-derived, not read */
    memcpy(bad, blob, size);
    *(int32_t *)(bad + n_at) = 100000;
    *(int32_t *)(bad + sizeof hd + offsetof(state_t, k) + offsetof(cobs_t, n_exp)) = 100000;
    memcpy(&hd, bad, sizeof hd);
    hd.checksum = fnv1a((const uint8_t *)bad + sizeof hd, sizeof(state_t));
    memcpy(bad, &hd, sizeof hd);
    st[4] = fmi2DeSerializeFMUstate(b, bad, size, &t);
    const fmi2Status set = fmi2SetFMUstate(b, t);
    double worst = 0.0;
    for (int k = 300; k < 600; k++) {
        const uint64_t keep = rng_state;
        rest_step(a, k * H, H, 12.0);
        rng_state = keep;
        rest_step(b, k * H, H, 12.0);
        const double d = fabs(get_real(a, VR_R) - get_real(b, VR_R));
        worst = d > worst ? d : worst;
    }
    /* forged: an impossible mode, and an invalid parameter value, with valid checksums: refused */
    memcpy(bad, blob, size);
    *(int32_t *)(bad + sizeof hd + offsetof(state_t, mode)) = 77;
    memcpy(&hd, bad, sizeof hd);
    hd.checksum = fnv1a((const uint8_t *)bad + sizeof hd, sizeof(state_t));
    memcpy(bad, &hd, sizeof hd);
    fmi2DeSerializeFMUstate(b, bad, size, &t);
    const fmi2Status mode = fmi2SetFMUstate(b, t);
    memcpy(bad, blob, size);
    *(int64_t *)(bad + sizeof hd + offsetof(state_t, ints) + VR_OBSERVER_TYPE * sizeof(int64_t)) = 9;
    memcpy(&hd, bad, sizeof hd);
    hd.checksum = fnv1a((const uint8_t *)bad + sizeof hd, sizeof(state_t));
    memcpy(bad, &hd, sizeof hd);
    fmi2DeSerializeFMUstate(b, bad, size, &t);
    const fmi2Status param = fmi2SetFMUstate(b, t);
    st[5] = rest_step(b, 0.6, H, 12.0);
    printf("corrupted_states header_n=%d payload_n=%d flipped=%d short=%d forged_n=%d forged_set=%d "
           "max_dr=%g mode=%d bad_param=%d step_after=%d\n", st[0], st[1], st[2], st[3], st[4], (int)set,
           worst, (int)mode, (int)param, st[5]);
    free(blob);
    free(bad);
    fmi2FreeFMUstate(a, &s);
    fmi2FreeFMUstate(b, &t);
    fmi2FreeInstance(a);
    fmi2FreeInstance(b);
}

/* item 10: outputs before the first sample; stale inputs */
static void check_stale_inputs(void)
{
    fmi2Component c = make();
    const int before_init = get_bool(c, VR_FAULT) && get_bool(c, VR_COLLISION_ANY);
    init(c);
    const int before_step = get_bool(c, VR_FAULT) && get_bool(c, VR_COLLISION_ANY);
    double x[3 * N];
    for (int j = 0; j < N; j++) {
        x[j] = Q0[j];
        x[N + j] = 0.0;
        x[2 * N + j] = G0[j];
    }
    int first_fault = -1, faults = 0, ok_after = 0;
    for (int k = 0; k < 3000; k++) {               /* bit-identical inputs for 3 s */
        fmi2SetReal(c, VR_IN, 3 * N, x);
        fmi2DoStep(c, k * H, H, fmi2True);
        if (get_bool(c, VR_FAULT)) {
            faults++;
            if (first_fault < 0)
                first_fault = k;
        }
    }
    for (int k = 3000; k < 3100; k++) {
        rest_step(c, k * H, H, 0.0);
        ok_after += !get_bool(c, VR_FAULT);
    }
    printf("stale_inputs before_init=%d before_step=%d first_fault=%d faults=%d ok_after=%d\n",
           before_init, before_step, first_fault, faults, ok_after);
    fmi2FreeInstance(c);
}

/* item 12: calls after fmi2Terminate, fmi2LastSuccessfulTime, NULL arguments */
static void check_small(void)
{
    fmi2Component c = make();
    init(c);
    rest_step(c, 0.0, H, 0.0);
    rest_step(c, H, 2.5e-3, 0.0);
    double last = NAN;
    fmi2GetRealStatus(c, fmi2LastSuccessfulTime, &last);
    const fmi2ValueReference vr = VR_THRESHOLD;
    int nulls = 0;
    nulls += fmi2GetReal(c, &vr, 1, NULL) == fmi2Error;
    nulls += fmi2SetReal(c, &vr, 1, NULL) == fmi2Error;
    nulls += fmi2GetReal(c, NULL, 1, (double[1]){0}) == fmi2Error;
    nulls += fmi2GetBoolean(c, (fmi2ValueReference[]){VR_FAULT}, 1, NULL) == fmi2Error;
    nulls += fmi2SetBoolean(c, (fmi2ValueReference[]){VR_ACKNOWLEDGE}, 1, NULL) == fmi2Error;
    nulls += fmi2GetInteger(c, (fmi2ValueReference[]){VR_CONTACT_LINK}, 1, NULL) == fmi2Error;
    nulls += fmi2SetInteger(c, (fmi2ValueReference[]){VR_OBSERVER_TYPE}, 1, NULL) == fmi2Error;
    nulls += fmi2GetString(c, (fmi2ValueReference[]){0}, 1, NULL) == fmi2Error;
    nulls += fmi2GetFMUstate(c, NULL) == fmi2Error;
    nulls += fmi2SetFMUstate(c, NULL) == fmi2Error;
    nulls += fmi2SerializedFMUstateSize(c, NULL, NULL) == fmi2Error;
    nulls += fmi2SerializeFMUstate(c, NULL, NULL, 0) == fmi2Error;
    nulls += fmi2DeSerializeFMUstate(c, NULL, 0, NULL) == fmi2Error;
    nulls += fmi2DoStep(NULL, 0.0, H, fmi2True) == fmi2Error;
    nulls += fmi2Instantiate("x", fmi2CoSimulation, COBS_GUID, "", NULL, fmi2False, fmi2False) == NULL;
    nulls += fmi2Instantiate(NULL, fmi2CoSimulation, NULL, NULL, &CB, fmi2False, fmi2False) == NULL;
    fmi2Terminate(c);
    const fmi2Status set = set_real(c, VR_THRESHOLD, 1.0);
    const fmi2Status step = rest_step(c, 0.01, H, 0.0);
    printf("small last_successful_time=%.17g set_after_terminate=%d step_after_terminate=%d nulls=%d "
           "threshold_after=%g\n", last, (int)set, (int)step, nulls, get_real(c, VR_THRESHOLD));
    fmi2FreeInstance(c);
}

/* a seeded random sequence of FMI calls, valid or not; after every doStep: fault implies every
 * collision flag, and without fault every residual is finite */
static void random_calls(long calls, uint64_t seed)
{
    rng_state = seed ? seed : 1;
    fmi2Component c = make();
    init(c);
    fmi2FMUstate slot[3] = {NULL, NULL, NULL};
    fmi2Byte *blob = NULL;
    size_t blob_size = 0;
    double t = 0.0;
    long steps = 0, violations = 0, status_count[5] = {0};
    for (long i = 0; i < calls; i++) {
        const unsigned op = (unsigned)(rnd() % 20);
        if (op < 8) {                                  /* inputs, then a step */
            double x[3 * N];
            const double ext = (rnd() % 4 == 0) ? 40.0 * uniform() : 0.0;
            for (int j = 0; j < N; j++) {
                x[j] = Q0[j] + 0.01 * (uniform() - 0.5);
                x[N + j] = 0.2 * (uniform() - 0.5);
                x[2 * N + j] = G0[j] - (j == 0 ? ext : 0.0) + 0.1 * (uniform() - 0.5);
            }
            const unsigned bad = (unsigned)(rnd() % 40);
            if (bad == 0)
                x[rnd() % (3 * N)] = NAN;
            else if (bad == 1)
                x[rnd() % (3 * N)] = 1e300;
            fmi2SetReal(c, VR_IN, 3 * N, x);
            double h = H;
            const unsigned tm = (unsigned)(rnd() % 50);
            if (tm == 0)
                t -= 0.01 * uniform();             /* backwards */
            else if (tm == 1)
                h = 0.0;
            else if (tm == 2)
                h = -1e-3;
            const double tc = tm == 3 ? NAN : tm == 4 ? INFINITY : t;
            const fmi2Status s = fmi2DoStep(c, tc, h, fmi2False);
            status_count[s <= fmi2Fatal ? s : 4]++;
            if (tm != 5)
                t += H;
            steps++;
            const int fault = get_bool(c, VR_FAULT);
            int all = get_bool(c, VR_COLLISION_ANY);
            for (int j = 0; j < N; j++)
                all &= get_bool(c, VR_COLLISION + j);
            int finite = 1;
            for (int j = 0; j < N; j++)
                finite &= isfinite(get_real(c, VR_R + j));
            violations += (fault && !all) || (!fault && !finite);
        } else if (op == 8) {                          /* any real variable, any value */
            const fmi2ValueReference vr = (fmi2ValueReference)(rnd() % (NV + 4));
            const double v = (rnd() % 3 == 0) ? -uniform() : (rnd() % 7 == 0) ? NAN : 10.0 * uniform();
            fmi2SetReal(c, &vr, 1, &v);
        } else if (op == 9) {
            fmi2ValueReference vr[4];
            double v[4];
            for (int k = 0; k < 4; k++)
                vr[k] = (fmi2ValueReference)(rnd() % (NV + 2));
            fmi2GetReal(c, vr, 4, v);
            fmi2Boolean b[4];
            fmi2GetBoolean(c, vr, 4, b);
            fmi2Integer iv[4];
            fmi2GetInteger(c, vr, 4, iv);
        } else if (op == 10) {
            const fmi2ValueReference vr = (fmi2ValueReference)(rnd() % NV);
            const fmi2Boolean b = (fmi2Boolean)(rnd() % 2);
            fmi2SetBoolean(c, &vr, 1, &b);
        } else if (op == 11) {
            const fmi2ValueReference vr = VR_OBSERVER_TYPE;
            const fmi2Integer v = (fmi2Integer)(rnd() % 4) - 1;
            fmi2SetInteger(c, &vr, 1, &v);
        } else if (op == 12) {
            fmi2GetFMUstate(c, &slot[rnd() % 3]);
        } else if (op == 13) {
            const fmi2FMUstate s = slot[rnd() % 3];
            if (s)
                fmi2SetFMUstate(c, s);
        } else if (op == 14) {                         /* serialise, perhaps corrupt, deserialise, set */
            fmi2FMUstate s = NULL;
            fmi2GetFMUstate(c, &s);
            fmi2SerializedFMUstateSize(c, s, &blob_size);
            blob = (fmi2Byte *)realloc(blob, blob_size);
            fmi2SerializeFMUstate(c, s, blob, blob_size);
            if (rnd() % 2)
                blob[rnd() % blob_size] ^= (fmi2Byte)(1u << (rnd() % 8));
            fmi2FMUstate d = NULL;
            if (fmi2DeSerializeFMUstate(c, blob, blob_size, &d) == fmi2OK)
                fmi2SetFMUstate(c, d);
            fmi2FreeFMUstate(c, &d);
            fmi2FreeFMUstate(c, &s);
        } else if (op == 15) {
            const fmi2ValueReference vr = VR_ACKNOWLEDGE;
            const fmi2Boolean b = (fmi2Boolean)(rnd() % 2);
            fmi2SetBoolean(c, &vr, 1, &b);
        } else if (op == 16 && (rnd() % 50 == 0 || (((inst_t *)c)->s.mode != MODE_STEP && rnd() % 4 == 0))) {
            fmi2Reset(c);
            if (rnd() % 4)
                init(c);
        } else if (op == 17 && rnd() % 50 == 0) {
            fmi2Terminate(c);
        } else if (op == 18) {                         /* lifecycle calls in any state */
            switch (rnd() % 4) {
            case 0: fmi2SetupExperiment(c, fmi2False, 0.0, t, fmi2False, 0.0); break;
            case 1: fmi2EnterInitializationMode(c); break;
            case 2: fmi2ExitInitializationMode(c); break;
            default: {
                double v;
                fmi2GetRealStatus(c, (fmi2StatusKind)(rnd() % 4), &v);
            }
            }
        } else {
            fmi2Status st;
            fmi2GetStatus(c, fmi2DoStepStatus, &st);
        }
    }
    for (int k = 0; k < 3; k++)
        fmi2FreeFMUstate(c, &slot[k]);
    free(blob);
    fmi2FreeInstance(c);
    printf("random calls=%ld steps=%ld violations=%ld ok=%ld error=%ld\n", calls, steps, violations,
           status_count[fmi2OK], status_count[fmi2Error]);
}

int main(int argc, char **argv)
{
    for (int i = 0; i < 3 * N; i++)
        VR_IN[i] = (fmi2ValueReference)(VR_Q + i);
    rest_pose();
    check_pre_init_state();
    check_backwards_time();
    check_invalid_tunable();
    check_rollback_tunable();
    check_nan_time();
    check_corrupted_states();
    check_stale_inputs();
    check_small();
    random_calls(argc > 1 ? atol(argv[1]) : 20000, argc > 2 ? strtoull(argv[2], NULL, 10) : 1);
    printf("errors_logged=%d\n", n_errors);
    return 0;
}
