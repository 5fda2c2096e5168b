/* eha-controller: the example controller board on a Linux SocketCAN raw socket. One thread, a
 * poll() loop driven by the EHA_LVDT frames; the board's logic is board.c. */
#define _DEFAULT_SOURCE /* struct ifreq, nanosleep, sigaction under -std=c99 */

#include <errno.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <math.h>
#include <net/if.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "board.h"
#include "cli.h"
#include "eha.h"
#include "report.h"
#include "selftest.h"

#define SEND_RETRIES 3

static volatile sig_atomic_t stop_requested;

static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static int open_can(const char *iface)
{
    int fd = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (fd < 0) {
        fprintf(stderr, "eha-controller: socket(PF_CAN): %s\n", strerror(errno));
        return -1;
    }
    struct ifreq ifr;
    memset(&ifr, 0, sizeof ifr);
    if (strlen(iface) >= sizeof ifr.ifr_name) {
        fprintf(stderr, "eha-controller: --iface: expected a name under %zu characters, got %s\n",
                sizeof ifr.ifr_name, iface);
        close(fd);
        return -1;
    }
    strcpy(ifr.ifr_name, iface);
    if (ioctl(fd, SIOCGIFINDEX, &ifr) < 0) {
        fprintf(stderr, "eha-controller: --iface %s: %s\n", iface, strerror(errno));
        close(fd);
        return -1;
    }
    /* only what the board listens to: the plant's LVDT and status, the bench's demand and commands */
    struct can_filter filters[] = {
        {EHA_EHA_LVDT_FRAME_ID, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG},
        {EHA_EHA_POSITION_DEMAND_FRAME_ID, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG},
        {EHA_EHA_BENCH_COMMAND_FRAME_ID, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG},
        {EHA_EHA_PLANT_STATUS_FRAME_ID, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG},
    };
    if (setsockopt(fd, SOL_CAN_RAW, CAN_RAW_FILTER, filters, sizeof filters) < 0) {
        fprintf(stderr, "eha-controller: CAN_RAW_FILTER: %s\n", strerror(errno));
        close(fd);
        return -1;
    }
    struct sockaddr_can addr;
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (bind(fd, (struct sockaddr *)&addr, sizeof addr) < 0) {
        fprintf(stderr, "eha-controller: bind %s: %s\n", iface, strerror(errno));
        close(fd);
        return -1;
    }
    return fd;
}

static unsigned long tx_dropped;

static void send_all(int fd, const struct board_tx *tx, int n)
{
    for (int i = 0; i < n; i++) {
        struct can_frame f;
        memset(&f, 0, sizeof f);
        f.can_id = tx[i].id;
        f.can_dlc = 8;
        memcpy(f.data, tx[i].data, 8);
        int tries = 0;
        while (write(fd, &f, sizeof f) != (ssize_t)sizeof f) {
            if ((errno != ENOBUFS && errno != EAGAIN && errno != EINTR) || ++tries > SEND_RETRIES) {
                tx_dropped++; /* a full queue: counted, the loop goes on */
                break;
            }
            struct timespec pause = {0, 100000};
            nanosleep(&pause, NULL);
        }
    }
}

/* One frame off the socket within timeout_s; false when none came. */
static bool read_frame(int fd, double timeout_s, struct can_frame *f)
{
    struct pollfd p = {fd, POLLIN, 0};
    int ms = timeout_s <= 0 ? 0 : (int)ceil(timeout_s * 1000.0);
    if (poll(&p, 1, ms > 1000 ? 1000 : ms) <= 0 || !(p.revents & POLLIN)) {
        return false;
    }
    ssize_t n = read(fd, f, sizeof *f);
    return n == (ssize_t)sizeof *f && !(f->can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG));
}

static void handle(int fd, struct board *b, const struct can_frame *f)
{
    struct board_tx tx[BOARD_TX_MAX];
    send_all(fd, tx, board_rx(b, f->can_id & CAN_SFF_MASK, f->data, f->can_dlc, now_s(), tx));
}

int main(int argc, char **argv)
{
    struct cli cli;
    int rc = cli_parse(argc, argv, &cli);
    if (rc != 0) {
        return rc == 1 ? 0 : rc;
    }
    if (cli.self_test != NULL) {
        return selftest_run(&cli);
    }
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    int fd = open_can(cli.iface);
    if (fd < 0) {
        return 1;
    }
    static struct board b;
    double t0 = now_s();
    board_init(&b, &cli.board, t0);
    fprintf(stderr, "eha-controller: on %s, law %s, %g Hz, fault %d, %s\n", cli.iface,
            cli.board.law == LAW_BSC ? "bsc" : "pid", cli.board.rate_hz, (int)cli.board.fault,
            cli.board.armed_at_start ? "armed at start" : "waiting for EHA_BenchCommand Arm");
    while (!stop_requested) {
        double now = now_s();
        if (cli.duration_s > 0 && now - t0 >= cli.duration_s) {
            break;
        }
        struct board_tx tx[BOARD_TX_MAX];
        send_all(fd, tx, board_tick(&b, now, tx));
        double deadline = board_next_deadline(&b);
        if (cli.duration_s > 0) {
            deadline = fmin(deadline, t0 + cli.duration_s);
        }
        struct can_frame f;
        if (!read_frame(fd, deadline - now_s(), &f)) {
            continue;
        }
        handle(fd, &b, &f);
    }
    close(fd);
    board_report(stdout, &b, tx_dropped);
    return 0;
}
