/* Rigid-body terms of a fixed-base revolute arm from its constants (cobs_native.h).
 *
 * World coordinates throughout; a spatial motion is (w, v0) with v0 the velocity of the body
 * point at the world origin, a spatial force (n, f) with n about the origin. Joint j's motion
 * subspace is S_j = (a_j, o_j x a_j), a link's spatial inertia about the origin is
 * (m, h = m c, J = I_c + m (|c|^2 1 - c c^T)) and I (w, v0) = (J w + h x v0, m v0 - h x w).
 *
 *   G_j          = -a_j . ((h_j - m_j o_j) x g)           m_j, h_j: mass and first moment of
 *                                                          the subtree of joint j
 *   M_ij         = S_i^T IC_j S_j, i an ancestor of j      IC_j: composite inertia (CRBA)
 *   (C^T qd)_j   = dT/dq_j = -S_j^T (v_j x* H_j)           v_j: velocity of link j, H_j: the
 *                                                          subtree's momentum, x*: force cross
 * The last line: d/dq_j moves every link of the subtree about S_j, so dv_i/dq_j = S_j x (v_i - v_j)
 * and dI_i/dq_j = S_j x* I_i - I_i S_j x; summed over the subtree the two give -H_j . (S_j x v_j).
 * One forward and one backward pass, O(n) (M: O(n^2)); tests compare with pinocchio to 1e-10.
 */
#include <math.h>
#include <string.h>

#include "cobs_native.h"

static void cross(const double *a, const double *b, double *c)
{
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

static double dot(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

/* c = A b, A row-major 3x3 */
static void mv(const double *A, const double *b, double *c)
{
    for (int r = 0; r < 3; r++)
        c[r] = A[3 * r] * b[0] + A[3 * r + 1] * b[1] + A[3 * r + 2] * b[2];
}

static void mm(const double *A, const double *B, double *C)
{
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++)
            C[3 * r + c] = A[3 * r] * B[c] + A[3 * r + 1] * B[3 + c] + A[3 * r + 2] * B[6 + c];
}

/* rotation by angle q about the unit axis u (Rodrigues), exact for the coordinate axes */
static void axis_rotation(const double *u, double q, double *R)
{
    const double c = cos(q), s = sin(q);
    if (u[0] == 0.0 && u[1] == 0.0 && u[2] == 1.0) {
        const double Z[9] = {c, -s, 0, s, c, 0, 0, 0, 1};
        memcpy(R, Z, sizeof Z);
        return;
    }
    if (u[0] == 1.0 && u[1] == 0.0 && u[2] == 0.0) {
        const double X[9] = {1, 0, 0, 0, c, -s, 0, s, c};
        memcpy(R, X, sizeof X);
        return;
    }
    if (u[0] == 0.0 && u[1] == 1.0 && u[2] == 0.0) {
        const double Y[9] = {c, 0, s, 0, 1, 0, -s, 0, c};
        memcpy(R, Y, sizeof Y);
        return;
    }
    const double t = 1.0 - c, x = u[0], y = u[1], z = u[2];
    const double G[9] = {c + t * x * x, t * x * y - s * z, t * x * z + s * y,
                         t * x * y + s * z, c + t * y * y, t * y * z - s * x,
                         t * x * z - s * y, t * y * z + s * x, c + t * z * z};
    memcpy(R, G, sizeof G);
}

void cobs_kinematics(const cobs_dyn_model_t *m, const double *q, cobs_kin_t *k)
{
    static const double I3[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    static const double O3[3] = {0, 0, 0};
    for (int i = 0; i < m->n; i++) {
        const int p = m->parent[i];
        const double *Rp = p < 0 ? I3 : k->R + 9 * p, *op = p < 0 ? O3 : k->o + 3 * p;
        double Rq[9], Rl[9], d[3];
        axis_rotation(m->axis + 3 * i, q[i], Rq);
        mm(m->place_R + 9 * i, Rq, Rl);
        mm(Rp, Rl, k->R + 9 * i);
        mv(Rp, m->place_p + 3 * i, d);
        for (int r = 0; r < 3; r++)
            k->o[3 * i + r] = op[r] + d[r];
        mv(k->R + 9 * i, m->axis + 3 * i, k->a + 3 * i);
    }
}

void cobs_terms(const cobs_dyn_model_t *m, const cobs_kin_t *k, const double *qd,
                double *G, double *M, double *ctq)
{
    const int n = m->n;
    double mc[COBS_NMAX], h[3 * COBS_NMAX], J[9 * COBS_NMAX];     /* composite inertia */
    double w[3 * COBS_NMAX], v0[3 * COBS_NMAX];                    /* link velocities */
    double N[3 * COBS_NMAX], F[3 * COBS_NMAX];                     /* subtree momentum */
    double s[3 * COBS_NMAX];                                       /* o_j x a_j */
    for (int i = 0; i < n; i++) {
        const double *R = k->R + 9 * i, *o = k->o + 3 * i, *a = k->a + 3 * i;
        const double *Ic = m->inertia + 9 * i;
        double c[3], RI[9], Iw[9], Rt[9];
        mv(R, m->com + 3 * i, c);
        for (int r = 0; r < 3; r++)
            c[r] += o[r];
        for (int r = 0; r < 3; r++)
            for (int cc = 0; cc < 3; cc++)
                Rt[3 * r + cc] = R[3 * cc + r];
        mm(R, Ic, RI);
        mm(RI, Rt, Iw);
        const double mi = m->mass[i], c2 = dot(c, c);
        mc[i] = mi;
        for (int r = 0; r < 3; r++) {
            h[3 * i + r] = mi * c[r];
            for (int cc = 0; cc < 3; cc++)
                J[9 * i + 3 * r + cc] = Iw[3 * r + cc] + mi * ((r == cc ? c2 : 0.0) - c[r] * c[cc]);
        }
        cross(o, a, s + 3 * i);
        const int p = m->parent[i];
        for (int r = 0; r < 3; r++) {
            w[3 * i + r] = (p < 0 ? 0.0 : w[3 * p + r]) + a[r] * qd[i];
            v0[3 * i + r] = (p < 0 ? 0.0 : v0[3 * p + r]) + s[3 * i + r] * qd[i];
        }
        /* the link's momentum: (J w + h x v0, m v0 - h x w) */
        double hv[3], hw[3], Jw[3];
        cross(h + 3 * i, v0 + 3 * i, hv);
        cross(h + 3 * i, w + 3 * i, hw);
        mv(J + 9 * i, w + 3 * i, Jw);
        for (int r = 0; r < 3; r++) {
            N[3 * i + r] = Jw[r] + hv[r];
            F[3 * i + r] = mi * v0[3 * i + r] - hw[r];
        }
    }
    for (int i = n - 1; i >= 0; i--) {                  /* subtree sums, children first */
        const int p = m->parent[i];
        if (p < 0)
            continue;
        mc[p] += mc[i];
        for (int r = 0; r < 3; r++) {
            h[3 * p + r] += h[3 * i + r];
            N[3 * p + r] += N[3 * i + r];
            F[3 * p + r] += F[3 * i + r];
        }
        for (int r = 0; r < 9; r++)
            J[9 * p + r] += J[9 * i + r];
    }
    for (int j = 0; j < n; j++) {
        const double *a = k->a + 3 * j, *o = k->o + 3 * j, *sj = s + 3 * j;
        double x[3], y[3], t1[3], t2[3];
        for (int r = 0; r < 3; r++)
            x[r] = h[3 * j + r] - mc[j] * o[r];
        cross(x, m->gravity, y);
        G[j] = -dot(a, y);
        /* -S_j^T (v_j x* H_j), v x* (n, f) = (w x n + v0 x f, w x f) */
        cross(w + 3 * j, N + 3 * j, t1);
        cross(v0 + 3 * j, F + 3 * j, t2);
        for (int r = 0; r < 3; r++)
            t1[r] += t2[r];
        cross(w + 3 * j, F + 3 * j, t2);
        ctq[j] = -(dot(a, t1) + dot(sj, t2));
        /* CRBA column j: IC_j S_j = (J a + h x s, m s - h x a) */
        double fn[3], ff[3], hs[3], ha[3];
        mv(J + 9 * j, a, fn);
        cross(h + 3 * j, sj, hs);
        cross(h + 3 * j, a, ha);
        for (int r = 0; r < 3; r++) {
            fn[r] += hs[r];
            ff[r] = mc[j] * sj[r] - ha[r];
        }
        for (int i = j; i >= 0; i = m->parent[i]) {
            const double v = dot(k->a + 3 * i, fn) + dot(s + 3 * i, ff);
            M[i + j * n] = v;
            M[j + i * n] = v;
        }
    }
}

void cobs_point_jacobian(const cobs_dyn_model_t *m, const cobs_kin_t *k, int link, double *Jv)
{
    const int n = m->n;
    int base;              /* the joint whose support carries the point */
    double p[3];
    if (link >= n) {
        base = m->tcp_joint;
        mv(k->R + 9 * base, m->tcp_p, p);
        for (int r = 0; r < 3; r++)
            p[r] += k->o[3 * base + r];
    } else {
        base = link - 1;
        memcpy(p, k->o + 3 * link, sizeof p);        /* the origin of joint link + 1 */
    }
    memset(Jv, 0, 3 * n * sizeof(double));
    for (int i = base; i >= 0; i = m->parent[i]) {
        double d[3], c[3];
        for (int r = 0; r < 3; r++)
            d[r] = p[r] - k->o[3 * i + r];
        cross(k->a + 3 * i, d, c);
        for (int r = 0; r < 3; r++)
            Jv[r * n + i] = c[r];
    }
}

/* eigenvalues of a symmetric 3x3 (cyclic Jacobi), ascending */
static void eig3(const double *A, double *ev)
{
    double a[9];
    memcpy(a, A, sizeof a);
    for (int sweep = 0; sweep < 50; sweep++) {
        const double off = a[1] * a[1] + a[2] * a[2] + a[5] * a[5];
        if (off == 0.0 || off <= 1e-40 * (a[0] * a[0] + a[4] * a[4] + a[8] * a[8]))
            break;
        for (int pq = 0; pq < 3; pq++) {
            const int P = pq == 2 ? 1 : 0, Q = pq == 0 ? 1 : 2;
            const double apq = a[3 * P + Q];
            if (apq == 0.0)
                continue;
            const double theta = (a[3 * Q + Q] - a[3 * P + P]) / (2.0 * apq);
            const double t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
            const double c = 1.0 / sqrt(t * t + 1.0), s = t * c;
            for (int r = 0; r < 3; r++) {        /* a <- a G, then G^T a */
                const double x = a[3 * r + P], y = a[3 * r + Q];
                a[3 * r + P] = c * x - s * y;
                a[3 * r + Q] = s * x + c * y;
            }
            for (int cc = 0; cc < 3; cc++) {
                const double x = a[3 * P + cc], y = a[3 * Q + cc];
                a[3 * P + cc] = c * x - s * y;
                a[3 * Q + cc] = s * x + c * y;
            }
        }
    }
    ev[0] = a[0]; ev[1] = a[4]; ev[2] = a[8];
    for (int i = 0; i < 2; i++)
        for (int j = 0; j < 2 - i; j++)
            if (ev[j] > ev[j + 1]) { const double x = ev[j]; ev[j] = ev[j + 1]; ev[j + 1] = x; }
}

/* x = A^-1 b, 3x3, Gaussian elimination with partial pivoting (LAPACK gesv's order) */
static void solve3(double *A, double *b, double *x)
{
    for (int c = 0; c < 3; c++) {
        int piv = c;
        for (int r = c + 1; r < 3; r++)
            if (fabs(A[3 * r + c]) > fabs(A[3 * piv + c]))
                piv = r;
        if (piv != c) {
            for (int k = 0; k < 3; k++) { const double t = A[3 * c + k]; A[3 * c + k] = A[3 * piv + k]; A[3 * piv + k] = t; }
            const double t = b[c]; b[c] = b[piv]; b[piv] = t;
        }
        for (int r = c + 1; r < 3; r++) {
            const double f = A[3 * r + c] / A[3 * c + c];
            for (int k = c; k < 3; k++)
                A[3 * r + k] -= f * A[3 * c + k];
            b[r] -= f * b[c];
        }
    }
    for (int r = 2; r >= 0; r--) {
        double s = b[r];
        for (int k = r + 1; k < 3; k++)
            s -= A[3 * r + k] * x[k];
        x[r] = s / A[3 * r + r];
    }
}

void cobs_force_estimate(const cobs_dyn_model_t *m, const cobs_kin_t *k, const double *tau_ext,
                         int link, double *F)
{
    const int n = m->n;
    if (link < 3) {
        F[0] = F[1] = F[2] = NAN;
        return;
    }
    double Jv[3 * COBS_NMAX], A[9], b[3], ev[3];
    cobs_point_jacobian(m, k, link, Jv);
    for (int r = 0; r < 3; r++) {
        b[r] = 0.0;
        for (int i = 0; i < n; i++)
            b[r] += Jv[r * n + i] * tau_ext[i];
        for (int c = 0; c < 3; c++) {
            double s = 0.0;
            for (int i = 0; i < n; i++)
                s += Jv[r * n + i] * Jv[c * n + i];
            A[3 * r + c] = s;
        }
    }
    eig3(A, ev);
    if (ev[0] <= 1e-12 * (ev[2] > 1e-300 ? ev[2] : 1e-300)) {
        F[0] = F[1] = F[2] = NAN;
        return;
    }
    const double s_min = sqrt(ev[0] > 0.0 ? ev[0] : 0.0);
    const double eps = m->force_eps, lmax = m->force_lambda_max;
    const double lam2 = s_min >= eps ? 0.0 : lmax * lmax * (1.0 - (s_min / eps) * (s_min / eps));
    for (int r = 0; r < 3; r++)
        A[4 * r] += lam2;
    solve3(A, b, F);
}
