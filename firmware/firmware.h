/* The firmware's frames (docs/firmware.md): what its main loop and the host agree on. */
#ifndef FIRMWARE_H
#define FIRMWARE_H

#include <stdint.h>

#include "smdob.h"

#define STACK_PAINT 0x5AC3A55Cu

/* A frame: SYNC0 SYNC1, type, payload length (u16, little-endian), payload, CRC-16/CCITT
 * (polynomial 0x1021, start 0xFFFF, u16 little-endian) over type, length and payload. */
#define SYNC0 0xA5u
#define SYNC1 0x5Au

/* host to firmware */
#define FRAME_HELLO 'H'     /* -> FRAME_INFO */
#define FRAME_CONFIG 'C'    /* the follower's law -> FRAME_INFO */
#define FRAME_STEP 'S'      /* one period -> FRAME_OUTPUT */
#define FRAME_CALIBRATE 'K' /* a loop of known length -> FRAME_INFO */
#define FRAME_REPLAY 'R'    /* steps recorded in memory -> FRAME_REPLAYED */
/* firmware to host */
#define FRAME_INFO 'I'
#define FRAME_OUTPUT 'O'
#define FRAME_ERROR 'E'
#define FRAME_REPLAYED 'P'

/* FRAME_ERROR's codes */
enum {
    ERR_CRC = 1,            /* the checksum does not match */
    ERR_TOO_LONG = 2,       /* a length above MAX_PAYLOAD */
    ERR_TYPE = 3,           /* a type the firmware does not know */
    ERR_LENGTH = 4,         /* a payload of the wrong length for its type */
    ERR_NOT_CONFIGURED = 5, /* a step before any configuration */
    ERR_CONFIG = 6,         /* a configuration out of the firmware's limits */
    ERR_FAULT = 7           /* a processor fault: the firmware stops */
};

/* the limits of one follower's controller */
#define MAX_M 4
#define MAX_D 8

/* the longest payload: a step's, flags and 4 m + 2 + 2 d + 3 d m + m reals */
#define MAX_PAYLOAD ((1 + 5 * MAX_M + 2 + 2 * MAX_D + 3 * MAX_D * MAX_M) * sizeof(smdob_real))

void firmware_fault(void);
uint32_t firmware_stack_used(void);

#endif
