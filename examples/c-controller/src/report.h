/* The board's counters as one JSON line: printed at exit (and at the end of --self-test frames). */
#ifndef EHA_BOARD_REPORT_H
#define EHA_BOARD_REPORT_H

#include <stdio.h>

#include "board.h"

void board_report(FILE *out, const struct board *b, unsigned long tx_dropped);

#endif
