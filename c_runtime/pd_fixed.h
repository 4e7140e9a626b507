/*
 * pd_fixed.h -- the pydesign fixed-point arithmetic contract (C side).
 *
 * This header and pydesign/fixedpoint.py state the same contract; each
 * points to the other. Change one, change both (tests/test_fixedpoint.py
 * checks them against each other and against apytypes).
 *
 * Contract
 * --------
 * Values are two's-complement integers with an implied binary point:
 * an integer q in format Q(f) stands for q * 2^-f.
 *
 *  product      pd_mul(c, x)           = (int64_t)c * (int64_t)x, exact.
 *               c: coefficient, |c| < 2^31; x: int32_t. |product| < 2^62.
 *  accumulate   acc += pd_mul(c, x)    in int64_t. The generator proves, per
 *               row, sum |c_j| * max|x_j| + 2^(s-1) <= INT64_MAX, so the
 *               accumulation and the rounding bias never overflow
 *               (no signed overflow, ever).
 *  rounding     pd_round_shift(acc, s) = floor((acc + 2^(s-1)) / 2^s),
 *               1 <= s <= 62: round to nearest, ties toward +infinity
 *               ("round half up"; apytypes QuantizationMode.RND).
 *               Implemented without right-shifting a negative number
 *               (implementation-defined in C99): for a < 0, floor(a / 2^s)
 *               = ~((~a) >> s), and ~a >= 0.
 *  saturation   pd_sat(v, w, &count) clamps v to [-2^(w-1), 2^(w-1)-1],
 *               2 <= w <= 32, and adds 1 to *count (saturating at
 *               UINT32_MAX) whenever it clamps. Every narrowing saturates.
 *  left shift   pd_shl(v, s) = v * 2^s computed as a multiplication of
 *               int64_t (never a left shift of a negative number); the
 *               caller guarantees |v| * 2^s < 2^63 (|v| < 2^31, s <= 31).
 *
 * Innovation form ([fixed_point] scaling = "split"; quantize.py,
 * fixedpoint.py "innovation form" and reference.run_fixed state the same)
 * ------------------------------------------------------------------------
 *  innovation   pd_innov(y, xs, d, &count) = sat32(y - xs * 2^d), exact in
 *               int64 (|xs| 2^d < 2^62 for d <= 31), clamped and counted as
 *               pd_sat: the operand after the heaters, in Q(f_T) (xs: the
 *               state the sensor reads, d = f_T - f_x[s]).
 *  exponent     a coefficient is a mantissa c (the table's word length) times
 *               2^t, 0 <= t <= 32 - 16 for 16-bit tables: the product is
 *               pd_mul(c * 2^t, x), with c * 2^t an exact int32 (|c| <= 2^15);
 *               pd_mac_exp adds it mod 2^64 as pd_mac does (on ARMv6-M as
 *               pd_mul16(c, x) * 2^t in uint64, the same value mod 2^64).
 *               The accumulator bound above holds for c * 2^t.
 *
 * Fast row form (used by the generated step; SAME VALUES as above)
 * -----------------------------------------------------------------
 * The generated step evaluates a row  x_i <- sat_w(x_i + round_shift(acc, s))
 * (delta form; without "x_i +" in the shift form) in an equivalent,
 * branch-light form. pydesign/fixedpoint.py (row_init_a, row_sat_a,
 * row_init_b, row_finish_b, hi16, lo16, mul16) mirrors it bit for bit and
 * tests/test_target.py checks it against the contract:
 *
 *  accumulator  uint64_t, wrapping (well defined); form A starts at
 *               T0 = 2^(w-1+s) + 2^(s-1)  (offset + rounding bias);
 *               pd_mac adds pd_mul(c, x) mod 2^64, pd_mac_shl adds x * 2^s
 *               mod 2^64 (the delta term: x + floor(a / 2^s) =
 *               floor((a + x 2^s) / 2^s) exactly).
 *  finish (A)   pd_row_sat(acc, s, w): with the true sum T (an integer)
 *               0 <= T < 2^(w+s)  <=>  the result fits w bits, and then it
 *               is (T >> s) - 2^(w-1); otherwise it clamps (counted) to the
 *               low end if T < 0 (bit 63 of the wrapped sum), else the high.
 *               Valid when w + s <= 62 and |T - T0| + T0 < 2^63; the
 *               generator proves that per row (emit.py, step_plan).
 *  finish (B)   pd_row_finish(acc, s, w, x), any 1 <= s <= 62, no extra
 *               proof: the accumulator starts at 2^63 + 2^(s-1), so the
 *               true sum is in (0, 2^64) by the contract's bound and
 *               (acc >> s) - 2^(63-s) = round_shift(sum, s) exactly; then
 *               x + that + 2^(w-1) is tested against [0, 2^w) in uint64.
 *               Used when w + s > 62 (e.g. shifts >= 31 with 32-bit states).
 *  Rows whose shift differs between modes use pd_round_shift / pd_sat.
 *
 * Split multiplies for ARMv6-M (Cortex-M0/M0+: no 32x32->64 multiply;
 * (int64_t)c * x would call libgcc's __aeabi_lmul). PD_SPLIT_MUL (default 1
 * on ARMv6-M / ARMv8-M baseline, 0 elsewhere; may be set by the user) picks
 * exact 16-bit-half forms built on the 32x32->32 MULS. The PRODUCT STAYS
 * EXACT, so the contract (and the Python model) is unchanged:
 *
 *  pd_hi16(v)   floor(v / 2^16) in [-2^15, 2^15), without shifting a
 *               negative value;  pd_lo16(v) = v - 2^16 pd_hi16(v) in
 *               [0, 2^16).
 *  pd_mul16     c x = 2^16 (c hi16(x)) + c lo16(x) for |c| <= 2^15: two
 *               32-bit products, each exact (|c hi16| <= 2^30, |c lo16| < 2^31).
 *               (A per-product four-multiply split of 32-bit coefficients
 *               is no faster than __aeabi_lmul; the row-level one below is.)
 *  rows         for coefficients of <= 16 bits the generated step sums
 *               H = sum c_j hi16(v_j) (int32) and L = sum c_j lo16(v_j)
 *               (uint32, wrapping, offset by a per-row W) and forms
 *               acc = 2^16 H + L - W. The generator proves per row that
 *               H cannot overflow (sum |c_j| <= 65535 in every mode) and that
 *               L + W stays in [0, 2^32) (W = 65535 * max sum of |negative
 *               c_j|, (max neg + max pos sums) <= 65536). Other fast rows sum
 *               H and L in uint64, wrapping, and form acc = T0 + 2^16 H + L
 *               (mod 2^64; no proof needed: |c hi16| <= 2^30, |c lo16| <
 *               2^31 are exact int32 products); per-mode-shift rows use
 *               pd_mul16.
 *  rows, 32-bit coefficients (-2^31 <= c < 2^31, every fast row): the generator
 *               stores each coefficient also as c = 2^16 ch + cl, ch =
 *               floor(c / 2^16) in [-2^15, 2^15) (int16_t table) and cl in
 *               [0, 2^16) (uint16_t table); with h = hi16(v), l = lo16(v)
 *               computed once per operand and step,
 *                 c v = 2^32 ch h + 2^16 (ch l + cl h) + cl l,
 *               four 32-bit products, each exact: |ch h| <= 2^30,
 *               ch l and cl h in [-65535 * 2^15, 65535 * (2^15 - 1)]
 *               (|.| < 2^31, int32), cl l <= 65535^2 < 2^32 (uint32). Per
 *               row: HH = sum ch h in uint32, wrapping -- 2^32 HH is only
 *               needed mod 2^64, so HH mod 2^32 suffices (no proof);
 *               XB = sum cl h and LL = sum cl l in uint64, wrapping (no
 *               proof: only their values mod 2^64 enter acc, which is the
 *               true sum mod 2^64, as in pd_mac's wrapping sum);
 *               XA = W + sum ch l in uint32, where the generator proves per
 *               row that (max over modes of the sum of |negative ch_j|) neg
 *               and (positive) pos satisfy neg + pos <= 65536 and sets
 *               W = 65535 neg, so W + XA is in [0, 65535 (neg + pos)] within
 *               [0, 2^32) (rows failing it add ch l to XB instead). Then
 *               acc = (T0 - 2^16 W) + 2^32 HH + 2^16 (W + XA + XB) + LL
 *               (mod 2^64), the same value as the pd_mac sum, finished by
 *               pd_row_sat / pd_row_finish. On Cortex-M0+ (fuser example,
 *               -O2) this takes 955 instructions per step against 1446..1462
 *               with __aeabi_lmul per product, but the unrolled code is
 *               larger (2852 B against 1788 B linked); -DPD_SPLIT_MUL=0
 *               selects the smaller __aeabi_lmul form. Per-mode-shift rows
 *               keep pd_mul.
 *
 * The header is freestanding C99: <stdint.h> only, no floating point.
 */
#ifndef PD_FIXED_H
#define PD_FIXED_H

#include <stdint.h>

/* Exact-width types are two's complement without padding (C99 7.18.1.1);
 * this guard documents and checks the 64-bit accumulator we rely on. */
typedef char pd_assert_int64_is_8_bytes[(sizeof(int64_t) == 8) ? 1 : -1];

/* Branch hint for the in-range path of a row (no effect on values). */
#if defined(__GNUC__)
#define PD_LIKELY(x) __builtin_expect(!!(x), 1)
#else
#define PD_LIKELY(x) (x)
#endif

/* Keep a helper out of line (the generated ARMv6-M row loop: one copy of
 * its code for every row; no effect on values). */
#if defined(__GNUC__)
#define PD_NOINLINE __attribute__((noinline))
#else
#define PD_NOINLINE
#endif

#ifndef PD_SPLIT_MUL
#if defined(__ARM_ARCH_6M__) || defined(__ARM_ARCH_8M_BASE__)
#define PD_SPLIT_MUL 1
#else
#define PD_SPLIT_MUL 0
#endif
#endif

/* floor(v / 2^16) in [-2^15, 2^15): the top half as an offset-binary
 * value (0..65535, converts exactly) minus the offset. */
static inline int32_t pd_hi16(int32_t v)
{
    return (int32_t)((((uint32_t)v >> 16) ^ 0x8000u)) - 0x8000;
}

/* v - 2^16 floor(v / 2^16), in [0, 2^16). */
static inline int32_t pd_lo16(int32_t v)
{
    return (int32_t)((uint32_t)v & 0xFFFFu);
}

static inline int64_t pd_mul(int32_t c, int32_t x)
{
    return (int64_t)c * (int64_t)x;
}

/* pd_mul for a coefficient |c| <= 2^15 (coefficients of <= 16 bits): on
 * ARMv6-M the exact split c x = 2^16 (c hi16(x)) + c lo16(x), two 32-bit
 * products (|c hi16(x)| <= 2^30, |c lo16(x)| < 2^31) instead of a call of
 * __aeabi_lmul. Same value as pd_mul. */
static inline int64_t pd_mul16(int32_t c, int32_t x)
{
#if PD_SPLIT_MUL
    return (int64_t)(c * pd_hi16(x)) * ((int64_t)1 << 16) + (int64_t)(c * pd_lo16(x));
#else
    return (int64_t)c * (int64_t)x;
#endif
}

/* floor(a / 2^s) without shifting a negative value. */
static inline int64_t pd_floor_shift(int64_t a, unsigned s)
{
    return (a >= 0) ? (a >> s) : ~((~a) >> s);
}

static inline int64_t pd_round_shift(int64_t acc, unsigned s)
{
    return pd_floor_shift(acc + ((int64_t)1 << (s - 1u)), s);
}

static inline int64_t pd_shl(int64_t v, unsigned s)
{
    return v * ((int64_t)1 << s);
}

static inline int32_t pd_sat(int64_t v, unsigned w, uint32_t *count)
{
    const int64_t hi = ((int64_t)1 << (w - 1u)) - 1;
    const int64_t lo = -hi - 1;
    if (v > hi) {
        if (*count != UINT32_MAX) { ++*count; }
        return (int32_t)hi;
    }
    if (v < lo) {
        if (*count != UINT32_MAX) { ++*count; }
        return (int32_t)lo;
    }
    return (int32_t)v;
}

/* Change of binary point from Q(f_from) to Q(f_to), rounded and saturated
 * to w bits: the rule used for init() and estimate(), for
 * |f_from - f_to| <= 31. Its value is
 *   f_from > f_to:  pd_sat(pd_round_shift((int64_t)v, f_from - f_to), w)
 *   otherwise:      pd_sat(pd_shl((int64_t)v, f_to - f_from), w)
 * computed in int32 (ARMv6-M has no 64-bit compare): a rounded right shift
 * is floor(v / 2^d) plus bit d-1 of v (|.| <= 2^30 + 1, no overflow); a left
 * shift is range-checked against the w-bit limits divided by 2^d before it
 * is done (v 2^d >= -2^(w-1) <=> v >= -(floor((2^(w-1) - 1) / 2^d) + 1) for
 * d < w, v >= 0 for d >= w). */
static inline int32_t pd_requantize(int32_t v, int f_from, int f_to,
                                    unsigned w, uint32_t *count)
{
    const int32_t hi = (int32_t)(((uint32_t)1 << (w - 1u)) - 1u);
    int32_t r;
    if (f_from > f_to) {
        const unsigned d = (unsigned)(f_from - f_to);
        r = ((v >= 0) ? (v >> d) : ~((~v) >> d)) + (int32_t)(((uint32_t)v >> (d - 1u)) & 1u);
        if (r <= hi && r >= -hi - 1) {
            return r;
        }
        r = (r > hi) ? hi : -hi - 1;
    } else {
        const unsigned d = (unsigned)(f_to - f_from);
        const int32_t vhi = hi >> d;
        const int32_t vlo = (d < w) ? -vhi - 1 : 0;
        if (v <= vhi && v >= vlo) {
            return (int32_t)pd_shl(v, d);
        }
        r = (v > vhi) ? hi : -hi - 1;
    }
    if (*count != UINT32_MAX) { ++*count; }
    return r;
}

/* sat32(y - off) (= pd_sat((int64_t)y - off, 32u, count)) in int32: y is
 * clamped to the range where y - off fits before the subtraction. The empty
 * asm (GCC, clang; no instruction) keeps the result an opaque int32: without
 * it GCC rewrites every later (int64_t)c * result as c * ((int64_t)y - off),
 * a 64 x 64-bit multiply (6 instructions instead of one SMLAL on ARMv7-M). */
static inline int32_t pd_sub_sat32(int32_t y, int32_t off, uint32_t *count)
{
    const int32_t lo = (off > 0) ? INT32_MIN + off : INT32_MIN;
    const int32_t hi = (off < 0) ? INT32_MAX + off : INT32_MAX;
    const int32_t yy = (y < lo) ? lo : (y > hi) ? hi : y;
    int32_t r;
    if (yy != y && *count != UINT32_MAX) { ++*count; }
    r = yy - off;
#if defined(__GNUC__)
    __asm__("" : "+r"(r));
#endif
    return r;
}

/* *count + k, saturating at UINT32_MAX: the same count as k saturating
 * increments (a step counts its clamps in a local and adds them once). */
static inline void pd_count_add(uint32_t *count, uint32_t k)
{
    if (k != 0u) {
        const uint32_t t = *count + k;
        *count = (t < k) ? UINT32_MAX : t;
    }
}

/* ---- fast row form (see "Fast row form" above; same values) ---- */

/* acc + c x (mod 2^64). */
static inline uint64_t pd_mac(uint64_t acc, int32_t c, int32_t x)
{
    return acc + (uint64_t)pd_mul(c, x);
}

/* acc + c x (mod 2^64) for |c| <= 2^15 (pd_mul16). */
static inline uint64_t pd_mac16(uint64_t acc, int32_t c, int32_t x)
{
    return acc + (uint64_t)pd_mul16(c, x);
}

/* acc + (c 2^t) x (mod 2^64), |c| <= 2^15, 0 <= t <= 16: a coefficient with
 * an exponent (innovation form). c 2^t is an exact int32; on ARMv6-M the
 * exact pd_mul16 product times 2^t, in uint64 (wrapping, the same value). */
static inline uint64_t pd_mac_exp(uint64_t acc, int32_t c, unsigned t, int32_t x)
{
#if PD_SPLIT_MUL
    return acc + ((uint64_t)pd_mul16(c, x) << t);
#else
    return acc + (uint64_t)pd_mul(c * ((int32_t)1 << t), x);
#endif
}

/* sat32(y - xs 2^d), counted (innovation form), 0 <= d <= 31. The empty asm
 * keeps the result an opaque int32, as in pd_sub_sat32 (else GCC multiplies
 * the int64 difference: a 64 x 64-bit product per use instead of SMLAL). */
static inline int32_t pd_innov(int32_t y, int32_t xs, unsigned d, uint32_t *count)
{
    int32_t r = pd_sat((int64_t)y - pd_shl(xs, d), 32u, count);
#if defined(__GNUC__)
    __asm__("" : "+r"(r));
#endif
    return r;
}

/* acc + x 2^s (mod 2^64), 0 <= s <= 62: the delta term. */
static inline uint64_t pd_mac_shl(uint64_t acc, int32_t x, unsigned s)
{
#if PD_SPLIT_MUL
    return acc + ((uint64_t)(int64_t)x << s);
#else
    if (s <= 30u) {     /* one multiply-accumulate (SMLAL) on ARMv7-M */
        return pd_mac(acc, x, (int32_t)1 << s);
    }
    return acc + ((uint64_t)(int64_t)x << s);
#endif
}

/* Finish a row started at 2^(w-1+s) + 2^(s-1): the w-bit result, clamped
 * and counted when it does not fit (valid under the generator's proof). */
static inline int32_t pd_row_sat(uint64_t acc, unsigned s, unsigned w, uint32_t *count)
{
    if (PD_LIKELY(acc < ((uint64_t)1 << (w + s)))) {
        return (int32_t)((int64_t)(acc >> s) - ((int64_t)1 << (w - 1u)));
    }
    *count += (*count != UINT32_MAX) ? 1u : 0u;
    /* the high end 2^(w-1) - 1, or, for a negative sum (bit 63), its
     * complement -2^(w-1), without a branch (int32_t is two's complement) */
    return (int32_t)(((int64_t)1 << (w - 1u)) - 1) ^ -(int32_t)(acc >> 63);
}

/* Finish (B) of a row started at 2^63 + 2^(s-1): sat_w(x + round_shift),
 * x = 0 in the shift form. Valid for every 1 <= s <= 62. */
static inline int32_t pd_row_finish(uint64_t acc, unsigned s, unsigned w, int32_t x, uint32_t *count)
{
    const uint64_t v = (acc >> s) + (uint64_t)(int64_t)x
                       + (((uint64_t)1 << (w - 1u)) - ((uint64_t)1 << (63u - s)));
    if (PD_LIKELY(v < ((uint64_t)1 << w))) {
        return (int32_t)((int64_t)v - ((int64_t)1 << (w - 1u)));
    }
    *count += (*count != UINT32_MAX) ? 1u : 0u;
    return (int32_t)(((int64_t)1 << (w - 1u)) - 1) ^ -(int32_t)(v >> 63);   /* as pd_row_sat */
}

#endif /* PD_FIXED_H */
