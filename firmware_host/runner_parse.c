/* MAVLink 2 framing: see runner_parse.h.  Resynchronisation: after a bad checksum, an
 * unknown id or a truncated frame the scan restarts at the byte after that frame's
 * start byte (a false start byte inside garbage must not swallow a real frame that
 * follows); the bytes up to the next start byte then belong to the bad frame and are
 * not counted again as garbage. */
#include <string.h>

#include "runner_parse.h"

static const char *const drop_names[RUNNER_DROP_N] = {
    "crc", "truncated", "garbage", "unknown_id", "foreign_sysid", "stale", "out_of_order",
    "nonfinite", "absurd", "unsupported"};

const char *runner_drop_name(int reason)
{
    return (reason >= 0 && reason < RUNNER_DROP_N) ? drop_names[reason] : "?";
}

#define HDR 10          /* start byte + 9 header bytes */

size_t runner_scan(const uint8_t *buf, size_t n, int final, runner_link_stats *st,
                   runner_frame_fn fn, void *ctx)
{
    size_t i = 0;
    int in_garbage = 0, quiet = 0;     /* quiet: inside a dropped frame's bytes */
    mavlink_message_t msg;
    if (buf == NULL || st == NULL)
        return 0;
    while (i < n) {
        size_t rem = n - i, len, total;
        uint8_t inc;
        uint32_t msgid;
        uint16_t crc;
        const mavlink_msg_entry_t *e;
        if (buf[i] != MAVLINK_STX) {
            if (!quiet) {
                if (!in_garbage)
                    st->drops[RUNNER_DROP_GARBAGE]++;
                in_garbage = 1;
                st->garbage_bytes++;
            }
            st->bytes++;
            i++;
            continue;
        }
        in_garbage = 0;
        if (rem < HDR) {
            if (!final)
                break;
            st->drops[RUNNER_DROP_TRUNCATED]++;
            quiet = 1;
            st->bytes++;
            i++;
            continue;
        }
        len = buf[i + 1];
        inc = buf[i + 2];
        if (inc & ~MAVLINK_IFLAG_MASK) {          /* not a MAVLink 2 header we can read */
            if (!quiet) {
                st->drops[RUNNER_DROP_GARBAGE]++;
                st->garbage_bytes++;
                in_garbage = 1;
            }
            st->bytes++;
            i++;
            continue;
        }
        total = HDR + len + MAVLINK_NUM_CHECKSUM_BYTES
                + ((inc & MAVLINK_IFLAG_SIGNED) ? MAVLINK_SIGNATURE_BLOCK_LEN : 0);
        if (rem < total) {
            if (!final)
                break;
            st->drops[RUNNER_DROP_TRUNCATED]++;
            quiet = 1;
            st->bytes++;
            i++;
            continue;
        }
        msgid = (uint32_t)buf[i + 7] | ((uint32_t)buf[i + 8] << 8) | ((uint32_t)buf[i + 9] << 16);
        e = mavlink_get_msg_entry(msgid);
        if (e == NULL) {
            st->drops[RUNNER_DROP_UNKNOWN_ID]++;
            quiet = 1;
            st->bytes++;
            i++;
            continue;
        }
        crc = crc_calculate(buf + i + 1, (uint16_t)(HDR - 1 + len));
        crc_accumulate(e->crc_extra, &crc);
        if (buf[i + HDR + len] != (uint8_t)(crc & 0xFF)
            || buf[i + HDR + len + 1] != (uint8_t)(crc >> 8)) {
            st->drops[RUNNER_DROP_CRC]++;
            quiet = 1;
            st->bytes++;
            i++;
            continue;
        }
        memset(&msg, 0, sizeof msg);
        msg.magic = MAVLINK_STX;
        msg.len = (uint8_t)len;
        msg.incompat_flags = inc;
        msg.compat_flags = buf[i + 3];
        msg.seq = buf[i + 4];
        msg.sysid = buf[i + 5];
        msg.compid = buf[i + 6];
        msg.msgid = msgid;
        memcpy(_MAV_PAYLOAD_NON_CONST(&msg), buf + i + HDR, len);
        msg.checksum = crc;
        if (inc & MAVLINK_IFLAG_SIGNED)           /* kept, not verified (no signing keys) */
            memcpy(msg.signature, buf + i + HDR + len + MAVLINK_NUM_CHECKSUM_BYTES,
                   MAVLINK_SIGNATURE_BLOCK_LEN);
        st->frames_ok++;
        st->bytes += total;
        if (fn != NULL)
            fn(ctx, &msg);
        i += total;
        quiet = 0;
    }
    return i;
}
