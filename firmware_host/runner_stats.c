/* Tick-time histogram: see runner_stats.h. */
#include "runner_stats.h"

void runner_hist_add(runner_hist *h, double us)
{
    long b;
    if (!(us >= 0.0))
        us = 0.0;
    b = us >= RUNNER_HIST_US ? RUNNER_HIST_US : (long)us;
    h->bins[b]++;
    h->n++;
    h->sum_us += us;
    if (us > h->max_us)
        h->max_us = us;
}

double runner_hist_quantile(const runner_hist *h, double q)
{
    uint64_t rank, acc = 0;
    long b;
    if (h->n == 0)
        return 0.0;
    if (q < 0.0) q = 0.0;
    if (q > 1.0) q = 1.0;
    rank = (uint64_t)(q * (double)(h->n - 1));    /* 0-based rank of the sample */
    for (b = 0; b <= RUNNER_HIST_US; ++b) {
        acc += h->bins[b];
        if (acc > rank)
            return b == RUNNER_HIST_US ? h->max_us : (double)b + 0.5;
    }
    return h->max_us;
}
