/*
 * lcec_extrinsic.h — layout of the messages lcecd publishes over iceoryx2.
 *
 * Services (publish-subscribe, history 1, so a late subscriber gets the extrinsic
 * in service at once):
 *   "lcec/extrinsic"         payload lcec_extrinsic_message (type name "lcec_extrinsic_message")
 *   "lcec/extrinsic/events"  payload lcec_event_message     (type name "lcec_event_message")
 * The service name is configurable in lcecd.toml ([publish] service); events are
 * always "<service>/events".
 *
 * Subscribing from C++ with iceoryx2's C++ bindings (iceoryx2-cxx):
 *
 *   #include "iox2/node.hpp"
 *   #include "lcec_extrinsic.h"
 *   struct Extrinsic : lcec_extrinsic_message {
 *       static constexpr const char* IOX2_TYPE_NAME = "lcec_extrinsic_message";
 *   };
 *   auto node = iox2::NodeBuilder().create<iox2::ServiceType::Ipc>().expect("node");
 *   auto service = node.service_builder(iox2::ServiceName::create("lcec/extrinsic").expect("name"))
 *                      .publish_subscribe<Extrinsic>()
 *                      .history_size(1).subscriber_max_buffer_size(16).max_subscribers(32)
 *                      .open_or_create().expect("service");
 *   auto subscriber = service.subscriber_builder().create().expect("subscriber");
 *   // loop: auto sample = subscriber.receive().expect("receive");
 *   //       if (sample.has_value() && sample->payload().version == LCEC_MESSAGE_VERSION) { ... }
 *
 * The service's settings (history 1, buffer 16, 32 subscribers) must match lcecd's,
 * or opening fails with an incompatible-QoS error. From C, the iceoryx2 C bindings
 * take the same type name and size/alignment (iox2_service_builder_pub_sub_set_payload_type_details).
 * Check `version` on every message.
 */
#ifndef LCEC_EXTRINSIC_H
#define LCEC_EXTRINSIC_H

#include <stdint.h>

#define LCEC_MESSAGE_VERSION 1u

/* status */
#define LCEC_STATUS_OK 0u
#define LCEC_STATUS_SUSPECT 1u
#define LCEC_STATUS_DEGRADED 2u
#define LCEC_STATUS_RECALIBRATING 3u
#define LCEC_STATUS_UNOBSERVABLE 4u

/* origin */
#define LCEC_ORIGIN_CONFIG 0u
#define LCEC_ORIGIN_RESTORED 1u
#define LCEC_ORIGIN_AUTO 2u
#define LCEC_ORIGIN_MANUAL 3u

/* event kind */
#define LCEC_EVENT_DRIFT_DETECTED 0u
#define LCEC_EVENT_RECALIBRATION_STARTED 1u
#define LCEC_EVENT_RECALIBRATION_ACCEPTED 2u
#define LCEC_EVENT_RECALIBRATION_REJECTED 3u
#define LCEC_EVENT_FAULT 4u
#define LCEC_EVENT_RECOVERED 5u

typedef struct lcec_extrinsic_message {
    uint32_t version;          /* LCEC_MESSAGE_VERSION */
    uint32_t status;           /* LCEC_STATUS_* */
    uint64_t sequence;         /* +1 per message of one daemon run */
    uint64_t sensor_time_ns;   /* sensor time of the data the status refers to; 0 before the first pair */
    uint64_t wall_time_ns;     /* publish time, ns since the Unix epoch */
    double t_camera_lidar[16]; /* row-major 4x4: p_camera = R p_lidar + t */
    double covariance[36];     /* row-major 6x6 of (rx, ry, rz [rad], tx, ty, tz [m]); zeros if unknown */
    double drift_score;        /* accumulated drift evidence (CUSUM, sigma units) */
    uint32_t origin;           /* LCEC_ORIGIN_* */
    uint32_t reserved;
    char lidar_frame[32];      /* NUL-padded UTF-8 */
    char camera_frame[32];
} lcec_extrinsic_message;

typedef struct lcec_event_message {
    uint32_t version;          /* LCEC_MESSAGE_VERSION */
    uint32_t kind;             /* LCEC_EVENT_* */
    uint64_t sequence;
    uint64_t wall_time_ns;
    double value;              /* drift score, or the gate's margin */
    char detail[128];          /* NUL-padded UTF-8 */
} lcec_event_message;

_Static_assert(sizeof(lcec_extrinsic_message) == 528, "lcec_extrinsic_message is 528 bytes");
_Static_assert(sizeof(lcec_event_message) == 160, "lcec_event_message is 160 bytes");

#endif /* LCEC_EXTRINSIC_H */
