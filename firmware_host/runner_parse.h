/* MAVLink 2 framing for tavn_runner: bytes in, checked frames out, bad bytes counted.
 *
 * The framing is checked here (start byte, header, length, CRC with the message's
 * CRC_EXTRA from the mavgen tables); what a frame means (system id, time stamps, field
 * ranges) is checked by runner_inputs.c.  No allocation, no I/O, no globals: a parser
 * is a caller-owned struct, so a fuzzer can drive it directly. */
#ifndef RUNNER_PARSE_H
#define RUNNER_PARSE_H

#include <stddef.h>
#include <stdint.h>

#include "runner_mavlink.h"

/* Why a frame (or a run of bytes) was dropped.  The framing reasons are counted by
 * runner_parse; the others by runner_inputs. */
enum runner_drop {
    RUNNER_DROP_CRC = 0,        /* checksum (with CRC_EXTRA) wrong */
    RUNNER_DROP_TRUNCATED,      /* a datagram ended inside a frame */
    RUNNER_DROP_GARBAGE,        /* a run of bytes outside any frame (incl. MAVLink 1, bad flags) */
    RUNNER_DROP_UNKNOWN_ID,     /* message id not in common.xml */
    RUNNER_DROP_FOREIGN_SYSID,  /* not from the autopilot / camera we listen to */
    RUNNER_DROP_STALE,          /* time stamp older than the state timeout */
    RUNNER_DROP_OUT_OF_ORDER,   /* time stamp not after the last accepted one */
    RUNNER_DROP_NONFINITE,      /* NaN or Inf in a field we use */
    RUNNER_DROP_ABSURD,         /* a field outside its physical range */
    RUNNER_DROP_UNSUPPORTED,    /* a frame id / option we do not implement */
    RUNNER_DROP_N
};

const char *runner_drop_name(int reason);

typedef struct {
    uint64_t frames_ok;               /* well-formed frames handed on */
    uint64_t bytes;                   /* bytes scanned */
    uint64_t garbage_bytes;           /* bytes in RUNNER_DROP_GARBAGE runs */
    uint64_t drops[RUNNER_DROP_N];    /* dropped frames (or garbage runs) by reason */
} runner_link_stats;

typedef void (*runner_frame_fn)(void *ctx, const mavlink_message_t *msg);

/* Scan buf[0, n): each well-formed frame is decoded into a mavlink_message_t and passed
 * to fn (fn may be NULL).  Returns the number of bytes consumed.  final != 0 (one UDP
 * datagram): everything is consumed and a frame cut off by the end counts as
 * truncated.  final == 0 (a byte stream): a trailing partial frame is not consumed;
 * the caller keeps those bytes (at most RUNNER_FRAME_MAX - 1) and scans them again
 * with the next read. */
size_t runner_scan(const uint8_t *buf, size_t n, int final, runner_link_stats *st,
                   runner_frame_fn fn, void *ctx);

#define RUNNER_FRAME_MAX MAVLINK_MAX_PACKET_LEN

#endif
