/* Decoding fuzz bytes into call arguments (shared by the fuzz/fuzz_*.c harnesses).
 *
 * Every value is one selector byte and its payload, so that the fuzzer mixes values near
 * a working problem (deep paths: solves that converge) with arbitrary and edge values:
 *   sel % 8 = 0: the nominal value        1: nominal + b/16        2: nominal * (1 + b/64)
 *             3: any 8 bytes as a double   4: an edge value (EDGES)  5: int16 / 100
 *             6, 7: the nominal value
 * Past the end of the input every byte reads as 0 (nominal values). */
#ifndef FUZZ_INPUT_H
#define FUZZ_INPUT_H

#include <float.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

typedef struct {
    const uint8_t *p;
    size_t n;
} fz_in;

static unsigned fz_u8(fz_in *in)
{
    if (!in->n) return 0;
    in->n--;
    return *in->p++;
}

static const double FZ_EDGES[] = {0.0, -0.0, 5e-324, 1e-308, 1e-160, 1e-30, 1e-3, 0.0099,
                                  0.01, 1.0, -1.0, 50.0, 50.0001, 1e3, 1e6, -1e6,
                                  1000000.0000001, -1000000.0000001, 1e300, -1e300, DBL_MAX,
                                  -DBL_MAX, HUGE_VAL, -HUGE_VAL, NAN, 3.141592653589793,
                                  -3.141592653589793, 1.5707963267948966, 9.81, 0.436, 20.0,
                                  5.0};

static double fz_double(fz_in *in, double nominal)
{
    unsigned sel = fz_u8(in), b;
    uint8_t raw[8];
    double d;
    int16_t h;
    size_t i;
    switch (sel % 8) {
    case 1: return nominal + (double)(int8_t)fz_u8(in) / 16.0;
    case 2: return nominal * (1.0 + (double)(int8_t)fz_u8(in) / 64.0);
    case 3:
        for (i = 0; i < 8; ++i) raw[i] = (uint8_t)fz_u8(in);
        memcpy(&d, raw, sizeof d);
        return d;
    case 4:
        b = fz_u8(in);
        return FZ_EDGES[b % (sizeof FZ_EDGES / sizeof FZ_EDGES[0])];
    case 5:
        b = fz_u8(in);
        h = (int16_t)(uint16_t)(b | (fz_u8(in) << 8));
        return (double)h / 100.0;
    default: return nominal;
    }
}

static void fz_vec(fz_in *in, double *v, const double *nominal, int n)
{
    int i;
    for (i = 0; i < n; ++i) v[i] = fz_double(in, nominal[i]);
}

/* A stage index: mostly in 0..hi, sometimes just outside or far outside. */
static int fz_index(fz_in *in, int hi)
{
    unsigned b = fz_u8(in);
    if (b < 240) return (int)(b % (unsigned)(hi + 1));
    switch (b % 4) {
    case 0: return -1;
    case 1: return hi + 1;
    case 2: return INT32_MIN;
    default: return INT32_MAX;
    }
}

#endif
