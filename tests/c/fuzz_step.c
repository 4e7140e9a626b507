/*
 * fuzz_step.c -- libFuzzer target for <prefix>_step of a generated observer
 * (tests/test_rel_fuzz.py builds it with clang -fsanitize=fuzzer,address,
 * undefined -fno-sanitize-recover=all and runs it for a bounded time).
 *
 * Input bytes: i32 y0, then records of (u8 mode, i32 u[N_INPUTS], i32 y),
 * little endian; every mode byte 0..255 and every int32 is possible.
 * Checked per step (abort() = a finding):
 *   - an invalid mode (>= N_MODES) returns <PREFIX>_ERR_MODE and leaves every
 *     byte of the state untouched;
 *   - a valid mode returns 0, records the mode, never lowers sat_count;
 *   - the new state, sat_count and the estimate equal an INDEPENDENT oracle
 *     of the arithmetic contract written here with 128-bit integers from the
 *     full [mode][row][operand] tables of design.json (pd_oracle.h, written
 *     by the test), not from the generated tables or pd_fixed.h.
 * Plus whatever ASan/UBSan find. u is copied into a heap block of exactly
 * N_INPUTS values so that a read past it is a heap-buffer-overflow.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include PD_HEADER
#include "pd_oracle.h"

#define PD_CAT_(a, b) a##b
#define PD_CAT(a, b) PD_CAT_(a, b)
#define PFX(name) PD_CAT(PD_PREFIX, name)
#define UPX(name) PD_CAT(PD_UPREFIX, name)

typedef PFX(_state_t) obs_state_t;
__extension__ typedef __int128 i128;

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

static int32_t rd32(const uint8_t *p)
{
    uint32_t w = (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
    return (w <= (uint32_t)INT32_MAX) ? (int32_t)w : (int32_t)(w - 2147483648u) - INT32_MAX - 1;
}

/* ---------------- oracle: the contract, in 128-bit integers ---------------- */
static i128 or_floor_div_pow2(i128 a, int s)
{
    const i128 d = (i128)1 << s;
    i128 q = a / d;              /* truncates toward zero */
    if (a % d != 0 && a < 0) {
        q -= 1;
    }
    return q;
}

static int32_t or_sat(i128 v, int w, uint32_t *count)
{
    const i128 hi = ((i128)1 << (w - 1)) - 1, lo = -((i128)1 << (w - 1));
    if (v > hi || v < lo) {
        if (*count != UINT32_MAX) {
            ++*count;
        }
        return (int32_t)(v > hi ? hi : lo);
    }
    return (int32_t)v;
}

static int32_t or_requantize(int32_t v, int f_from, int f_to, int w, uint32_t *count)
{
    if (f_from > f_to) {
        const int s = f_from - f_to;
        return or_sat(or_floor_div_pow2((i128)v + ((i128)1 << (s - 1)), s), w, count);
    }
    return or_sat((i128)v * ((i128)1 << (f_to - f_from)), w, count);
}

typedef struct {
    int32_t x[OR_N];
    uint32_t sat;
} or_state_t;

static void or_init(or_state_t *o, int32_t y0)
{
    int j;
    o->sat = 0u;
    y0 = or_sat((i128)y0 - OR_YOFF, 32, &o->sat);     /* the sensor offset: sat32(y - offset) */
    for (j = 0; j < OR_N; ++j) {
        o->x[j] = or_requantize(y0, OR_FT, or_fx[j], OR_W, &o->sat);
    }
}

static void or_step(or_state_t *o, int mode, const int32_t *u, int32_t y)
{
    int32_t v[OR_NV], xn[OR_N];
    int i, j;
    for (j = 0; j < OR_N; ++j) {
        v[j] = o->x[j];
    }
    for (j = 0; j < OR_NH; ++j) {
        v[OR_N + j] = u[j];
    }
    v[OR_N + OR_NH] = or_sat((i128)y - OR_YOFF, 32, &o->sat);
    v[OR_N + OR_NH + 1] = OR_AMB_RUNTIME ? u[OR_NH] : OR_AMB_CONST;
    for (i = 0; i < OR_N; ++i) {
        const int s = or_shift[mode][i];
        i128 acc = 0;
        for (j = 0; j < OR_NV; ++j) {
            acc += (i128)or_coef[mode][i][j] * v[j];
        }
        acc = or_floor_div_pow2(acc + ((i128)1 << (s - 1)), s);
        if (OR_DELTA) {
            acc += o->x[i];
        }
        xn[i] = or_sat(acc, OR_W, &o->sat);
    }
    memcpy(o->x, xn, sizeof(xn));
}

static int32_t or_estimate(const or_state_t *o)
{
    uint32_t unused = 0u;
    return or_requantize(o->x[OR_EST], or_fx[OR_EST], OR_FT, 32, &unused);
}

/* ------------------------------------------------------------- the target */
#define REC (1u + 4u * (unsigned)UPX(_N_INPUTS) + 4u)

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    obs_state_t s, before;
    or_state_t o;
    int32_t *u;
    int j;

    if (size < 4u) {
        return 0;
    }
    u = (int32_t *)malloc(sizeof(int32_t) * (UPX(_N_INPUTS) > 0 ? (size_t)UPX(_N_INPUTS) : 1u));
    if (u == NULL) {
        return 0;
    }
    memset(&s, 0xA5, sizeof(s));
    PFX(_init)(&s, rd32(data));
    or_init(&o, rd32(data));
    data += 4;
    size -= 4u;
    for (j = 0; j < OR_N; ++j) {
        if (s.x[j] != o.x[j]) {
            abort();
        }
    }
    if (s.sat_count != o.sat || s.mode != 0u || PFX(_estimate)(&s) != or_estimate(&o)) {
        abort();
    }
    while (size >= REC) {
        const uint8_t mode = data[0];
        int32_t y;
        int rc;
        for (j = 0; j < (int)UPX(_N_INPUTS); ++j) {
            u[j] = rd32(data + 1 + 4 * j);
        }
        y = rd32(data + 1 + 4 * UPX(_N_INPUTS));
        data += REC;
        size -= REC;
        memcpy(&before, &s, sizeof(s));
        rc = PFX(_step)(&s, mode, u, y);
        if ((int)mode >= (int)UPX(_N_MODES)) {
            if (rc != UPX(_ERR_MODE) || memcmp(&before, &s, sizeof(s)) != 0) {
                abort();      /* invalid mode must be refused with the state untouched */
            }
            continue;
        }
        if (rc != 0 || s.mode != mode || s.sat_count < before.sat_count) {
            abort();
        }
        or_step(&o, mode, u, y);
        for (j = 0; j < OR_N; ++j) {
            if (s.x[j] != o.x[j]) {
                abort();      /* generated step != contract */
            }
        }
        if (s.sat_count != o.sat || PFX(_estimate)(&s) != or_estimate(&o)) {
            abort();
        }
    }
    free(u);
    return 0;
}
