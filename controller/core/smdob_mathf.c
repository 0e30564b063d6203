/* The float build's exp and log (smdob.h: smdob_expf, smdob_logf), in plain float
 * arithmetic and integer bit moves, so that the host and a microcontroller compiling this
 * source with -ffp-contract=off compute the same bits: libm's expf/logf differ among
 * C libraries (newlib's are built with fused multiply-adds and are not correctly rounded).
 * Both are within 1 ulp of the exact value over every finite float (tests/test_core.py).
 * The double build uses the host's exp and log and does not compile this file's body. */
#include "smdob.h"

#ifdef SMDOB_FLOAT
#include <stdint.h>
#include <string.h>

static uint32_t bits_of(float f)
{
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    return u;
}

static float float_of(uint32_t u)
{
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

/* ln 2 = LN2_HI + LN2_LO, LN2_HI with its low 9 bits zero: k * LN2_HI is exact for |k| < 2**8 */
#define LN2_HI 6.93145751953125e-01f
#define LN2_LO 1.42860676533018704e-06f
#define INV_LN2 1.44269502162933349609375f

/* 2**k for -126 <= k <= 127, built from its exponent field */
static float two_to(int k) { return float_of((uint32_t)(k + 127) << 23); }

float smdob_expf(float x)
{
    float r, q, p;
    int k;
    if (x != x) return x;                          /* NaN */
    if (x > 88.72283935546875f) return 3.0e38f * 3.0e38f; /* beyond ln(FLT_MAX): +inf */
    if (x < -103.97208404541015625f) return 0.0f;  /* below half the least subnormal */
    k = (int)(x * INV_LN2 + (x < 0.0f ? -0.5f : 0.5f)); /* x = k ln 2 + r, |r| <= ln 2 / 2 */
    r = (x - (float)k * LN2_HI) - (float)k * LN2_LO;
    /* exp(r) by its Taylor polynomial to r**7 / 7!: the remainder is below 2**-28 on |r| <= ln 2 / 2 */
    q = 0.5f + r * (1.66666671633720398e-01f + r * (4.16666679084300995e-02f + r * (8.33333376795053482e-03f +
        r * (1.38888892251998186e-03f + r * 1.98412701138295233e-04f))));
    p = 1.0f + (r + r * r * q);                    /* the one rounding that counts is the last */
    if (k > 127) return p * two_to(127) * two_to(k - 127);
    if (k < -126) return p * two_to(k + 100) * two_to(-100);
    return p * two_to(k);
}

float smdob_logf(float x)
{
    uint32_t u = bits_of(x);
    float m, f, s, z, R, hfsq, dk;
    int k = 0;
    if (x != x || x < 0.0f) return (x - x) / (x - x); /* NaN, and log of a negative number */
    if (x == 0.0f) return -1.0f / (x * x);         /* -inf */
    if (u >= 0x7f800000u) return x;                /* +inf */
    if (u < 0x00800000u) {                         /* subnormal: scale by 2**25 */
        x *= 33554432.0f;
        u = bits_of(x);
        k = -25;
    }
    k += (int)(u >> 23) - 127;                     /* x = 2**k m, 1 <= m < 2 */
    m = float_of((u & 0x007fffffu) | 0x3f800000u);
    if (m > 1.41421353816986083984375f) {          /* then sqrt(1/2) < m <= sqrt(2) */
        m *= 0.5f;
        k += 1;
    }
    f = m - 1.0f;                                  /* exact */
    s = f / (2.0f + f);                            /* log(1 + f) = 2 atanh(s) */
    z = s * s;
    /* R = 2 (s**2 / 3 + s**4 / 5 + ...), to s**8: the remainder is below 2**-30 of log(1 + f) */
    R = z * (6.66666686534881591797e-01f + z * (4.00000005960464477539e-01f +
        z * (2.85714298486709594727e-01f + z * 2.22222223877906799316e-01f)));
    hfsq = 0.5f * f * f;                           /* 2s = f - hfsq + s hfsq */
    dk = (float)k;
    return dk * LN2_HI - ((hfsq - (s * (hfsq + R) + dk * LN2_LO)) - f);
}
#endif
