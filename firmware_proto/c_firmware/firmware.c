/*
 * A minimal robot firmware speaking the envid dialect, built from the C headers that
 * firmware_proto.generate_c() produces from envid.xml.
 *
 * Usage: firmware DEVICE [N_ODOMETRY]
 *   Opens DEVICE (a serial port or the slave side of a pty), sends a HEARTBEAT, N_ODOMETRY
 *   ODOMETRY messages (default 50) along a straight line at 50 Hz stamps, and one camera frame
 *   by image transfer (ENV_FRAME_STAMP, DATA_TRANSMISSION_HANDSHAKE, ENCAPSULATED_DATA) whose
 *   600 bytes are i * 7 mod 256. It then waits up to 5 s for ENV_IDENTIFICATION and prints it:
 *   "IDENT state=S env=E name=N confidence=C matched=M mapped=P revision=R changed=F n_changed=K
 *   map_time=T" (F: 1 when the ENV_ID_FLAGS_CHANGED bit of the extension field `flags` is set;
 *   T: the extension field `map_time_usec`, the robot time of the map the result answers).
 *   Exit status: 0 after printing, 1 on timeout, 2 on a bad argument or device.
 */
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/select.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "mavlink.h"

#define SYSTEM_ID 1
#define COMPONENT_ID MAV_COMP_ID_AUTOPILOT1
#define FRAME_BYTES 600
#define CHUNK_BYTES 253

static int fd = -1;

static void send_message(const mavlink_message_t *msg)
{
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    uint16_t len = mavlink_msg_to_send_buffer(buf, msg);
    uint16_t done = 0;
    while (done < len) {
        ssize_t n = write(fd, buf + done, len - done);
        if (n < 0 && errno != EAGAIN && errno != EINTR) {
            perror("write");
            exit(2);
        }
        if (n > 0) {
            done += (uint16_t)n;
        }
    }
}

static void send_odometry(int i)
{
    /* 1 cm forward per step, turning 0.01 rad per step: yaw as a quaternion about +z (FLU) */
    float yaw = 0.01f * (float)i;
    float q[4] = {cosf(yaw / 2), 0.0f, 0.0f, sinf(yaw / 2)};
    float cov[21];
    mavlink_message_t msg;
    for (int k = 0; k < 21; k++) {
        cov[k] = NAN;
    }
    mavlink_msg_odometry_pack(SYSTEM_ID, COMPONENT_ID, &msg, 20000ULL * (uint64_t)i, MAV_FRAME_LOCAL_FLU,
                              MAV_FRAME_BODY_FRD, 0.01f * (float)i, 0.0f, 0.0f, q, 0, 0, 0, 0, 0, 0, cov, cov,
                              0, MAV_ESTIMATOR_TYPE_NAIVE, 0);
    send_message(&msg);
}

static void send_frame(uint64_t stamp_us)
{
    uint8_t image[FRAME_BYTES];
    uint16_t packets = (FRAME_BYTES + CHUNK_BYTES - 1) / CHUNK_BYTES;
    mavlink_message_t msg;
    for (int i = 0; i < FRAME_BYTES; i++) {
        image[i] = (uint8_t)(i * 7);
    }
    mavlink_msg_env_frame_stamp_pack(SYSTEM_ID, COMPONENT_ID, &msg, stamp_us, 1);
    send_message(&msg);
    mavlink_msg_data_transmission_handshake_pack(SYSTEM_ID, COMPONENT_ID, &msg, MAVLINK_DATA_STREAM_IMG_JPEG,
                                                 FRAME_BYTES, 20, 30, packets, CHUNK_BYTES, 80);
    send_message(&msg);
    for (uint16_t seq = 0; seq < packets; seq++) {
        uint8_t chunk[CHUNK_BYTES] = {0};
        size_t start = (size_t)seq * CHUNK_BYTES;
        size_t n = FRAME_BYTES - start < CHUNK_BYTES ? FRAME_BYTES - start : CHUNK_BYTES;
        memcpy(chunk, image + start, n);
        mavlink_msg_encapsulated_data_pack(SYSTEM_ID, COMPONENT_ID, &msg, seq, chunk);
        send_message(&msg);
    }
}

static int wait_for_identification(double timeout_s)
{
    mavlink_message_t msg;
    mavlink_status_t status;
    struct timespec start, now;
    clock_gettime(CLOCK_MONOTONIC, &start);
    for (;;) {
        clock_gettime(CLOCK_MONOTONIC, &now);
        double left = timeout_s - (double)(now.tv_sec - start.tv_sec) - 1e-9 * (double)(now.tv_nsec - start.tv_nsec);
        if (left <= 0) {
            return 1;
        }
        fd_set readable;
        FD_ZERO(&readable);
        FD_SET(fd, &readable);
        struct timeval tv = {(time_t)left, (suseconds_t)((left - (double)(time_t)left) * 1e6)};
        if (select(fd + 1, &readable, NULL, NULL, &tv) <= 0) {
            continue;
        }
        uint8_t buf[512];
        ssize_t n = read(fd, buf, sizeof buf);
        for (ssize_t i = 0; i < n; i++) {
            if (!mavlink_parse_char(MAVLINK_COMM_0, buf[i], &msg, &status)) {
                continue;
            }
            if (msg.msgid == MAVLINK_MSG_ID_ENV_IDENTIFICATION) {
                mavlink_env_identification_t id;
                char name[33] = {0};
                mavlink_msg_env_identification_decode(&msg, &id);
                memcpy(name, id.env_name, 32);
                printf("IDENT state=%u env=%d name=%s confidence=%.3f matched=%u mapped=%u revision=%u "
                       "changed=%d n_changed=%u map_time=%llu\n",
                       id.state, id.env_index, name, id.confidence, id.n_matched, id.n_mapped, id.db_revision,
                       (id.flags & ENV_ID_FLAGS_CHANGED) != 0, id.n_changed,
                       (unsigned long long)id.map_time_usec);
                fflush(stdout);
                return 0;
            }
        }
    }
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        fprintf(stderr, "usage: %s DEVICE [N_ODOMETRY]\n", argv[0]);
        return 2;
    }
    int n_odometry = argc > 2 ? atoi(argv[2]) : 50;
    fd = open(argv[1], O_RDWR | O_NOCTTY);
    if (fd < 0) {
        perror(argv[1]);
        return 2;
    }
    struct termios tio;
    if (tcgetattr(fd, &tio) == 0) {
        cfmakeraw(&tio);
        tcsetattr(fd, TCSANOW, &tio);
    }
    mavlink_message_t msg;
    mavlink_msg_heartbeat_pack(SYSTEM_ID, COMPONENT_ID, &msg, MAV_TYPE_GROUND_ROVER, MAV_AUTOPILOT_GENERIC, 0, 0,
                               MAV_STATE_ACTIVE);
    send_message(&msg);
    for (int i = 0; i < n_odometry; i++) {
        send_odometry(i);
    }
    send_frame(20000ULL * (uint64_t)n_odometry);
    int rc = wait_for_identification(5.0);
    close(fd);
    return rc;
}
