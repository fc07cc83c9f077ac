/* An independent register-only f32 FMA loop, to check `dha bench peaks` against: CHAINS
 * independent accumulators, no memory operands, on AVX2 (256-bit) or AVX-512 (512-bit).
 *
 *   gcc -O3 -mavx2 -mfma -DCHAINS=12 koopman/bench/peak.c -o peak && ./peak
 *   gcc -O3 -mavx512f -DWIDE -DCHAINS=16 koopman/bench/peak.c -o peak && ./peak
 *
 * Prints the best GFLOP/s of 7 runs of 2^22 rounds. koopman/bench/peak.sh runs both ISAs at
 * several chain counts beside `dha bench peaks`. */
#include <immintrin.h>
#include <stdio.h>
#include <time.h>

#ifndef CHAINS
#define CHAINS 12
#endif

#ifdef WIDE
typedef __m512 vec;
#define LANES 16
#define SET1 _mm512_set1_ps
#define FMA _mm512_fmadd_ps
#define ADD _mm512_add_ps
#define SUM _mm512_reduce_add_ps
#else
typedef __m256 vec;
#define LANES 8
#define SET1 _mm256_set1_ps
#define FMA _mm256_fmadd_ps
#define ADD _mm256_add_ps
static float SUM(vec v) {
    float f[8];
    _mm256_storeu_ps(f, v);
    return f[0] + f[1] + f[2] + f[3] + f[4] + f[5] + f[6] + f[7];
}
#endif

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

int main(void) {
    volatile float x = 0.999f, y = 1e-3f;
    const long iters = 1L << 22;
    double best = 0.0;
    float sink = 0.0f;
    for (int run = 0; run < 7; run++) {
        vec a = SET1(x), b = SET1(y), acc[CHAINS];
        /* Distinct starts: chains that start equal compute equal values, and gcc's value numbering
         * then merges them into one chain (measured: one latency-bound chain counted CHAINS times). */
        for (int c = 0; c < CHAINS; c++) acc[c] = SET1(y * (float)c);
        double t = now();
        for (long i = 0; i < iters; i++) {
#pragma GCC unroll 32
            for (int c = 0; c < CHAINS; c++) acc[c] = FMA(a, acc[c], b);
        }
        t = now() - t;
        vec total = SET1(0.0f);
        for (int c = 0; c < CHAINS; c++) total = ADD(total, acc[c]);
        sink += SUM(total);
        double g = 2.0 * CHAINS * LANES * (double)iters / t / 1e9;
        if (g > best) best = g;
    }
    printf("%.1f\n", best);
    return sink == 12345.0f;
}
