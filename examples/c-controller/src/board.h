/* The board's logic without any I/O: frames in (with the time they came), frames out. main.c puts
 * it on a SocketCAN socket; --self-test drives it from stdin. Fixed-size state, no heap. */
#ifndef EHA_BOARD_H
#define EHA_BOARD_H

#include <stdbool.h>
#include <stdint.h>

#include "law.h"

enum board_fault { FAULT_NONE, FAULT_BAD_CRC, FAULT_SILENT_AFTER, FAULT_WRONG_ECHO };

struct board_config {
    double rate_hz;         /* the plant's I/O rate: one LVDT sample is one law period */
    enum law_kind law;
    enum board_fault fault;
    double silent_after_s;  /* FAULT_SILENT_AFTER: silent from sample silent_after_s * rate_hz on */
    bool armed_at_start;
    double demand_tau_s;    /* prefilter of the streamed demand (controller_target's default, 0.02 s) */
    double lvdt_timeout_s;  /* no LVDT for this long while armed: one zero command, Reason LvdtTimeout */
};

/* A frame to send. */
struct board_tx {
    uint32_t id;
    uint8_t data[8];
};

#define BOARD_TX_MAX 4

/* Receive counters of one frame ID, by reason (the names of protocols/e2e.py's SequenceStats). */
struct rx_stats {
    uint32_t received, accepted, lost, duplicate, reordered, bad_crc, bad_length, out_of_range, repeated, renewed;
};

struct rx_seq {
    bool started;
    bool renewed;           /* the last frame accepted began a new sequence after an idle bus */
    uint16_t last;
    uint8_t last_alive;
    unsigned repeats;       /* re-sends of the last sample answered so far */
    double last_time;       /* when a frame was last accepted */
    struct rx_stats st;
};

/* No frame of an ID accepted for this long: the next one starts its sequence anew (a new session's
 * sample 0 and alive counter 0, for a board that outlives a run). Over the plant's lockstep give-up,
 * 2 s: inside a run such a gap cannot happen. */
#define SESSION_GAP_S 2.5

#define DEMAND_RING 64      /* demands buffered by sample: the bench streams 20 ahead */

struct board {
    struct board_config cfg;
    struct law_params params;
    struct law_gains gains;
    struct law_state law;
    struct prefilter ref_filter;
    bool armed, estop, lvdt_timed_out;
    uint8_t disarm_reason;                   /* why not armed: Disarmed or SoftLimit */
    uint8_t mode;
    uint8_t cmd_counter, status_counter;
    struct rx_seq lvdt, demand, bench, plant_status;
    bool plant_lockstep;                     /* EHA_PlantStatus.Mode says Lockstep: the plant waits for us */
    bool bench_seen;
    uint8_t bench_sequence;
    bool streaming;                          /* a demand has come: the reference is the stream */
    uint16_t demand_sample[DEMAND_RING];
    double demand_value[DEMAND_RING];
    bool demand_valid[DEMAND_RING];
    double held_demand;
    uint32_t demand_late;
    bool have_answer;                        /* the last sample's command, for a re-send of it */
    uint16_t answer_echo;
    uint8_t answer_enable;
    int32_t answer_speed;
    bool have_sample;
    uint16_t last_sample_raw;
    uint32_t samples;                        /* LVDT samples acted on */
    int64_t k;                               /* the plant's sample, unwrapped */
    double last_lvdt_time, next_status;
    uint32_t commands_sent, answers_repeated, status_sent;
    bool silent;
    bool pending;                            /* an EHA_LVDT held for its streamed demand (lockstep) */
    uint8_t pending_data[8];
    double pending_until;
};

/* Lockstep: how long an LVDT waits for its demand (controller_target's wait too); under the plant's
 * 2 s give-up; the plant's re-sends of that sample meanwhile are not answered separately. */
#define DEMAND_WAIT_S 1.0

void board_init(struct board *b, const struct board_config *cfg, double now);

/* A received frame; returns how many frames to send into out (at most BOARD_TX_MAX). */
int board_rx(struct board *b, uint32_t id, const uint8_t *data, uint8_t len, double now, struct board_tx *out);

/* Timers: the status frame when due, the LVDT timeout's zero command, an LVDT whose demand did not
 * come within DEMAND_WAIT_S (answered with the demand held). */
int board_tick(struct board *b, double now, struct board_tx *out);

/* When board_tick next has something to do (monotonic seconds). */
double board_next_deadline(const struct board *b);

/* Frames rejected so far over every ID the board listens to (EHA_ControllerStatus.Rejected). */
uint32_t board_rejected(const struct board *b);

#endif
