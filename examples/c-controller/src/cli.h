/* The command line of eha-controller (README.md). */
#ifndef EHA_BOARD_CLI_H
#define EHA_BOARD_CLI_H

#include <stdbool.h>

#include "board.h"

struct cli {
    const char *iface;
    const char *self_test;  /* "frames" or "law": no socket, stdin to stdout */
    double duration_s;      /* 0: until SIGINT/SIGTERM */
    struct board_config board;
};

/* 0 on success; otherwise prints what was expected and what came, and returns 2 (usage). */
int cli_parse(int argc, char **argv, struct cli *out);

#endif
