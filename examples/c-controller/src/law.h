/* Control laws of the example board: the chapter's back-stepping controller (BSC, eq. 31) on a
 * position-only Kalman estimator, and a PID on the LVDT. Pure functions over explicit state, no
 * I/O, no heap: the same step runs on the bus and in --self-test. */
#ifndef EHA_BOARD_LAW_H
#define EHA_BOARD_LAW_H

#include <stdbool.h>

enum law_kind { LAW_BSC = 0, LAW_PID = 3 };  /* the values of EHA_ControllerStatus.ControllerType */

/* What the board believes about the plant: Table 1's nominal values (controller_target/config.py). */
struct law_model {
    double area, cp, mass, beta, v0a, v0b, leak, omega_max;
};

struct law_params {
    enum law_kind kind;
    double period;            /* s: one LVDT sample */
    double k1, k2, k3;        /* BSC gains, 1/s */
    double q_a, q_d, r;       /* estimator: jerk and disturbance noise densities, measurement variance */
    double kp, ki;            /* PID, rad/s per m and rad/s per m s */
    double soft_limit_m;      /* disarm outside +- this */
    struct law_model model;
};

/* The estimator's discrete model [x, v, a, d] and its steady-state Kalman gain. */
struct law_gains {
    double phi[4][4];
    double gam[4];
    double k[4];
};

struct law_state {
    double x[4];              /* estimate: position, velocity, acceleration, disturbance */
    double u;                 /* the command applied last period (the estimator's input) */
    double integ;             /* PID integral of the error */
    bool init;
    bool saturated;
    unsigned nonfinite;       /* law outputs that were not finite (sent as 0) */
};

/* The defaults for a kind at a rate: BSC with Table 2's gains (k1 50, k2 40, k3 50, q_d 1e14,
 * designed for 10 kHz); PID as a velocity source with bandwidth min(40, rate/10) rad/s. */
void law_defaults(struct law_params *p, enum law_kind kind, double rate_hz);

/* Zero-order-hold model and the Riccati iteration to the steady-state gain (once, at start-up). */
void law_design(const struct law_params *p, struct law_gains *g);

void law_reset(struct law_state *s);

/* One control period: estimate on y, then the law for ref = [x_d, x_d', x_d'', x_d''']. Returns
 * the command, saturated at the model's omega_max, 0 when not finite. The estimator's input for
 * the next period is set with law_applied(). */
double law_step(struct law_state *s, const struct law_params *p, const struct law_gains *g, double y,
                const double ref[4]);

/* The command actually sent (0 while disarmed): what the estimator predicts with next period. */
void law_applied(struct law_state *s, double u);

/* The 4th-order critically damped prefilter 1/(tau s + 1)^4 of a held demand, integrated exactly as
 * controller_target/references.py does; out = [x_d, x_d', x_d'', x_d''']. */
struct prefilter {
    double s[4];
    double raw_last;
    bool started;
};

void prefilter_step(struct prefilter *f, double tau, double h, double raw, double out[4]);

#endif
