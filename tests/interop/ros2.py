"""A ROS 2 user of the ground's `[ground.ros2]` topics (issue 17), written
with nothing of teleop's: the eclipse-zenoh Python client carries the
samples, rosbags (an independent CDR implementation with the ROS 2 message
definitions) decodes and encodes them.

Usage: ros2.py ENDPOINT CERT_DIR PILOT_NAME STRANGER_NAME
  Connects to ENDPOINT (the ground's QUIC listener) with mutual TLS from
  CERT_DIR (ca.pem, NAME.pem, NAME.key: `teleop certs`) as PILOT_NAME,
  watches vehicle 1's topics for 3 s; then, as STRANGER_NAME (a certificate
  of the fleet without the right to send setpoints), publishes a setpoint
  and watches the reference for 2 s; then, as the pilot, publishes a
  setpoint 0.5 m east and 0.3 m up of the hover at [0, 0, 1] and waits (at
  most 20 s) for the measured odometry to reach it. Prints one JSON report
  on stdout.
"""

import json
import math
import sys
import threading
import time

import zenoh
from rosbags.typesys import Stores, get_typestore

TYPES = get_typestore(Stores.ROS2_HUMBLE)
TOPICS = {
    "teleop/v1/odometry": "nav_msgs/msg/Odometry",
    "teleop/v1/odometry/predicted": "nav_msgs/msg/Odometry",
    "teleop/v1/reference": "geometry_msgs/msg/PoseStamped",
}
TARGET = [0.5, 0.0, 1.3]


def stamp_s(header):
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def session_config(endpoint, cert_dir, name):
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("scouting/multicast/enabled", "false")
    tls = {
        "root_ca_certificate": f"{cert_dir}/ca.pem",
        "connect_certificate": f"{cert_dir}/{name}.pem",
        "connect_private_key": f"{cert_dir}/{name}.key",
        "enable_mtls": True,
    }
    config.insert_json5("transport/link/tls", json.dumps(tls))
    return config


def setpoint_payload(position):
    """A geometry_msgs/msg/PoseStamped in the world frame, stamped now."""
    header_type = TYPES.types["std_msgs/msg/Header"]
    time_type = TYPES.types["builtin_interfaces/msg/Time"]
    pose_type = TYPES.types["geometry_msgs/msg/Pose"]
    point_type = TYPES.types["geometry_msgs/msg/Point"]
    quaternion_type = TYPES.types["geometry_msgs/msg/Quaternion"]
    stamped_type = TYPES.types["geometry_msgs/msg/PoseStamped"]
    now = time.time()
    setpoint = stamped_type(
        header=header_type(stamp=time_type(sec=int(now), nanosec=int((now % 1) * 1e9)), frame_id="map"),
        pose=pose_type(
            position=point_type(x=position[0], y=position[1], z=position[2]),
            orientation=quaternion_type(x=0.0, y=0.0, z=0.0, w=1.0),
        ),
    )
    return bytes(TYPES.serialize_cdr(setpoint, "geometry_msgs/msg/PoseStamped"))


def main():
    endpoint, cert_dir, name, stranger = sys.argv[1:5]
    config = session_config(endpoint, cert_dir, name)

    lock = threading.Lock()
    seen = {key: [] for key in TOPICS}
    errors = []

    def on_sample(sample):
        key = str(sample.key_expr)
        if key not in TOPICS:
            return
        try:
            message = TYPES.deserialize_cdr(bytes(sample.payload.to_bytes()), TOPICS[key])
        except Exception as error:  # noqa: BLE001 - reported, never hidden
            with lock:
                errors.append(f"{key}: {error}")
            return
        with lock:
            seen[key].append((time.time(), message))

    report = {"decode_errors": errors}
    with zenoh.open(config) as session:
        session.declare_subscriber("teleop/v1/**", on_sample)
        deadline = time.time() + 20
        while time.time() < deadline and not seen["teleop/v1/reference"]:
            time.sleep(0.05)
        time.sleep(3.0)
        with lock:
            snapshot = {key: list(values) for key, values in seen.items()}
        report["counts"] = {key: len(values) for key, values in snapshot.items()}
        if not all(snapshot.values()):
            print(json.dumps(report))
            return 1

        odometry = [m for _, m in snapshot["teleop/v1/odometry"]]
        predicted = [m for _, m in snapshot["teleop/v1/odometry/predicted"]]
        references = [m for _, m in snapshot["teleop/v1/reference"]]
        last = odometry[-1]
        p, q = last.pose.pose.position, last.pose.pose.orientation
        report["frame_id"] = last.header.frame_id
        report["child_frame_id"] = last.child_frame_id
        report["measured"] = [p.x, p.y, p.z]
        report["orientation_xyzw"] = [q.x, q.y, q.z, q.w]
        v = last.twist.twist.linear
        report["body_speed_m_s"] = math.sqrt(v.x**2 + v.y**2 + v.z**2)
        report["covariance_len"] = len(last.pose.covariance)
        # Every measured pose, to be matched against teleop's own states.
        report["measured_poses"] = [
            [m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z,
             m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z,
             m.pose.pose.orientation.w]
            for m in odometry
        ]
        stamps = [stamp_s(m.header) for m in odometry]
        report["stamps_increase"] = all(b >= a for a, b in zip(stamps, stamps[1:]))
        # Unix time: the stamp of a sample just received is a little before now.
        report["stamp_age_s"] = snapshot["teleop/v1/odometry"][-1][0] - stamps[-1]
        lp = predicted[-1].pose.pose.position
        report["predicted"] = [lp.x, lp.y, lp.z]
        report["predicted_ahead_s"] = stamp_s(predicted[-1].header) - stamps[-1]
        rp = references[-1].pose.position
        report["reference"] = [rp.x, rp.y, rp.z]
        report["reference_frame_id"] = references[-1].header.frame_id

        def latest_reference():
            with lock:
                r = seen["teleop/v1/reference"][-1][1].pose.position
            return [r.x, r.y, r.z]

        # A certificate of the fleet that may read but not send setpoints:
        # the ground's access control drops its setpoint.
        with zenoh.open(session_config(endpoint, cert_dir, stranger)) as other:
            for _ in range(3):
                other.put("teleop/v1/setpoint", setpoint_payload([-0.5, 0.0, 1.3]))
                time.sleep(0.1)
            time.sleep(2.0)
        report["reference_after_stranger"] = latest_reference()

        # The pilot's setpoint, stamped now, sent a few times as a ROS node would.
        payload = setpoint_payload(TARGET)
        report["setpoint_header_hex"] = payload[:4].hex()
        sent = time.time()
        reached = None
        publisher = session.declare_publisher("teleop/v1/setpoint")
        for _ in range(3):
            publisher.put(bytes(payload))
            time.sleep(0.1)
        while time.time() < sent + 20:
            with lock:
                latest = seen["teleop/v1/odometry"][-1][1]
            lp = latest.pose.pose.position
            if math.dist([lp.x, lp.y, lp.z], TARGET) < 0.05:
                reached = time.time() - sent
                break
            time.sleep(0.05)
        report["setpoint_reached_s"] = reached
        report["reference_after"] = latest_reference()
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
