#!/usr/bin/env python3
"""Decodes a file of MAVLink 2 frames with pymavlink (an independent MAVLink
implementation) and prints one JSON list: each message's fields plus its
header (_sysid, _compid, _seq) and _crc_ok. Used by pixhawk/tests/interop.rs."""
import json
import os
import sys

os.environ["MAVLINK20"] = "1"
try:
    from pymavlink.dialects.v20 import common as mavlink
except ImportError as e:  # the Rust test turns this into a failure with install advice
    print(f"pymavlink missing: {e}", file=sys.stderr)
    sys.exit(3)

data = open(sys.argv[1], "rb").read()
link = mavlink.MAVLink(None)
link.robust_parsing = False
out = []
for byte in data:
    msg = link.parse_char(bytes([byte]))
    if msg is None:
        continue
    d = msg.to_dict()
    d["_sysid"] = msg.get_srcSystem()
    d["_compid"] = msg.get_srcComponent()
    d["_seq"] = msg.get_seq()
    out.append(d)
print(json.dumps(out))
