/* One follower's controller as firmware: reads framed records from UART0 or the LAN9118
 * Ethernet controller, runs the C core of controller/core/ on them, writes framed records
 * back on the link each came in on (firmware.h, docs/firmware.md).
 *
 * One step is what a controller process computes in one period (smdob/follower.py): the
 * row's brackets of eqs. (7)/(29), (9)/(31) and the Cao-Ren estimator's, the estimator,
 * the known drift of eq. (38) and the protocol's step, in that order, one element at a
 * time.  A bad frame is counted and answered with an error frame; nothing is allocated. */
#include <stdint.h>
#include <string.h>

#include "firmware.h"
#include "smdob.h"

/* ---- the board: CMSDK APB UART0 and the SysTick timer of the Cortex-M4 ---------------- */
#define UART0_DATA (*(volatile uint32_t *)0x40004000u)
#define UART0_STATE (*(volatile uint32_t *)0x40004004u)
#define UART0_CTRL (*(volatile uint32_t *)0x40004008u)
#define UART0_INTCLEAR (*(volatile uint32_t *)0x4000400Cu)
#define UART0_BAUDDIV (*(volatile uint32_t *)0x40004010u)
#define UART_RX_INTERRUPT 8u
#define UART0_RX_IRQ 1u /* IRQ 0 in the NVIC */
#define NVIC_ISER0 (*(volatile uint32_t *)0xE000E100u)
#define NVIC_ICPR0 (*(volatile uint32_t *)0xE000E280u)
#define UART_TX_FULL 1u
#define UART_RX_FULL 2u
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SYST_MASK 0x00FFFFFFu

/* The board's LAN9118 Ethernet controller: one frame a packet, each way (a link for a run
 * that needs more than the UART's bytes a second, docs/firmware.md). */
#define ETH(offset) (*(volatile uint32_t *)(0x40200000u + (offset)))
#define ETH_RX_DATA ETH(0x00)
#define ETH_TX_DATA ETH(0x20)
#define ETH_RX_STATUS ETH(0x40)
#define ETH_IRQ_CFG ETH(0x54)
#define ETH_INT_STS ETH(0x58)
#define ETH_INT_EN ETH(0x5C)
#define ETH_TX_CFG ETH(0x70)
#define ETH_RX_FIFO_INF ETH(0x7C)
#define ETH_MAC_CSR_CMD ETH(0xA4)
#define ETH_MAC_CSR_DATA ETH(0xA8)
#define ETH_RX_STATUS_LEVEL 0x8u /* an RX status is waiting */
#define ETH_IRQ (1u << 13)       /* IRQ 13 in the NVIC */
#define ETHERTYPE 0x88B5u        /* IEEE 802 local experimental */
#define ETH_HEADER 14
#define ETH_MIN 60

enum { LINK_UART, LINK_ETHERNET };
static int link;                                  /* where the frame being read came from */
static uint8_t eth_rx[ETH_HEADER + 8 + MAX_PAYLOAD + 8], eth_tx[ETH_HEADER + 8 + MAX_PAYLOAD + 8];
static uint32_t eth_rx_at, eth_rx_end, eth_tx_len;

static void eth_start(void)
{
    ETH_MAC_CSR_DATA = (1u << 18) | (1u << 3) | (1u << 2); /* MAC_CR: promiscuous, TX and RX on */
    ETH_MAC_CSR_CMD = 0x80000000u | 1u;
    ETH_TX_CFG = 2u;                             /* TX on */
    ETH_IRQ_CFG = 0x111u;                        /* the line on, active high, push-pull */
    ETH_INT_EN = ETH_RX_STATUS_LEVEL;
    NVIC_ISER0 = ETH_IRQ;
}

/* One received packet's bytes into eth_rx (its payload from ETH_HEADER); false when none. */
static int eth_receive(void)
{
    uint32_t status, n, words, i, w;
    if (((ETH_RX_FIFO_INF >> 16) & 0xFFu) == 0) return 0;
    status = ETH_RX_STATUS;
    n = (status >> 16) & 0x3FFFu;                /* with its 4-byte CRC */
    words = (n + 3) / 4;
    for (i = 0; i < words; i++) {
        w = ETH_RX_DATA;
        if (4 * i + 3 < sizeof eth_rx) memcpy(eth_rx + 4 * i, &w, 4);
    }
    ETH_INT_STS = ETH_RX_STATUS_LEVEL;
    NVIC_ICPR0 = ETH_IRQ;
    if (n < ETH_HEADER + 4 || n > sizeof eth_rx || eth_rx[12] != (ETHERTYPE >> 8) || eth_rx[13] != (ETHERTYPE & 0xFFu))
        return 0;                                /* not ours: dropped */
    memcpy(eth_tx, eth_rx + 6, 6);               /* the reply goes to the sender */
    eth_rx_at = ETH_HEADER;
    eth_rx_end = n - 4;
    return 1;
}

static void eth_transmit(void)
{
    uint32_t n = eth_tx_len < ETH_MIN ? ETH_MIN : eth_tx_len, i, w;
    for (i = eth_tx_len; i < n; i++) eth_tx[i] = 0;
    ETH_TX_DATA = 0x3000u | n;                   /* command A: first and last segment, n bytes */
    ETH_TX_DATA = n;                             /* command B: the packet's length */
    for (i = 0; i < n; i += 4) {
        memcpy(&w, eth_tx + i, 4);
        ETH_TX_DATA = w;
    }
}

/* The next byte of the host's frames: the rest of an Ethernet packet, else whichever link
 * has one, waiting asleep (WFI, the receive interrupts pending but masked): a processor
 * spinning on a status register would keep the emulator from feeding it. */
static uint8_t get_byte(void)
{
    uint8_t b;
    for (;;) {
        if (eth_rx_at < eth_rx_end) {
            link = LINK_ETHERNET;
            return eth_rx[eth_rx_at++];
        }
        if (UART0_STATE & UART_RX_FULL) break;
        if (eth_receive()) continue;
        __asm volatile("wfi");
    }
    b = (uint8_t)UART0_DATA;
    UART0_INTCLEAR = UART_RX_FULL;
    NVIC_ICPR0 = UART0_RX_IRQ;
    link = LINK_UART;
    return b;
}

static void put_byte(uint8_t b)
{
    if (link == LINK_ETHERNET) {
        if (eth_tx_len < sizeof eth_tx) eth_tx[eth_tx_len++] = b;
        return;
    }
    while (UART0_STATE & UART_TX_FULL) {
    }
    UART0_DATA = b;
}

static uint16_t crc16(uint16_t crc, const uint8_t *p, uint32_t n)
{
    uint32_t i;
    int b;
    for (i = 0; i < n; i++) {
        crc ^= (uint16_t)(p[i] << 8);
        for (b = 0; b < 8; b++) crc = (uint16_t)((crc & 0x8000u) ? ((unsigned)crc << 1) ^ 0x1021u : (unsigned)crc << 1);
    }
    return crc;
}

static void send(uint8_t type, const uint8_t *payload, uint16_t n)
{
    uint8_t head[3] = {type, (uint8_t)(n & 0xFFu), (uint8_t)(n >> 8)};
    uint16_t crc = crc16(crc16(0xFFFFu, head, 3), payload, n);
    uint32_t i;
    if (link == LINK_ETHERNET) { /* a packet: addresses (the destination set on receipt), type, frame */
        memcpy(eth_tx + 6, "\x02\x00\x00\x5a\x4d\x01", 6);
        eth_tx[12] = (uint8_t)(ETHERTYPE >> 8);
        eth_tx[13] = (uint8_t)(ETHERTYPE & 0xFFu);
        eth_tx_len = ETH_HEADER;
    }
    put_byte(SYNC0);
    put_byte(SYNC1);
    for (i = 0; i < 3; i++) put_byte(head[i]);
    for (i = 0; i < n; i++) put_byte(payload[i]);
    put_byte((uint8_t)(crc & 0xFFu));
    put_byte((uint8_t)(crc >> 8));
    if (link == LINK_ETHERNET) eth_transmit();
}

/* ---- the follower's law ---------------------------------------------------------------- */
enum { CFG_PINNED = 1, CFG_ESTIMATED = 2, CFG_CAO_REN_IMPLICIT = 4, CFG_ZERO_DRIFT = 8 };
enum { STEP_START = 1, STEP_SET_ESTIMATE = 2 };

static struct {
    int configured, kind, m, d, flags;
    smdob_real cr_step, cr_degree;               /* the estimator's beta h and degree */
    smdob_real a[MAX_M], b[MAX_M], bc[MAX_M];     /* the drift of eq. (38) */
    smdob_protocol_params params;
    smdob_real state[MAX_M][sizeof(smdob_theorem11_state) / sizeof(smdob_real)];
    smdob_real w[MAX_M];                          /* the own leader-velocity estimate */
} law;

static struct {
    uint32_t frames, bad, steps, last_ticks;
} counts;

/* the frames' payloads, aligned for smdob_real: a step's inputs are read where they landed */
static union {
    uint8_t bytes[MAX_PAYLOAD];
    smdob_real reals[MAX_PAYLOAD / sizeof(smdob_real)];
} rx_, tx_;
#define rx rx_.bytes
#define tx tx_.bytes

static void error(uint8_t code, uint8_t type)
{
    uint8_t p[6] = {code, type, 0, 0, 0, 0};
    counts.bad++;
    memcpy(p + 2, &counts.bad, 4);
    send(FRAME_ERROR, p, 6);
}

static uint32_t token; /* the last FRAME_HELLO's: a host matches its reply by it */

/* FRAME_INFO: sizeof(smdob_real), sizeof(smdob_protocol_params), the counts, the stack used
 * so far, the SysTick count of a FRAME_CALIBRATE loop (0 otherwise) and the token. */
static void info(uint32_t calibration)
{
    uint32_t v[8] = {(uint32_t)sizeof(smdob_real), (uint32_t)sizeof(smdob_protocol_params), counts.frames,
                     counts.bad, counts.steps, firmware_stack_used(), calibration, token};
    memcpy(tx, v, sizeof v);
    send(FRAME_INFO, tx, sizeof v);
}

/* FRAME_CONFIG: kind, m, d, flags (u8 each, padded to the size of smdob_real), then
 * cr_step, cr_degree, a[m], b[m], bc[m] as smdob_real, then the protocol's smdob_protocol_params as the core lays it out. */
static void configure(const uint8_t *p, uint16_t n)
{
    int m = p[1], d = p[2];
    uint32_t want = (uint32_t)(3 + 3 * m) * sizeof(smdob_real) + sizeof(smdob_protocol_params);
    int kinds = 0;
    while (smdob_protocols[kinds].name) kinds++;
    if (n < sizeof(smdob_real)) {
        error(ERR_LENGTH, FRAME_CONFIG);
        return;
    }
    if (p[0] >= kinds || m < 1 || m > MAX_M || d > MAX_D) {
        error(ERR_CONFIG, FRAME_CONFIG);
        return;
    }
    if (n != want) {
        error(ERR_LENGTH, FRAME_CONFIG);
        return;
    }
    memset(&law, 0, sizeof law);
    law.kind = p[0];
    law.m = m;
    law.d = d;
    law.flags = p[3];
    p += sizeof(smdob_real);
    memcpy(&law.cr_step, p, sizeof(smdob_real));
    memcpy(&law.cr_degree, p + sizeof(smdob_real), sizeof(smdob_real));
    p += 2 * sizeof(smdob_real);
    memcpy(law.a, p, (size_t)m * sizeof(smdob_real));
    memcpy(law.b, p + m * sizeof(smdob_real), (size_t)m * sizeof(smdob_real));
    memcpy(law.bc, p + 2 * m * sizeof(smdob_real), (size_t)m * sizeof(smdob_real));
    p += 3 * m * sizeof(smdob_real);
    memcpy(&law.params, p, sizeof law.params);
    law.configured = 1;
    info(0);
}

static uint32_t step_length(int flags)
{
    int m = law.m, d = law.d, est = (law.flags & CFG_ESTIMATED) != 0;
    uint32_t reals = (uint32_t)(4 * m + 2 + 2 * d + 2 * d * m + (est ? d * m : 0) + ((flags & STEP_SET_ESTIMATE) ? m : 0));
    return (1 + reals) * sizeof(smdob_real);
}

/* One period on a step's inputs: flags, then as smdob_real x, v, x0, v0 (m each), pin (b_i
 * for the states and for the estimate), wx, ww (d), nx, nv (d x m), nw (d x m, estimated
 * only), w (m, STEP_SET_ESTIMATE only).  Writes command, sliding, dh_hat, w (m each) to out;
 * returns the SysTick count the step took. */
static uint32_t law_step(int flags, const smdob_real *x, smdob_real *out_)
{
    smdob_real ex[MAX_M], evc[MAX_M], ew[MAX_M], v_ff[MAX_M];
    const smdob_real *v, *x0, *v0, *pin, *wx, *ww, *nx, *nv, *nw;
    smdob_inputs in;
    smdob_outputs out;
    uint32_t t0, t1;
    int m = law.m, d = law.d, j, est = (law.flags & CFG_ESTIMATED) != 0;
    v = x + m;
    x0 = v + m;
    v0 = x0 + m;
    pin = v0 + m;
    wx = pin + 2;
    ww = wx + d;
    nx = ww + d;
    nv = nx + d * m;
    nw = nv + d * m;
    t0 = SYST_CVR;
    if (flags & STEP_SET_ESTIMATE) memcpy(law.w, nw + (est ? d * m : 0), (size_t)m * sizeof(smdob_real));
    if (est) {
        memcpy(v_ff, law.w, (size_t)m * sizeof(smdob_real)); /* the estimate before this step feeds (7)/(29) */
        smdob_row_brackets(x, v, law.w, nx, nv, nw, d, m, x0, v0, wx, ww, pin, law.flags & CFG_PINNED, 1, ex, evc,
                           ew);                               /* (7)/(29), (9)/(31), Cao-Ren's */
        for (j = 0; j < m; j++)
            law.w[j] = smdob_cao_ren_step(law.w[j], ew[j], law.cr_step, law.cr_degree,
                                          (law.flags & CFG_CAO_REN_IMPLICIT) != 0); /* Cao-Ren */
    } else {
        smdob_row_brackets(x, v, law.w, nx, nv, nw, d, m, x0, v0, wx, ww, pin, law.flags & CFG_PINNED, 0, ex, evc,
                           ew);                               /* (7)/(29), (9)/(31) */
        memcpy(v_ff, v0, (size_t)m * sizeof(smdob_real));     /* v0 broadcast */
    }
    for (j = 0; j < m; j++) {
        in.x = x[j];
        in.v = v[j];
        in.ex = ex[j];
        in.evc = evc[j];
        in.v_ff = v_ff[j];
        in.fx = (law.flags & CFG_ZERO_DRIFT) ? (smdob_real)0
                                              : smdob_van_der_pol(x[j], v[j], law.a[j], law.b[j], law.bc[j]); /* (38) */
        smdob_protocols[law.kind].step(&law.params, law.state[j], &in, flags & STEP_START, &out);
        out_[j] = out.command;
        out_[m + j] = out.sliding;
        out_[2 * m + j] = out.dh_hat;
        out_[3 * m + j] = law.w[j];
    }
    t1 = SYST_CVR;
    counts.steps++;
    return (t0 - t1) & SYST_MASK;
}

/* FRAME_STEP: flags (u8), a pad byte, the host's sequence number (u16), padded to the size
 * of smdob_real, then law_step's inputs.  Replies FRAME_OUTPUT: the step's SysTick count (u32)
 * and the sequence number (u16, padded to 8 bytes: whole reals in float and in double), then
 * law_step's outputs.  The number lets the host drop an answer that came after it gave up
 * waiting for it. */
#define OUTPUT_HEAD (8 / sizeof(smdob_real))
static void step(const uint8_t *p, uint16_t n)
{
    uint32_t ticks;
    if (!law.configured) {
        error(ERR_NOT_CONFIGURED, FRAME_STEP);
        return;
    }
    if (n < 1 || n != step_length(p[0])) {
        error(ERR_LENGTH, FRAME_STEP);
        return;
    }
    ticks = law_step(p[0], rx_.reals + 1, tx_.reals + OUTPUT_HEAD);
    memcpy(tx, &ticks, 4);
    memcpy(tx + 4, p + 2, 2);
    memset(tx + 6, 0, 2);
    send(FRAME_OUTPUT, tx, (uint16_t)((OUTPUT_HEAD + 4 * law.m) * sizeof(smdob_real)));
}

/* FNV-1a over bytes */
static uint32_t fnv1a(uint32_t h, const uint8_t *p, uint32_t n)
{
    uint32_t i;
    for (i = 0; i < n; i++) h = (h ^ p[i]) * 16777619u;
    return h;
}

/* FRAME_REPLAY: u32 address, count, stride, block.  Steps the count records of stride
 * bytes at address (each a FRAME_STEP payload; the emulator's loader puts them in memory)
 * and replies FRAME_REPLAYED: u32 count, ticks min, ticks max, ticks total (u64), then an
 * FNV-1a hash of the outputs of each block of steps. */
static void replay(const uint8_t *p, uint16_t n)
{
    uint32_t a[4], r, ticks, lo = 0xFFFFFFFFu, hi = 0, hash = 2166136261u, *out = (uint32_t *)tx_.reals;
    uint64_t total = 0;
    smdob_real o[4 * MAX_M];
    uint32_t blocks;
    if (!law.configured) {
        error(ERR_NOT_CONFIGURED, FRAME_REPLAY);
        return;
    }
    if (n != sizeof a) {
        error(ERR_LENGTH, FRAME_REPLAY);
        return;
    }
    memcpy(a, p, sizeof a);
    blocks = a[3] ? (a[1] + a[3] - 1) / a[3] : 0;
    if (a[3] == 0 || 5 + blocks > MAX_PAYLOAD / 4 || a[2] % sizeof(smdob_real)) {
        error(ERR_CONFIG, FRAME_REPLAY);
        return;
    }
    for (r = 0; r < a[1]; r++) {
        const uint8_t *rec = (const uint8_t *)(uintptr_t)(a[0] + r * a[2]);
        if (step_length(rec[0]) > a[2]) {
            error(ERR_LENGTH, FRAME_REPLAY);
            return;
        }
        ticks = law_step(rec[0], (const smdob_real *)(const void *)(rec + sizeof(smdob_real)), o);
        lo = ticks < lo ? ticks : lo;
        hi = ticks > hi ? ticks : hi;
        total += ticks;
        hash = fnv1a(hash, (const uint8_t *)o, (uint32_t)(4 * law.m * sizeof(smdob_real)));
        if ((r + 1) % a[3] == 0 || r + 1 == a[1]) {
            out[5 + r / a[3]] = hash;
            hash = 2166136261u;
        }
    }
    out[0] = a[1];
    out[1] = lo;
    out[2] = hi;
    out[3] = (uint32_t)total;
    out[4] = (uint32_t)(total >> 32);
    send(FRAME_REPLAYED, tx, (uint16_t)(4 * (5 + blocks)));
}

/* FRAME_CALIBRATE: a loop of 2 n + 2 instructions, n (u32) from the payload, timed by SysTick. */
static void calibrate(const uint8_t *p, uint16_t n)
{
    uint32_t loops, t0, t1;
    if (n != 4) {
        error(ERR_LENGTH, FRAME_CALIBRATE);
        return;
    }
    memcpy(&loops, p, 4);
    t0 = SYST_CVR;
    __asm volatile("1: subs %0, %0, #1\n bne 1b\n" : "+r"(loops) : : "cc");
    t1 = SYST_CVR;
    info((t0 - t1) & SYST_MASK);
}

void firmware_fault(void)
{
    uint8_t p[6] = {ERR_FAULT, 0, 0, 0, 0, 0};
    send(FRAME_ERROR, p, 6);
    for (;;) {
    }
}

int main(void)
{
    UART0_BAUDDIV = 16;
    UART0_CTRL = 3 | UART_RX_INTERRUPT; /* TX and RX on, the receive interrupt to wake WFI */
    __asm volatile("cpsid i");          /* taken by no handler: it only wakes the processor */
    NVIC_ISER0 = UART0_RX_IRQ;
    eth_start();
    SYST_RVR = SYST_MASK;
    SYST_CVR = 0;
    SYST_CSR = 5; /* on, the processor clock, no interrupt */
    for (;;) {
        uint8_t head[3], tail[2];
        uint16_t n, crc;
        uint32_t i;
        if (get_byte() != SYNC0) continue;
        if (get_byte() != SYNC1) continue;
        for (i = 0; i < 3; i++) head[i] = get_byte();
        n = (uint16_t)(head[1] | (head[2] << 8));
        if (n > MAX_PAYLOAD) {
            error(ERR_TOO_LONG, head[0]); /* then look for the next frame's start */
            continue;
        }
        for (i = 0; i < n; i++) rx[i] = get_byte();
        tail[0] = get_byte();
        tail[1] = get_byte();
        crc = crc16(crc16(0xFFFFu, head, 3), rx, n);
        if (crc != (uint16_t)(tail[0] | (tail[1] << 8))) {
            error(ERR_CRC, head[0]);
            continue;
        }
        counts.frames++;
        switch (head[0]) {
        case FRAME_HELLO:
            if (n == 4) memcpy(&token, rx, 4);
            info(0);
            break;
        case FRAME_CONFIG: configure(rx, n); break;
        case FRAME_STEP: step(rx, n); break;
        case FRAME_CALIBRATE: calibrate(rx, n); break;
        case FRAME_REPLAY: replay(rx, n); break;
        default: error(ERR_TYPE, head[0]); break;
        }
    }
}
