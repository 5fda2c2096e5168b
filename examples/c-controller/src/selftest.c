#include "selftest.h"

#include <inttypes.h>
#include <stdio.h>
#include <string.h>

#include "report.h"

static void put(const struct board_tx *tx, int n)
{
    for (int i = 0; i < n; i++) {
        printf("TX %03" PRIX32 " ", tx[i].id);
        for (int j = 0; j < 8; j++) {
            printf("%02X", tx[i].data[j]);
        }
        printf("\n");
    }
}

static int frames(const struct cli *cli)
{
    static struct board b; /* static: the board's state is not on a small stack either */
    struct board_tx tx[BOARD_TX_MAX];
    char line[256];
    bool started = false;
    while (fgets(line, sizeof line, stdin) != NULL) {
        double t;
        char hex[17] = {0};
        unsigned id;
        if (sscanf(line, "RX %lf %x %16s", &t, &id, hex) == 3) {
            if (!started) {
                board_init(&b, &cli->board, t);
                started = true;
            }
            uint8_t data[8] = {0};
            uint8_t len = (uint8_t)(strlen(hex) / 2);
            for (unsigned i = 0; i < len; i++) {
                unsigned byte;
                if (sscanf(hex + 2 * i, "%2x", &byte) != 1) {
                    fprintf(stderr, "eha-controller --self-test: expected hex data, got %s\n", hex);
                    return 2;
                }
                data[i] = (uint8_t)byte;
            }
            put(tx, board_rx(&b, id, data, len, t, tx));
        } else if (sscanf(line, "TICK %lf", &t) == 1) {
            if (!started) {
                board_init(&b, &cli->board, t);
                started = true;
            }
            put(tx, board_tick(&b, t, tx));
        } else {
            fprintf(stderr, "eha-controller --self-test frames: expected 'RX t id hex' or 'TICK t', got %s", line);
            return 2;
        }
        fflush(stdout); /* a line in, its frames out: a bridge can drive the board frame by frame */
    }
    if (!started) {
        board_init(&b, &cli->board, 0.0);
    }
    board_report(stdout, &b, 0);
    return 0;
}

static int law(const struct cli *cli)
{
    struct law_params p;
    struct law_gains g;
    struct law_state s;
    law_defaults(&p, cli->board.law, cli->board.rate_hz);
    law_design(&p, &g);
    law_reset(&s);
    printf("GAINS %.17g %.17g %.17g %.17g\n", g.k[0], g.k[1], g.k[2], g.k[3]);
    double y, ref[4];
    char line[512];
    while (fgets(line, sizeof line, stdin) != NULL) {
        if (sscanf(line, "%lf %lf %lf %lf %lf", &y, &ref[0], &ref[1], &ref[2], &ref[3]) != 5) {
            fprintf(stderr, "eha-controller --self-test law: expected 'y x_d x_d1 x_d2 x_d3', got %s", line);
            return 2;
        }
        double u = law_step(&s, &p, &g, y, ref);
        law_applied(&s, u);
        printf("%.17g\n", u);
    }
    return 0;
}

int selftest_run(const struct cli *cli)
{
    return strcmp(cli->self_test, "law") == 0 ? law(cli) : frames(cli);
}
