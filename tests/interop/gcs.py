"""A ground control station written with pymavlink (an implementation
nobody here wrote), signing with the key file given as its argument, against teleop's GCS endpoint: it listens, prints its
port, waits to see vehicles 1 and 2 as MAVLink systems with every message
the endpoint promises, then moves vehicle 1, lands it, and arms vehicle 2.
Prints one JSON object of what it saw; the Rust test judges it."""

import json
import os
import sys
import time

# MAVLink 2 from the first frame: pymavlink otherwise starts in MAVLink 1
# and rebuilds its protocol object when it hears MAVLink 2, dropping the
# signing set up on it.
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
# MAVLink 2 signing with the fleet key file (`teleop keygen`: 64 hex
# digits, `#` lines ignored): signs what it sends, and pymavlink drops
# what is not signed with it.
with open(sys.argv[1]) as f:
    key_hex = "".join(line.strip() for line in f if not line.lstrip().startswith("#"))
conn.setup_signing(bytes.fromhex(key_hex), sign_outgoing=True, link_id=1)
print(json.dumps({"port": conn.port.getsockname()[1]}), flush=True)

latest = {}
KINDS = ("HEARTBEAT", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SYS_STATUS")
named = {}
acks = []
# Vehicle 1's NED position every 0.25 s from the position target on, for
# the report: a failure shows how it flew.
track = []
recording = [None]
TRACK_EVERY_S = 0.25


def pump(timeout):
    m = conn.recv_match(blocking=True, timeout=timeout)
    if m is None or m.get_type() == "BAD_DATA":
        return None
    key = (m.get_srcSystem(), m.get_type())
    latest[key] = m
    if m.get_type() == "NAMED_VALUE_FLOAT":
        named[(m.get_srcSystem(), m.name)] = m.value
    if m.get_type() == "LOCAL_POSITION_NED" and key[0] == 1 and recording[0] is not None:
        t = time.time() - recording[0]
        if not track or t - track[-1][0] >= TRACK_EVERY_S:
            track.append([round(t, 2), round(m.x, 3), round(m.y, 3), round(m.z, 3)])
    if m.get_type() == "COMMAND_ACK":
        acks.append({"system": m.get_srcSystem(), "command": m.command, "result": m.result})
    return m


def until(pred, timeout):
    end = time.time() + timeout
    while time.time() < end:
        pump(0.2)
        if pred():
            return time.time()
    return None


def armed(system):
    hb = latest.get((system, "HEARTBEAT"))
    return hb is not None and bool(hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def local(system):
    p = latest.get((system, "LOCAL_POSITION_NED"))
    return None if p is None else (p.x, p.y, p.z)


def near(system, target, tol):
    p = local(system)
    return p is not None and all(abs(a - b) <= tol for a, b in zip(p, target))


report = {}
# Both backward delays and vehicle 1's forward delay (vehicle 2, disarmed,
# gets no commands to time its forward link by).
NAMED = ((1, "fwd_dly_s"), (1, "bwd_dly_s"), (2, "bwd_dly_s"))
seen = until(lambda: all((s, k) in latest for s in (1, 2) for k in KINDS) and all(n in named for n in NAMED), 30)
report["all_messages_seen"] = seen is not None
report["systems"] = sorted({s for (s, k) in latest if k == "HEARTBEAT"})
for s in (1, 2):
    hb, att = latest.get((s, "HEARTBEAT")), latest.get((s, "ATTITUDE_QUATERNION"))
    g, st = latest.get((s, "GLOBAL_POSITION_INT")), latest.get((s, "SYS_STATUS"))
    report[str(s)] = {
        "type": hb.type if hb else None,
        "armed": armed(s),
        "q": [att.q1, att.q2, att.q3, att.q4] if att else None,
        "local_ned": local(s),
        "lat_deg": g.lat / 1e7 if g else None,
        "lon_deg": g.lon / 1e7 if g else None,
        "relative_alt_m": g.relative_alt / 1e3 if g else None,
        "drop_rate_comm": st.drop_rate_comm if st else None,
        "fwd_dly_s": named.get((s, "fwd_dly_s")),
        "bwd_dly_s": named.get((s, "bwd_dly_s")),
    }

# Vehicle 1 to 1 m north, 1.5 m up (NED x = 1, z = -1.5), heading kept.
ignore = 0b0000_1101_1111_1000  # velocity, acceleration, yaw and yaw rate ignored: position only
t0 = time.time()
recording[0] = t0
conn.mav.set_position_target_local_ned_send(0, 1, 1, mavutil.mavlink.MAV_FRAME_LOCAL_NED, ignore,
                                            1.0, 0.0, -1.5, 0, 0, 0, 0, 0, 0, 0, 0)
reached = until(lambda: near(1, (1.0, 0.0, -1.5), 0.1), 30)
report["goto_reached_s"] = None if reached is None else reached - t0
# Held there (within 10 cm for a second) before landing, so the landing
# starts near the target rather than from the step's overshoot. 10 cm, not
# 5: on a loaded CI machine the hover after the step once stayed outside
# 5 cm for 30 s (the track below shows how it flew).
settled_since = [None]


def settled():
    if not near(1, (1.0, 0.0, -1.5), 0.10):
        settled_since[0] = None
        return False
    settled_since[0] = settled_since[0] or time.time()
    return time.time() - settled_since[0] >= 1.0


report["goto_settled_s"] = None if until(settled, 30) is None else time.time() - t0

# Land it: down to the ground, then disarmed.
t0 = time.time()
conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
landed = until(lambda: not armed(1) and near(1, (1.0, 0.0, 0.0), 0.15), 40)
report["land_disarmed_s"] = None if landed is None else landed - t0
report["landed_local_ned"] = local(1)
report["track_1"] = track
recording[0] = None

# Arm vehicle 2, which waited disarmed on the ground.
t0 = time.time()
conn.mav.command_long_send(2, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
armed_at = until(lambda: armed(2), 20)
report["arm_s"] = None if armed_at is None else armed_at - t0
report["acks"] = acks
print(json.dumps(report), flush=True)
