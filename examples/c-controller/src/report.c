#include "report.h"

#include <inttypes.h>

static void stats(FILE *out, const char *name, const struct rx_stats *s, const char *sep)
{
    fprintf(out,
            "\"%s\": {\"received\": %" PRIu32 ", \"accepted\": %" PRIu32 ", \"lost\": %" PRIu32
            ", \"duplicate\": %" PRIu32 ", \"reordered\": %" PRIu32 ", \"bad_crc\": %" PRIu32
            ", \"bad_length\": %" PRIu32 ", \"out_of_range\": %" PRIu32 ", \"repeated\": %" PRIu32
            ", \"renewed\": %" PRIu32 "}%s",
            name, s->received, s->accepted, s->lost, s->duplicate, s->reordered, s->bad_crc, s->bad_length,
            s->out_of_range, s->repeated, s->renewed, sep);
}

void board_report(FILE *out, const struct board *b, unsigned long tx_dropped)
{
    fprintf(out, "{\"samples\": %" PRIu32 ", \"commands_sent\": %" PRIu32 ", \"answers_repeated\": %" PRIu32
            ", \"status_sent\": %" PRIu32 ", \"rejected\": %" PRIu32 ", \"demand_late\": %" PRIu32
            ", \"armed\": %s, \"estop\": %s, \"silent\": %s, \"tx_dropped\": %lu, \"rx\": {",
            b->samples, b->commands_sent, b->answers_repeated, b->status_sent, board_rejected(b), b->demand_late,
            b->armed ? "true" : "false", b->estop ? "true" : "false", b->silent ? "true" : "false", tx_dropped);
    stats(out, "EHA_LVDT", &b->lvdt.st, ", ");
    stats(out, "EHA_PositionDemand", &b->demand.st, ", ");
    stats(out, "EHA_BenchCommand", &b->bench.st, ", ");
    stats(out, "EHA_PlantStatus", &b->plant_status.st, "");
    fprintf(out, "}}\n");
    fflush(out);
}
