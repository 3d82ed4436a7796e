/* Byte transport for tavn_runner: a UDP socket or a serial device (termios, 8N1, raw).
 *
 * UDP: bound to a local address; frames go to a fixed peer (--peer) or, without one, to
 * the address of the last datagram that carried an accepted autopilot frame
 * (runner_transport_learn_peer).  Reads never block (use runner_transport_wait). */
#ifndef RUNNER_TRANSPORT_H
#define RUNNER_TRANSPORT_H

#include <netinet/in.h>
#include <stddef.h>
#include <stdint.h>
#include <sys/types.h>

typedef struct {
    int fd;
    int is_udp;
    int have_peer, fixed_peer;
    struct sockaddr_in peer, last_from;
    uint64_t write_errors;
} runner_transport;

/* "IP:PORT" -> address; 0 or -1 */
int runner_parse_addr(const char *text, struct sockaddr_in *out);
/* 0, or -1 with errno set; peer may be NULL */
int runner_udp_open(runner_transport *t, const struct sockaddr_in *bind_addr,
                    const struct sockaddr_in *peer);
/* 0, or -1 (errno; EINVAL for a baud rate termios does not have) */
int runner_serial_open(runner_transport *t, const char *device, long baud);
/* wait up to timeout_ns for input: 1 readable, 0 timeout, -1 error */
int runner_transport_wait(runner_transport *t, long timeout_ns);
/* one datagram (UDP) or what is there (serial); 0 when nothing, -1 on error */
ssize_t runner_transport_read(runner_transport *t, uint8_t *buf, size_t cap);
/* UDP: the sender of the last datagram becomes the peer (unless fixed) */
void runner_transport_learn_peer(runner_transport *t);
/* 0 sent (or no peer yet: dropped), -1 error (counted) */
int runner_transport_write(runner_transport *t, const uint8_t *buf, size_t n);
void runner_transport_close(runner_transport *t);
/* the bound UDP port (after binding port 0: the one the kernel chose), -1 for serial */
int runner_transport_port(const runner_transport *t);

#endif
