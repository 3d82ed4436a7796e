/* The mavgen-generated MAVLink 2 headers (common.xml), included once for the runner.
 * They are generated at build time into $(BUILD)/mavlink by pymavlink's mavgen. */
#ifndef RUNNER_MAVLINK_H
#define RUNNER_MAVLINK_H

#include "common/mavlink.h"

#endif
