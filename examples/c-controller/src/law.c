/* The laws and the estimator design; the BSC and the estimator are controller_target/laws.py and
 * estimator.py written again in C (tests/test_c_board.py compares them step by step). */
#include "law.h"

#include <math.h>
#include <string.h>

#define N 4
#define NA 5 /* the augmented [A b; 0 0] for the zero-order hold */

static const struct law_model NOMINAL = {
    5.58e-3, 1.591e-6, 5.0, 1.7e9, 3.712e-4, 3.712e-4, 3.16e-16, 178.0,
};

void law_defaults(struct law_params *p, enum law_kind kind, double rate_hz)
{
    memset(p, 0, sizeof *p);
    p->kind = kind;
    p->period = 1.0 / rate_hz;
    p->model = NOMINAL;
    p->k1 = 50.0;
    p->k2 = 40.0;
    p->k3 = 50.0;
    p->q_a = 1e6;
    p->q_d = 1e14;
    p->r = 1e-16 / 12.0; /* the DBC's 1e-8 m LVDT step, quantisation variance */
    double wc = fmin(40.0, rate_hz / 10.0);
    double per_speed = NOMINAL.area / NOMINAL.cp; /* rad/s of pump per m/s of piston */
    p->kp = per_speed * wc;
    p->ki = per_speed * wc * wc;
    p->soft_limit_m = 0.06;
}

static void mat_mul(int n, const double *a, const double *b, double *out)
{
    for (int i = 0; i < n; i++) {
        for (int j = 0; j < n; j++) {
            double acc = 0.0;
            for (int k = 0; k < n; k++) {
                acc += a[i * n + k] * b[k * n + j];
            }
            out[i * n + j] = acc;
        }
    }
}

/* Scaling and squaring with a 30-term Taylor series, as estimator.expm. */
static void expm5(const double m[NA * NA], double out[NA * NA])
{
    double norm = 0.0;
    for (int j = 0; j < NA; j++) {
        double col = 0.0;
        for (int i = 0; i < NA; i++) {
            col += fabs(m[i * NA + j]);
        }
        norm = fmax(norm, col);
    }
    int squarings = norm > 0.5 ? (int)fmax(0.0, ceil(log2(norm)) + 1.0) : 0;
    double scale = ldexp(1.0, -squarings);
    double a[NA * NA], term[NA * NA], tmp[NA * NA];
    for (int i = 0; i < NA * NA; i++) {
        a[i] = m[i] * scale;
        term[i] = out[i] = (i % (NA + 1) == 0) ? 1.0 : 0.0;
    }
    for (int n = 1; n < 30; n++) {
        mat_mul(NA, term, a, tmp);
        for (int i = 0; i < NA * NA; i++) {
            term[i] = tmp[i] / n;
            out[i] += term[i];
        }
    }
    for (int s = 0; s < squarings; s++) {
        mat_mul(NA, out, out, tmp);
        memcpy(out, tmp, sizeof tmp);
    }
}

void law_design(const struct law_params *p, struct law_gains *g)
{
    const struct law_model *m = &p->model;
    double s0 = 1.0 / m->v0a + 1.0 / m->v0b;
    double kappa0 = m->beta * m->area * m->area * s0 / m->mass;
    double b0 = m->beta * m->area * m->cp * s0 / m->mass;
    double aug[NA * NA] = {0};
    aug[0 * NA + 1] = 1.0;
    aug[1 * NA + 2] = 1.0;
    aug[2 * NA + 1] = -kappa0;
    aug[2 * NA + 3] = 1.0;
    aug[2 * NA + 4] = b0;
    for (int i = 0; i < NA * NA; i++) {
        aug[i] *= p->period;
    }
    double e[NA * NA];
    expm5(aug, e);
    for (int i = 0; i < N; i++) {
        for (int j = 0; j < N; j++) {
            g->phi[i][j] = e[i * NA + j];
        }
        g->gam[i] = e[i * NA + N];
    }
    /* Riccati recursion for H = [1 0 0 0] until the gain stops moving (rtol 1e-12) */
    double q[N] = {0.0, 0.0, p->q_a * p->period, p->q_d * p->period};
    double pm[N][N], pp[N][N] = {{0}}, t[N][N], k[N] = {0};
    for (int i = 0; i < N; i++) {
        pp[i][i] = 1e-6;
    }
    for (int it = 0; it < 20000; it++) {
        mat_mul(N, &g->phi[0][0], &pp[0][0], &t[0][0]);
        for (int i = 0; i < N; i++) {
            for (int j = 0; j < N; j++) {
                double acc = 0.0;
                for (int l = 0; l < N; l++) {
                    acc += t[i][l] * g->phi[j][l];
                }
                pm[i][j] = acc + (i == j ? q[i] : 0.0);
            }
        }
        double s = pm[0][0] + p->r;
        bool same = true;
        double kn[N];
        for (int i = 0; i < N; i++) {
            kn[i] = pm[i][0] / s;
            same = same && fabs(kn[i] - k[i]) <= 1e-12 * fabs(k[i]);
        }
        for (int i = 0; i < N; i++) {
            for (int j = 0; j < N; j++) {
                t[i][j] = pm[i][j] - kn[i] * pm[0][j];
            }
        }
        for (int i = 0; i < N; i++) {
            for (int j = 0; j < N; j++) {
                pp[i][j] = 0.5 * (t[i][j] + t[j][i]);
            }
        }
        memcpy(k, kn, sizeof k);
        if (same) {
            break;
        }
    }
    memcpy(g->k, k, sizeof k);
}

void law_reset(struct law_state *s)
{
    memset(s, 0, sizeof *s);
}

static void estimate(struct law_state *s, const struct law_gains *g, double y)
{
    double pred[N];
    for (int i = 0; i < N; i++) {
        pred[i] = g->phi[i][0] * s->x[0] + g->phi[i][1] * s->x[1] + g->phi[i][2] * s->x[2]
                  + g->phi[i][3] * s->x[3] + g->gam[i] * s->u;
    }
    double innov = y - pred[0];
    for (int i = 0; i < N; i++) {
        s->x[i] = pred[i] + g->k[i] * innov;
    }
}

/* The input gain b and the hydraulic stiffness over mass kappa at position x (MODEL.md). */
static void hydraulics(const struct law_model *m, double x, double *b, double *kappa)
{
    double va = fmax(m->v0a + m->area * x, 1e-3 * m->v0a);
    double vb = fmax(m->v0b - m->area * x, 1e-3 * m->v0b);
    double s = 1.0 / va + 1.0 / vb;
    *b = m->beta * m->area * m->cp * s / m->mass;
    *kappa = m->beta * m->area * m->area * s / m->mass;
}

static double bsc(const struct law_state *s, const struct law_params *p, const double ref[4])
{
    double x1 = s->x[0], x2 = s->x[1], x3 = s->x[2];
    double k1 = p->k1, k2 = p->k2, k3 = p->k3;
    double z1 = x1 - ref[0];
    double alpha1 = -k1 * z1 + ref[1];
    double z2 = x2 - alpha1;
    double alpha2 = -(k1 + k2) * z2 - (1.0 - k1 * k1) * z1 + ref[2];
    double z3 = x3 - alpha2;
    double z1dot = z2 - k1 * z1;
    double z2dot = z3 - k2 * z2 - z1;
    double alpha2dot = (k1 * k1 - 1.0) * z1dot - (k1 + k2) * z2dot + ref[3];
    double b, kappa;
    hydraulics(&p->model, x1, &b, &kappa);
    double pl = p->model.mass * x3 / p->model.area; /* load pressure from the acceleration */
    double fnom = -kappa * x2 - kappa / p->model.area * p->model.leak * pl;
    return (alpha2dot - k3 * z3 - z2 - fnom) / b;
}

static double pid(struct law_state *s, const struct law_params *p, double y, const double ref[4])
{
    double e = ref[0] - y;
    double u = p->kp * e + p->ki * s->integ + p->model.area / p->model.cp * ref[1];
    if (fabs(u) < p->model.omega_max || u * e < 0.0) { /* anti-windup: integrate unless saturated */
        s->integ += e * p->period;
    }
    return u;
}

double law_step(struct law_state *s, const struct law_params *p, const struct law_gains *g, double y,
                const double ref[4])
{
    if (!s->init) {
        s->x[0] = y;
        s->init = true;
    }
    if (isfinite(y)) {
        estimate(s, g, y);
    }
    double u = p->kind == LAW_BSC ? bsc(s, p, ref) : pid(s, p, y, ref);
    double wmax = p->model.omega_max;
    if (!isfinite(u)) {
        s->nonfinite++;
        u = 0.0;
    }
    s->saturated = fabs(u) > wmax;
    if (u > wmax) {
        u = wmax;
    } else if (u < -wmax) {
        u = -wmax;
    }
    s->u = u;
    return u;
}

void law_applied(struct law_state *s, double u)
{
    s->u = u;
}

void prefilter_step(struct prefilter *f, double tau, double h, double raw, double out[4])
{
    if (!f->started) {
        for (int j = 0; j < 4; j++) {
            f->s[j] = raw;
        }
        f->started = true;
    } else {
        int n = (int)fmax(1.0, ceil(h / (tau / 20.0)));
        double dt = h / n;
        double e = exp(-dt / tau);
        for (int i = 0; i < n; i++) {
            double prev = f->raw_last;
            for (int j = 0; j < 4; j++) {
                f->s[j] = prev + (f->s[j] - prev) * e;
                prev = f->s[j];
            }
        }
    }
    f->raw_last = raw;
    double *s = f->s;
    out[0] = s[3];
    out[1] = (s[2] - s[3]) / tau;
    out[2] = (s[1] - 2.0 * s[2] + s[3]) / (tau * tau);
    out[3] = (s[0] - 3.0 * s[1] + 3.0 * s[2] - s[3]) / (tau * tau * tau);
}
