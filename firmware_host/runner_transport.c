/* UDP and serial transport: see runner_transport.h. */
#define _POSIX_C_SOURCE 200809L
#define _DEFAULT_SOURCE        /* cfmakeraw, B921600 and the other high rates */
#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <termios.h>
#include <unistd.h>

#include "runner_transport.h"

int runner_parse_addr(const char *text, struct sockaddr_in *out)
{
    char host[64];
    const char *colon;
    char *end;
    long port;
    size_t n;
    if (text == NULL || out == NULL || (colon = strrchr(text, ':')) == NULL)
        return -1;
    n = (size_t)(colon - text);
    if (n == 0 || n >= sizeof host)
        return -1;
    memcpy(host, text, n);
    host[n] = '\0';
    errno = 0;
    port = strtol(colon + 1, &end, 10);
    if (errno || *end != '\0' || end == colon + 1 || port < 0 || port > 65535)
        return -1;
    memset(out, 0, sizeof *out);
    out->sin_family = AF_INET;
    out->sin_port = htons((uint16_t)port);
    if (inet_pton(AF_INET, host, &out->sin_addr) != 1)
        return -1;
    return 0;
}

int runner_udp_open(runner_transport *t, const struct sockaddr_in *bind_addr,
                    const struct sockaddr_in *peer)
{
    int fd, rcvbuf = 1 << 20;   /* bursts of frames: room for ~4000 ODOMETRY frames */
    memset(t, 0, sizeof *t);
    t->fd = -1;
    fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (fd < 0)
        return -1;
    (void)setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf);
    if (bind(fd, (const struct sockaddr *)bind_addr, sizeof *bind_addr) != 0
        || fcntl(fd, F_SETFL, fcntl(fd, F_GETFL) | O_NONBLOCK) != 0) {
        int e = errno;
        close(fd);
        errno = e;
        return -1;
    }
    t->fd = fd;
    t->is_udp = 1;
    if (peer != NULL) {
        t->peer = *peer;
        t->have_peer = t->fixed_peer = 1;
    }
    return 0;
}

static int baud_constant(long baud, speed_t *out)
{
    static const struct { long baud; speed_t c; } table[] = {
        {9600, B9600}, {19200, B19200}, {38400, B38400}, {57600, B57600},
        {115200, B115200}, {230400, B230400}, {460800, B460800}, {500000, B500000},
        {576000, B576000}, {921600, B921600}, {1000000, B1000000}, {1500000, B1500000},
        {2000000, B2000000}, {3000000, B3000000}};
    size_t i;
    for (i = 0; i < sizeof table / sizeof table[0]; ++i)
        if (table[i].baud == baud) {
            *out = table[i].c;
            return 0;
        }
    return -1;
}

int runner_serial_open(runner_transport *t, const char *device, long baud)
{
    struct termios tio;
    speed_t sp;
    int fd;
    memset(t, 0, sizeof *t);
    t->fd = -1;
    if (baud_constant(baud, &sp) != 0) {
        errno = EINVAL;
        return -1;
    }
    fd = open(device, O_RDWR | O_NOCTTY | O_NONBLOCK);
    if (fd < 0)
        return -1;
    if (tcgetattr(fd, &tio) != 0) {
        int e = errno;
        close(fd);
        errno = e;
        return -1;
    }
    cfmakeraw(&tio);
    tio.c_cflag |= CLOCAL | CREAD;
    tio.c_cflag &= ~(tcflag_t)(CSTOPB | CRTSCTS);
    tio.c_cc[VMIN] = 0;
    tio.c_cc[VTIME] = 0;
    if (cfsetispeed(&tio, sp) != 0 || cfsetospeed(&tio, sp) != 0
        || tcsetattr(fd, TCSANOW, &tio) != 0) {
        int e = errno;
        close(fd);
        errno = e;
        return -1;
    }
    tcflush(fd, TCIOFLUSH);
    t->fd = fd;
    t->have_peer = 1;
    return 0;
}

int runner_transport_wait(runner_transport *t, long timeout_ns)
{
    struct pollfd p;
    int ms, r;
    p.fd = t->fd;
    p.events = POLLIN;
    p.revents = 0;
    ms = timeout_ns <= 0 ? 0 : (int)((timeout_ns + 999999L) / 1000000L);
    r = poll(&p, 1, ms);
    if (r < 0)
        return errno == EINTR ? 0 : -1;
    return r > 0 ? 1 : 0;
}

ssize_t runner_transport_read(runner_transport *t, uint8_t *buf, size_t cap)
{
    ssize_t n;
    if (t->is_udp) {
        socklen_t len = sizeof t->last_from;
        n = recvfrom(t->fd, buf, cap, 0, (struct sockaddr *)&t->last_from, &len);
    } else {
        n = read(t->fd, buf, cap);
    }
    if (n < 0)
        return (errno == EAGAIN || errno == EWOULDBLOCK || errno == EINTR) ? 0 : -1;
    return n;
}

void runner_transport_learn_peer(runner_transport *t)
{
    if (t->is_udp && !t->fixed_peer) {
        t->peer = t->last_from;
        t->have_peer = 1;
    }
}

int runner_transport_write(runner_transport *t, const uint8_t *buf, size_t n)
{
    ssize_t w;
    if (!t->have_peer)
        return 0;
    if (t->is_udp)
        w = sendto(t->fd, buf, n, 0, (const struct sockaddr *)&t->peer, sizeof t->peer);
    else
        w = write(t->fd, buf, n);
    if (w != (ssize_t)n) {
        t->write_errors++;
        return -1;
    }
    return 0;
}

void runner_transport_close(runner_transport *t)
{
    if (t->fd >= 0)
        close(t->fd);
    t->fd = -1;
}

int runner_transport_port(const runner_transport *t)
{
    struct sockaddr_in a;
    socklen_t len = sizeof a;
    if (!t->is_udp || getsockname(t->fd, (struct sockaddr *)&a, &len) != 0)
        return -1;
    return (int)ntohs(a.sin_port);
}
