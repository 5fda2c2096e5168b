/* --self-test: the board's pure parts from stdin to stdout, no CAN interface needed.
 *   frames: lines "RX <t_s> <id hex> <data hex>" or "TICK <t_s>"; each frame the board sends is
 *           printed as "TX <id hex> <data hex>"; the counters (report.h) as the last line.
 *   law:    first line out "GAINS k0 k1 k2 k3" (the estimator's Kalman gain); then per input line
 *           "y x_d x_d' x_d'' x_d'''" one law step, armed, printed as the command (%.17g). */
#ifndef EHA_BOARD_SELFTEST_H
#define EHA_BOARD_SELFTEST_H

#include "cli.h"

int selftest_run(const struct cli *cli);

#endif
