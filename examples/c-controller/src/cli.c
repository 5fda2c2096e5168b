#include "cli.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const char USAGE[] =
    "usage: eha-controller --iface IFACE [--rate-hz HZ] [--law bsc|pid]\n"
    "                      [--fault none|bad-crc|silent-after=S|wrong-echo] [--duration-s S] [--armed-at-start]\n"
    "                      [--lvdt-timeout-s S] [--demand-tau-s S]\n"
    "       eha-controller --self-test frames|law [same options]\n";

static int bad(const char *what, const char *got)
{
    fprintf(stderr, "eha-controller: %s, got %s\n%s", what, got ? got : "nothing", USAGE);
    return 2;
}

static bool number(const char *text, double *out)
{
    char *end = NULL;
    double v = strtod(text, &end);
    if (end == text || *end != '\0' || !isfinite(v)) {
        return false;
    }
    *out = v;
    return true;
}

struct choice {
    const char *name;
    int value;
};

static const struct choice LAWS[] = {{"bsc", LAW_BSC}, {"pid", LAW_PID}, {NULL, 0}};
static const struct choice FAULTS[] = {
    {"none", FAULT_NONE}, {"bad-crc", FAULT_BAD_CRC}, {"wrong-echo", FAULT_WRONG_ECHO}, {NULL, 0}};

/* The value of the entry named `text` in a table that ends with a NULL name: one lookup for every
 * option that takes a name. */
static bool choose(const char *text, const struct choice *table, int *out)
{
    for (const struct choice *c = table; c->name != NULL; c++) {
        if (strcmp(text, c->name) == 0) {
            *out = c->value;
            return true;
        }
    }
    return false;
}

int cli_parse(int argc, char **argv, struct cli *out)
{
    memset(out, 0, sizeof *out);
    out->board.rate_hz = 1000.0;
    out->board.law = LAW_PID;
    out->board.fault = FAULT_NONE;
    out->board.demand_tau_s = 0.02;
    out->board.lvdt_timeout_s = -1.0; /* default below, from the rate */
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(a, "--armed-at-start") == 0) {
            out->board.armed_at_start = true;
            continue;
        }
        if (strcmp(a, "--help") == 0 || strcmp(a, "-h") == 0) {
            fputs(USAGE, stdout);
            return 1;
        }
        if (v == NULL) {
            return bad(a[0] == '-' ? "expected a value after the option" : "expected an option", a);
        }
        i++;
        if (strcmp(a, "--iface") == 0) {
            out->iface = v;
        } else if (strcmp(a, "--self-test") == 0) {
            if (strcmp(v, "frames") != 0 && strcmp(v, "law") != 0) {
                return bad("--self-test: expected frames or law", v);
            }
            out->self_test = v;
        } else if (strcmp(a, "--rate-hz") == 0) {
            if (!number(v, &out->board.rate_hz) || out->board.rate_hz <= 0) {
                return bad("--rate-hz: expected a rate > 0", v);
            }
        } else if (strcmp(a, "--duration-s") == 0) {
            if (!number(v, &out->duration_s) || out->duration_s < 0) {
                return bad("--duration-s: expected seconds >= 0", v);
            }
        } else if (strcmp(a, "--lvdt-timeout-s") == 0) {
            if (!number(v, &out->board.lvdt_timeout_s) || out->board.lvdt_timeout_s < 0) {
                return bad("--lvdt-timeout-s: expected seconds >= 0 (0: off)", v);
            }
        } else if (strcmp(a, "--demand-tau-s") == 0) {
            if (!number(v, &out->board.demand_tau_s) || out->board.demand_tau_s <= 0) {
                return bad("--demand-tau-s: expected seconds > 0", v);
            }
        } else if (strcmp(a, "--law") == 0) {
            int law;
            if (!choose(v, LAWS, &law)) {
                return bad("--law: expected bsc or pid", v);
            }
            out->board.law = (enum law_kind)law;
        } else if (strcmp(a, "--fault") == 0) {
            int fault;
            if (choose(v, FAULTS, &fault)) {
                out->board.fault = (enum board_fault)fault;
            } else if (strncmp(v, "silent-after=", 13) == 0 && number(v + 13, &out->board.silent_after_s)
                       && out->board.silent_after_s >= 0) {
                out->board.fault = FAULT_SILENT_AFTER;
            } else {
                return bad("--fault: expected none, bad-crc, silent-after=S (S >= 0) or wrong-echo", v);
            }
        } else {
            return bad("expected one of --iface --rate-hz --law --fault --duration-s --armed-at-start "
                       "--lvdt-timeout-s --demand-tau-s --self-test", a);
        }
    }
    if (out->board.lvdt_timeout_s < 0) {
        out->board.lvdt_timeout_s = fmax(0.05, 5.0 / out->board.rate_hz);
    }
    if (out->self_test == NULL && out->iface == NULL) {
        return bad("--iface: expected a SocketCAN interface such as vcan0", NULL);
    }
    return 0;
}
