/* The board's contract with the bench (docs/protocol.md): answer every EHA_LVDT with an
 * EHA_MotorSpeedCmd echoing its sample, answer a lockstep re-send (Repeat = 1) with the command
 * already computed, act only on frames that pass E2E (CRC, counter) and the DBC's ranges, follow
 * EHA_PositionDemand when streamed, obey EHA_BenchCommand, report in EHA_ControllerStatus. */
#include "board.h"

#include <math.h>
#include <string.h>

#include "e2e_p01.h"
#include "eha.h"

#define SAMPLE_MODULUS 65536u
#define SAMPLE_MAX_GAP 1024u /* protocols/codec.py: a larger jump ahead is out of window */
#define ALIVE_MODULUS 15u
#define MAX_REPEATS 3u       /* re-sends of one sample answered; more are duplicates */

enum { MODE_IDLE = 0, MODE_RUNNING = 1, MODE_FAULT = 3 };
enum { PLANT_MODE_LOCKSTEP = 2 }; /* EHA_PlantStatus.Mode's VAL_ */
enum { R_NONE = 0, R_LVDT_TIMEOUT = 1, R_SOFT_LIMIT = 2, R_ESTOP = 4, R_DISARMED = 5 };
enum { CMD_DISARM = 0, CMD_ARM = 1, CMD_ESTOP = 2 };
enum { TARGET_ALL = 0, TARGET_CONTROLLER = 1 };

enum verdict { V_OK, V_REPEAT, V_REJECT };

void board_init(struct board *b, const struct board_config *cfg, double now)
{
    memset(b, 0, sizeof *b);
    b->cfg = *cfg;
    law_defaults(&b->params, cfg->law, cfg->rate_hz);
    law_design(&b->params, &b->gains);
    law_reset(&b->law);
    b->armed = cfg->armed_at_start;
    b->disarm_reason = R_DISARMED;
    b->next_status = now;
}

/* Sequence check on a sample counter (16 bit): the verdict of protocols/e2e.py's SequenceChecker
 * without its resync (a jump over SAMPLE_MAX_GAP is rejected). */
/* The first frame, or the first after SESSION_GAP_S without one: a sequence begins. */
static bool begins(struct rx_seq *q, double now)
{
    q->renewed = q->started && now - q->last_time > SESSION_GAP_S;
    if (q->started && !q->renewed) {
        return false;
    }
    q->st.renewed += q->renewed;
    q->started = true;
    q->repeats = 0;
    q->last_time = now;
    q->st.accepted++;
    return true;
}

static enum verdict check_sample(struct rx_seq *q, uint16_t sample, bool repeat, double now)
{
    if (begins(q, now)) {
        q->last = sample;
        return V_OK;
    }
    uint32_t delta = (uint32_t)(sample - q->last) % SAMPLE_MODULUS;
    if (delta == 0 && repeat && q->repeats < MAX_REPEATS) {
        q->repeats++;
        q->last_time = now;
        q->st.repeated++;
        return V_REPEAT;
    }
    if (delta == 0) {
        q->st.duplicate++;
        return V_REJECT;
    }
    if (delta > SAMPLE_MODULUS / 2 || delta > SAMPLE_MAX_GAP) {
        q->st.reordered++;
        return V_REJECT;
    }
    q->last = sample;
    q->repeats = 0;
    q->last_time = now;
    q->st.accepted++;
    q->st.lost += delta - 1 + (repeat ? 1 : 0); /* a re-send first: its original was lost */
    return V_OK;
}

/* Sequence check on the P01 alive counter (0..14). */
static enum verdict check_alive(struct rx_seq *q, uint8_t alive, double now)
{
    if (begins(q, now)) {
        q->last = alive;
        return V_OK;
    }
    unsigned delta = (alive + ALIVE_MODULUS - q->last) % ALIVE_MODULUS;
    if (delta == 0) {
        q->st.duplicate++;
        return V_REJECT;
    }
    if (delta > ALIVE_MODULUS / 2) {
        q->st.reordered++;
        return V_REJECT;
    }
    q->last = alive;
    q->last_time = now;
    q->st.accepted++;
    q->st.lost += delta - 1;
    return V_OK;
}

/* Length and P01 check; counted as received either way. */
static bool e2e_ok(struct rx_seq *q, uint32_t id, const uint8_t *data, uint8_t len)
{
    q->st.received++;
    if (len != 8) {
        q->st.bad_length++;
        return false;
    }
    if (!eha_p01_valid(data, 8, (uint16_t)id)) {
        q->st.bad_crc++;
        return false;
    }
    return true;
}

static int send_command(struct board *b, struct board_tx *out)
{
    struct eha_eha_motor_speed_cmd_t m;
    eha_eha_motor_speed_cmd_init(&m);
    /* the fault switches act on every command, the LVDT timeout's zero command too */
    m.echo_sample = b->cfg.fault == FAULT_WRONG_ECHO ? (uint16_t)(b->answer_echo + 0x8000u) : b->answer_echo;
    m.enable = b->answer_enable;
    m.speed_cmd = b->answer_speed;
    out->id = EHA_EHA_MOTOR_SPEED_CMD_FRAME_ID;
    eha_eha_motor_speed_cmd_pack(out->data, &m, sizeof out->data);
    eha_p01_protect(out->data, 8, EHA_EHA_MOTOR_SPEED_CMD_FRAME_ID, &b->cmd_counter);
    if (b->cfg.fault == FAULT_BAD_CRC) {
        out->data[0] ^= 0xFFu; /* a CRC no receiver accepts */
    }
    b->commands_sent++;
    return 1;
}

static double reference_at(struct board *b, uint16_t sample, unsigned steps, double ref[4])
{
    if (b->streaming) {
        unsigned i = sample % DEMAND_RING;
        if (b->demand_valid[i] && b->demand_sample[i] == sample) {
            b->held_demand = b->demand_value[i];
            b->demand_valid[i] = false;
        } else {
            b->demand_late++; /* not come in time: the last one is held */
        }
    }
    prefilter_step(&b->ref_filter, b->cfg.demand_tau_s, steps * b->params.period, b->held_demand, ref);
    return ref[0];
}

static int on_lvdt(struct board *b, const uint8_t *data, uint8_t len, double now, struct board_tx *out)
{
    if (!e2e_ok(&b->lvdt, EHA_EHA_LVDT_FRAME_ID, data, len)) {
        return 0;
    }
    struct eha_eha_lvdt_t m;
    eha_eha_lvdt_unpack(&m, data, len);
    if (!eha_eha_lvdt_position_is_in_range(m.position) || !eha_eha_lvdt_sensor_ok_is_in_range(m.sensor_ok)) {
        b->lvdt.st.out_of_range++;
        return 0;
    }
    uint8_t alive = data[1] & 0x0Fu;
    bool repeat = m.repeat && !(b->lvdt.started && alive == b->lvdt.last_alive);
    enum verdict v = check_sample(&b->lvdt, m.sample, repeat, now);
    if (v == V_REJECT) {
        return 0;
    }
    if (b->lvdt.renewed) { /* a new session: its sample 0 is a new start for the law too */
        law_reset(&b->law);
        memset(&b->ref_filter, 0, sizeof b->ref_filter);
        b->have_sample = false;
        b->have_answer = false;
        b->held_demand = 0.0;
        /* what the last session's bench and plant said holds only if they still say it */
        b->streaming = b->streaming && now - b->demand.last_time <= SESSION_GAP_S;
        b->plant_lockstep = b->plant_lockstep && now - b->plant_status.last_time <= SESSION_GAP_S;
    }
    b->lvdt.last_alive = alive;
    b->last_lvdt_time = now;
    b->lvdt_timed_out = false;
    if (v == V_REPEAT) { /* the plant missed our answer: the same command again, nothing recomputed */
        if (!b->have_answer || b->silent) {
            return 0;
        }
        b->answers_repeated++;
        return send_command(b, out);
    }
    unsigned steps = 1;
    if (b->have_sample) {
        steps = (uint16_t)(m.sample - b->last_sample_raw);
        b->k += steps;
    } else {
        b->k = m.sample;
    }
    b->have_sample = true;
    b->last_sample_raw = m.sample;
    b->mode = b->estop ? MODE_FAULT : MODE_RUNNING;
    double y = eha_eha_lvdt_position_decode(m.position);
    double ref[4];
    reference_at(b, m.sample, steps, ref);
    double u = law_step(&b->law, &b->params, &b->gains, y, ref);
    if (b->armed && fabs(b->law.x[0]) > b->params.soft_limit_m) {
        b->armed = false;
        b->disarm_reason = R_SOFT_LIMIT;
    }
    bool drive = b->armed && !b->estop && m.sensor_ok;
    double cmd = drive ? u : 0.0;
    law_applied(&b->law, cmd);
    b->samples++;
    if (b->cfg.fault == FAULT_SILENT_AFTER && b->samples > b->cfg.silent_after_s * b->cfg.rate_hz) {
        b->silent = true;
    }
    b->answer_echo = m.sample;
    b->answer_enable = drive ? 1u : 0u;
    b->answer_speed = eha_eha_motor_speed_cmd_speed_cmd_encode(cmd);
    b->have_answer = true;
    return b->silent ? 0 : send_command(b, out);
}

static void on_demand(struct board *b, const uint8_t *data, uint8_t len, double now)
{
    if (!e2e_ok(&b->demand, EHA_EHA_POSITION_DEMAND_FRAME_ID, data, len)) {
        return;
    }
    struct eha_eha_position_demand_t m;
    eha_eha_position_demand_unpack(&m, data, len);
    if (!eha_eha_position_demand_demand_is_in_range(m.demand)) {
        b->demand.st.out_of_range++;
        return;
    }
    if (check_sample(&b->demand, m.sample, false, now) == V_REJECT) {
        return;
    }
    if (b->demand.renewed) { /* a new session's demands: the last one's are stale */
        memset(b->demand_valid, 0, sizeof b->demand_valid);
    }
    unsigned i = m.sample % DEMAND_RING;
    b->demand_sample[i] = m.sample;
    b->demand_value[i] = eha_eha_position_demand_demand_decode(m.demand);
    b->demand_valid[i] = true;
    b->streaming = true;
}

static void on_bench_command(struct board *b, const uint8_t *data, uint8_t len, double now)
{
    if (!e2e_ok(&b->bench, EHA_EHA_BENCH_COMMAND_FRAME_ID, data, len)) {
        return;
    }
    struct eha_eha_bench_command_t m;
    eha_eha_bench_command_unpack(&m, data, len);
    if (m.command > CMD_ESTOP || m.target > 2u) { /* no such value in the DBC's VAL_ */
        b->bench.st.out_of_range++;
        return;
    }
    if (check_alive(&b->bench, data[1] & 0x0Fu, now) == V_REJECT) {
        return;
    }
    if (b->bench.renewed) {
        b->bench_seen = false; /* a new bench: its first Sequence is new whatever its value */
    }
    if (b->bench_seen && m.sequence == b->bench_sequence) {
        return; /* a re-send of a command already obeyed */
    }
    b->bench_seen = true;
    b->bench_sequence = m.sequence;
    if (m.target != TARGET_ALL && m.target != TARGET_CONTROLLER) {
        return;
    }
    if (m.command == CMD_ESTOP) {
        b->estop = true; /* latched until the process restarts */
        b->armed = false;
        b->mode = MODE_FAULT;
    } else if (m.command == CMD_ARM) {
        b->armed = !b->estop;
    } else {
        b->armed = false;
        b->disarm_reason = R_DISARMED;
    }
}

/* A valid EHA_LVDT of a new sample whose streamed demand has not come while the plant runs in
 * lockstep (EHA_PlantStatus.Mode): it waits for it, since the bench's streamer can lag a busy host
 * there and the plant waits for the answer anyway; in real time a late demand is held and counted. */
static bool waits_for_demand(const struct board *b, const uint8_t *data, uint8_t len)
{
    if (!b->streaming || !b->plant_lockstep || len != 8 || !eha_p01_valid(data, 8, EHA_EHA_LVDT_FRAME_ID)) {
        return false;
    }
    struct eha_eha_lvdt_t m;
    eha_eha_lvdt_unpack(&m, data, len);
    unsigned i = m.sample % DEMAND_RING;
    bool answered = b->have_sample && m.sample == b->last_sample_raw; /* a re-send: computed already */
    return !answered && !(b->demand_valid[i] && b->demand_sample[i] == m.sample);
}

/* A valid EHA_LVDT of the sample that waits for its demand: the plant's re-send of it. */
static bool resends_pending(const struct board *b, const uint8_t *data, uint8_t len)
{
    if (!b->pending || len != 8 || !eha_p01_valid(data, 8, EHA_EHA_LVDT_FRAME_ID)) {
        return false;
    }
    struct eha_eha_lvdt_t held, m;
    eha_eha_lvdt_unpack(&held, b->pending_data, 8);
    eha_eha_lvdt_unpack(&m, data, len);
    return m.sample == held.sample;
}

/* The held LVDT, now: its demand came, its wait ran out, or another sample's LVDT arrived. */
static int release(struct board *b, double now, struct board_tx *out)
{
    if (!b->pending) {
        return 0;
    }
    b->pending = false;
    return on_lvdt(b, b->pending_data, 8, now, out);
}

static void on_plant_status(struct board *b, const uint8_t *data, uint8_t len, double now)
{
    if (!e2e_ok(&b->plant_status, EHA_EHA_PLANT_STATUS_FRAME_ID, data, len)
        || check_alive(&b->plant_status, data[1] & 0x0Fu, now) == V_REJECT) {
        return;
    }
    struct eha_eha_plant_status_t m;
    eha_eha_plant_status_unpack(&m, data, len);
    b->plant_lockstep = m.mode == PLANT_MODE_LOCKSTEP;
}

int board_rx(struct board *b, uint32_t id, const uint8_t *data, uint8_t len, double now, struct board_tx *out)
{
    int n;
    switch (id) {
    case EHA_EHA_LVDT_FRAME_ID:
        if (resends_pending(b, data, len)) {
            b->lvdt.st.received++;
            b->lvdt.st.repeated++; /* answered once, when its demand comes */
            return 0;
        }
        n = release(b, now, out);
        if (waits_for_demand(b, data, len)) {
            b->pending = true;
            memcpy(b->pending_data, data, 8);
            b->pending_until = now + DEMAND_WAIT_S;
            return n;
        }
        return n + on_lvdt(b, data, len, now, out + n);
    case EHA_EHA_POSITION_DEMAND_FRAME_ID:
        on_demand(b, data, len, now);
        return b->pending && !waits_for_demand(b, b->pending_data, 8) ? release(b, now, out) : 0;
    case EHA_EHA_BENCH_COMMAND_FRAME_ID:
        on_bench_command(b, data, len, now);
        return 0;
    case EHA_EHA_PLANT_STATUS_FRAME_ID:
        on_plant_status(b, data, len, now);
        return 0;
    default:
        return 0;
    }
}

static uint8_t reason(const struct board *b)
{
    if (b->estop) {
        return R_ESTOP;
    }
    if (!b->armed) {
        return b->disarm_reason;
    }
    return b->lvdt_timed_out ? R_LVDT_TIMEOUT : R_NONE;
}

uint32_t board_rejected(const struct board *b)
{
    const struct rx_stats *all[] = {&b->lvdt.st, &b->demand.st, &b->bench.st, &b->plant_status.st};
    uint32_t n = 0;
    for (unsigned i = 0; i < sizeof all / sizeof all[0]; i++) {
        const struct rx_stats *s = all[i];
        n += s->bad_crc + s->bad_length + s->duplicate + s->reordered + s->out_of_range;
    }
    return n;
}

static double status_period(const struct board *b)
{
    return fmin(0.1, 10.0 / b->cfg.rate_hz); /* rate/10 (100 Hz at 1 kHz), never slower than the DBC's 100 ms */
}

int board_tick(struct board *b, double now, struct board_tx *out)
{
    int n = b->pending && now >= b->pending_until ? release(b, now, out) : 0;
    if (b->silent) {
        return n;
    }
    if (b->cfg.lvdt_timeout_s > 0 && b->armed && b->have_sample && !b->lvdt_timed_out && !b->pending
        && now - b->last_lvdt_time > b->cfg.lvdt_timeout_s) { /* (a held LVDT has come: not a timeout) */
        b->lvdt_timed_out = true; /* nothing fresh to act on: tell the motor to stop, once */
        b->answer_echo = b->last_sample_raw;
        b->answer_enable = 0;
        b->answer_speed = 0;
        n += send_command(b, &out[n]);
    }
    if (now >= b->next_status) {
        struct eha_eha_controller_status_t m;
        eha_eha_controller_status_init(&m);
        m.mode = b->mode;
        m.armed = b->armed && !b->estop;
        m.saturated = b->law.saturated;
        m.estimator_healthy = b->law.nonfinite == 0;
        m.e_stop = b->estop;
        m.reason = reason(b);
        m.controller_type = (uint8_t)b->cfg.law;
        m.rejected = (uint16_t)board_rejected(b);
        out[n].id = EHA_EHA_CONTROLLER_STATUS_FRAME_ID;
        eha_eha_controller_status_pack(out[n].data, &m, sizeof out[n].data);
        eha_p01_protect(out[n].data, 8, EHA_EHA_CONTROLLER_STATUS_FRAME_ID, &b->status_counter);
        b->status_sent++;
        n++;
        b->next_status += status_period(b);
        if (b->next_status < now) { /* behind after a stall: no burst */
            b->next_status = now + status_period(b);
        }
    }
    return n;
}

double board_next_deadline(const struct board *b)
{
    double t = b->pending ? fmin(b->next_status, b->pending_until) : b->next_status;
    if (b->cfg.lvdt_timeout_s > 0 && b->armed && b->have_sample && !b->lvdt_timed_out && !b->pending) {
        t = fmin(t, b->last_lvdt_time + b->cfg.lvdt_timeout_s);
    }
    return t;
}
