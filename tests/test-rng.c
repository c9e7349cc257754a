/*
 * test-rng.c - the counter-based generator against statistical truths:
 * SplitMix64's published first outputs, chi-square uniformity, no
 * correlation between neighbouring keys in any key word, avalanche, and
 * results that do not depend on the order of evaluation.
 */
#include "rng.h"
#include "test.h"

#include <stdint.h>
#include <string.h>

/* Pearson chi-square of n draws over 64 equal bins; dof = 63, so mean 63,
 * sd sqrt(126) = 11.2. The bound below is 63 + 6 sd: generous, yet a
 * generator with a visible bias or a bad low-bit pattern fails it by far. */
#define CHI2_BOUND_63 130.0

static double chi2_64(const int *bins, int n)
{
    double e = n / 64.0, x = 0;
    for (int i = 0; i < 64; i++)
        x += (bins[i] - e) * (bins[i] - e) / e;
    return x;
}

/* The draw of a five-word key with `word` set to i and the others fixed. */
static double unit_word(int word, uint64_t i)
{
    uint64_t k[5] = {12345, 7, 42, 99, 3};
    k[word] = i;
    return rng_unit(k[0], k[1], k[2], k[3], k[4]);
}

TEST(rng_splitmix_reference)
{
    /* rng_at(key, i) is SplitMix64's i-th output from state key. The first
     * three outputs from state 0 are the reference values published with
     * the algorithm (Vigna's splitmix64.c). */
    ASSERT(rng_at(0, 0) == 0xe220a8397b1dcdafull);
    ASSERT(rng_at(0, 1) == 0x6e789e6aa1b965f4ull);
    ASSERT(rng_at(0, 2) == 0x06c45d188009454full);
    /* Mix13 is a bijection fixing 0. */
    ASSERT(rng_mix64(0) == 0);
    /* The unit conversion: 53 bits, 1.0 never reached. */
    ASSERT(rng_to_unit(0) == 0.0);
    ASSERT(rng_to_unit(~0ull) == 1.0 - 1.0 / 9007199254740992.0);
    ASSERT(rng_to_unit(~0ull) < 1.0);
    ASSERT(rng_to_unit(1ull << 11) == 1.0 / 9007199254740992.0);
}

TEST(rng_uniform_chi_square)
{
    enum { N = 1000000 };
    int bins[64];
    /* Along a stream. */
    memset(bins, 0, sizeof bins);
    uint64_t key = rng_hash(1, 2, 3, 4, 5);
    for (int i = 0; i < N; i++) {
        double u = rng_unit_at(key, (uint64_t)i);
        ASSERT(u >= 0 && u < 1);
        bins[(int)(u * 64)]++;
    }
    double x = chi2_64(bins, N);
    fprintf(stderr, "  stream chi2 = %.1f (dof 63)\n", x);
    ASSERT(x < CHI2_BOUND_63);
    /* The low bits too (the part a weak mixer gets wrong). */
    memset(bins, 0, sizeof bins);
    for (int i = 0; i < N; i++)
        bins[rng_at(key, (uint64_t)i) & 63]++;
    x = chi2_64(bins, N);
    fprintf(stderr, "  low bits chi2 = %.1f\n", x);
    ASSERT(x < CHI2_BOUND_63);
    /* Counting in each key word in turn. */
    for (int w = 0; w < 5; w++) {
        memset(bins, 0, sizeof bins);
        for (int i = 0; i < N / 5; i++)
            bins[(int)(unit_word(w, (uint64_t)i) * 64)]++;
        x = chi2_64(bins, N / 5);
        fprintf(stderr, "  key word %d chi2 = %.1f\n", w, x);
        ASSERT(x < CHI2_BOUND_63);
    }
}

TEST(rng_neighbour_keys_uncorrelated)
{
    /* Pearson correlation between the draws of consecutive counters, in the
     * stream and in each key word; also between lag 2 and between the two
     * halves of a shooter/receiver swap. For independent uniforms the
     * sample correlation has sd 1/sqrt(n) = 1e-3 at n = 1e6; bound 5 sd. */
    enum { N = 1000000 };
    for (int w = -1; w < 5; w++) {
        double sx = 0, sy = 0, sxx = 0, syy = 0, sxy = 0, sz = 0, sxz = 0, szz = 0;
        uint64_t key = rng_hash(77, 1, 2, 3, 4);
        int n = w < 0 ? N : N / 4;
        for (int i = 0; i < n; i++) {
            double a, b, c;
            if (w < 0) {
                a = rng_unit_at(key, (uint64_t)i);
                b = rng_unit_at(key, (uint64_t)i + 1);
                c = rng_unit_at(key, (uint64_t)i + 2);
            } else {
                a = unit_word(w, (uint64_t)i);
                b = unit_word(w, (uint64_t)i + 1);
                c = unit_word(w, (uint64_t)i + 2);
            }
            sx += a, sy += b, sz += c;
            sxx += a * a, syy += b * b, szz += c * c;
            sxy += a * b, sxz += a * c;
        }
        double mx = sx / n, my = sy / n, mz = sz / n;
        double vx = sxx / n - mx * mx, vy = syy / n - my * my, vz = szz / n - mz * mz;
        double r1 = (sxy / n - mx * my) / sqrt(vx * vy);
        double r2 = (sxz / n - mx * mz) / sqrt(vx * vz);
        fprintf(stderr, "  %s%d: corr(lag 1) = %+.5f corr(lag 2) = %+.5f\n",
                w < 0 ? "stream" : "key word ", w < 0 ? 0 : w, r1, r2);
        double bound = 5 / sqrt((double)n);
        ASSERT(fabs(r1) < bound);
        ASSERT(fabs(r2) < bound);
        /* Mean and variance of U(0,1): 1/2 and 1/12. */
        ASSERT_NEAR(mx, 0.5, 5 * sqrt(1.0 / 12 / n));
        ASSERT_NEAR(vx, 1.0 / 12, 0.002);
    }
    /* Swapping two words gives a different, unrelated draw. */
    int same = 0;
    for (uint64_t i = 0; i < 1000; i++)
        same += rng_hash(1, 2, i, i + 1, 0) == rng_hash(1, 2, i + 1, i, 0);
    ASSERT_EQ(same, 0);
}

TEST(rng_avalanche)
{
    /* Flipping any one bit of any key word flips each output bit with
     * probability 1/2. T trials per input bit: the count per output bit is
     * Binomial(T, 1/2), sd sqrt(T)/2 = 10 at T = 400; bound 6 sd. */
    enum { T = 400 };
    int worst = 0;
    for (int w = 0; w < 5; w++) {
        for (int bit = 0; bit < 64; bit++) {
            int count[64] = {0};
            for (int t = 0; t < T; t++) {
                uint64_t k[5], k2[5];
                for (int j = 0; j < 5; j++)
                    k[j] = rng_hash(999, (uint64_t)w, (uint64_t)bit, (uint64_t)t, (uint64_t)j);
                if (t & 1) /* half the trials from small, counter-like keys */
                    for (int j = 0; j < 5; j++)
                        k[j] = (uint64_t)(t * 5 + j);
                memcpy(k2, k, sizeof k);
                k2[w] ^= 1ull << bit;
                uint64_t d = rng_hash(k[0], k[1], k[2], k[3], k[4]) ^
                             rng_hash(k2[0], k2[1], k2[2], k2[3], k2[4]);
                for (int o = 0; o < 64; o++)
                    count[o] += (int)((d >> o) & 1);
            }
            for (int o = 0; o < 64; o++) {
                int dev = abs(count[o] - T / 2);
                if (dev > worst)
                    worst = dev;
            }
        }
    }
    fprintf(stderr, "  worst avalanche deviation: %d of %d (bound %d)\n", worst, T, 60);
    ASSERT(worst <= 60);
}

TEST(rng_deterministic)
{
    /* A pure function: the same keys in any order give the same bits, and
     * distinct counters in one word never collide (each step is a
     * bijection in its word). */
    enum { N = 4096 };
    static uint64_t fwd[N], rev[N];
    for (int i = 0; i < N; i++)
        fwd[i] = rng_hash(5, (uint64_t)i, 2, (uint64_t)i * 7, 1);
    for (int i = N - 1; i >= 0; i--)
        rev[i] = rng_hash(5, (uint64_t)i, 2, (uint64_t)i * 7, 1);
    ASSERT(memcmp(fwd, rev, sizeof fwd) == 0);
    for (int i = 0; i < N; i++)
        for (int j = i + 1; j < N; j++)
            ASSERT(fwd[i] != fwd[j]);
    /* rng_unit is rng_to_unit of rng_hash; rng_at is one more step. */
    ASSERT(rng_unit(1, 2, 3, 4, 5) == rng_to_unit(rng_hash(1, 2, 3, 4, 5)));
    ASSERT(rng_at(rng_hash(1, 2, 3, 4, 5), 6) == rng_step(rng_hash(1, 2, 3, 4, 5), 6));
    ASSERT(rng_hash(1, 2, 3, 4, 5) != rng_hash(1, 2, 3, 4, 6));
    ASSERT(rng_hash(0, 0, 0, 0, 0) != rng_hash(0, 0, 0, 0, 1));
}
