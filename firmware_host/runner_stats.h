/* Tick-time statistics without allocation: a 1 us histogram up to 50 ms plus the exact
 * maximum, so the median and p99 of hours of ticks cost a fixed 200 kB. */
#ifndef RUNNER_STATS_H
#define RUNNER_STATS_H

#include <stdint.h>

#define RUNNER_HIST_US 50000

typedef struct {
    uint32_t bins[RUNNER_HIST_US + 1];   /* last bin: >= 50 ms */
    uint64_t n;
    double max_us, sum_us;
} runner_hist;

void runner_hist_add(runner_hist *h, double us);
/* the q-quantile (0..1) in us, to 1 us (0 when empty) */
double runner_hist_quantile(const runner_hist *h, double q);

#endif
