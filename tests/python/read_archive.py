"""Reads a fleet-eval archive as a user's tools do: the Python `mcap` reader with the ROS 2
decoder of `mcap-ros2-support` for the CDR channels, JSON for the reports, each report
validated against the JSON Schema its channel carries. Prints, as JSON, what every channel
held, and draws the maps and the runs' paths from the archive alone (the messages Foxglove's
3D panel reads), placed in the world frame by the archive's /tf_static, into a PNG.

Usage: read_archive.py ARCHIVE_DIR_OR_FILE OUT.json OUT.png
"""

import json
import struct
import sys
import zlib
from pathlib import Path

import jsonschema
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory


class JsonDecoderFactory(McapDecoderFactory):
    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json":
            return lambda data: json.loads(data)
        return None


def ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def read(files):
    out = {
        "errors": [],
        "channels": {},
        "maps": {},
        "placements": {},
        "paths": [],
        "records": {},
        "reports": [],
        "poses": {},
        "invalid_reports": 0,
    }
    for path in files:
        with open(path, "rb") as f:
            reader = make_reader(
                f, decoder_factories=[Ros2DecoderFactory(), JsonDecoderFactory()]
            )
            schemas = {}
            try:
                for schema, channel, message, decoded in reader.iter_decoded_messages():
                    topic = channel.topic
                    c = out["channels"].setdefault(
                        topic,
                        {
                            "schema": schema.name if schema else None,
                            "schema_encoding": schema.encoding if schema else None,
                            "message_encoding": channel.message_encoding,
                            "messages": 0,
                        },
                    )
                    c["messages"] += 1
                    take(out, schemas, schema, topic, message, decoded)
            except Exception as e:  # what broke, for the test to show
                out["errors"].append(f"{path}: {type(e).__name__}: {e}")
    return out


def take(out, schemas, schema, topic, message, m):
    name = schema.name if schema else ""
    if name == "fleet_eval.RunReport":
        if schema.id not in schemas:
            schemas[schema.id] = json.loads(schema.data)
        try:
            jsonschema.validate(m, schemas[schema.id])
        except jsonschema.ValidationError as e:
            out["invalid_reports"] += 1
            out["errors"].append(f"{topic}: report does not match its schema: {e.message}")
        if topic.endswith("/report"):
            out["reports"].append(
                {k: m.get(k) for k in ("robot", "run_id", "outcome", "map", "task", "start", "goal")}
            )
    elif name == "fleet_eval_msgs/msg/RecordBatch":
        runs = out["records"].setdefault(m.robot, {})
        rows = runs.setdefault(m.run_id, [])
        n = len(m.t)
        for col in (m.x, m.y, m.theta, m.v, m.omega, m.d, m.c):
            if len(col) != n:
                out["errors"].append(f"{topic}: columns of unequal length")
        rows.extend([m.t[k], m.x[k], m.y[k], m.d[k], m.v[k], message.log_time] for k in range(n))
    elif name == "geometry_msgs/msg/PoseStamped":
        p = out["poses"].setdefault(topic, {"count": 0, "frames": []})
        p["count"] += 1
        if m.header.frame_id not in p["frames"]:
            p["frames"].append(m.header.frame_id)
        if ns(m.header.stamp) != message.log_time:
            out["errors"].append(f"{topic}: pose stamped {ns(m.header.stamp)}, logged {message.log_time}")
    elif name == "nav_msgs/msg/Path":
        out["paths"].append(
            {
                "topic": topic,
                "frame": m.header.frame_id,
                "stamp": ns(m.header.stamp),
                "poses": [[p.pose.position.x, p.pose.position.y] for p in m.poses],
            }
        )
    elif name == "nav_msgs/msg/OccupancyGrid":
        data = bytes(v & 0xFF for v in m.data)
        occupied = sum(1 for v in data if 50 <= v <= 100)
        unknown = sum(1 for v in data if v == 0xFF)
        out["maps"][topic] = {
            "frame": m.header.frame_id,
            "width": m.info.width,
            "height": m.info.height,
            "resolution": m.info.resolution,
            "origin": [m.info.origin.position.x, m.info.origin.position.y],
            "cells": len(data),
            "occupied": occupied,
            "unknown": unknown,
            "data": data.hex(),
        }
    elif name == "tf2_msgs/msg/TFMessage":
        for t in m.transforms:
            out["placements"][t.child_frame_id] = {
                "parent": t.header.frame_id,
                "x": t.transform.translation.x,
                "y": t.transform.translation.y,
            }
    else:
        out["errors"].append(f"{topic}: unexpected schema {name!r}")


def png(path, width, height, rows):
    """Writes an RGB PNG from `rows` (lists of (r, g, b) bytes)."""
    raw = b"".join(b"\x00" + bytes(row) for row in rows)

    def chunk(kind, data):
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n")
        f.write(chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)))
        f.write(chunk(b"IDAT", zlib.compress(raw, 9)))
        f.write(chunk(b"IEND", b""))


COLOURS = [(214, 39, 40), (31, 119, 180), (44, 160, 44), (148, 103, 189), (255, 127, 14),
           (23, 190, 207), (227, 119, 194), (140, 86, 75), (188, 189, 34)]


def render(out, path):
    """The maps side by side as /tf_static places them, each run's path over its map."""
    maps = list(out["maps"].values())
    if not maps:
        return
    res = min(m["resolution"] for m in maps)
    # World extents from the grids and their placements.
    boxes = []
    for m in maps:
        place = out["placements"].get(m["frame"], {"x": 0.0, "y": 0.0})
        x0 = place["x"] + m["origin"][0]
        y0 = place["y"] + m["origin"][1]
        boxes.append((x0, y0, x0 + m["width"] * m["resolution"], y0 + m["height"] * m["resolution"]))
    wx0 = min(b[0] for b in boxes)
    wy0 = min(b[1] for b in boxes)
    wx1 = max(b[2] for b in boxes)
    wy1 = max(b[3] for b in boxes)
    w = int((wx1 - wx0) / res) + 1
    h = int((wy1 - wy0) / res) + 1
    img = [[(64, 64, 64)] * w for _ in range(h)]

    def put(x, y, colour, r=0):
        i = int((x - wx0) / res)
        j = h - 1 - int((y - wy0) / res)
        for dj in range(-r, r + 1):
            for di in range(-r, r + 1):
                if 0 <= i + di < w and 0 <= j + dj < h:
                    img[j + dj][i + di] = colour

    for m, (x0, y0, _, _) in zip(maps, boxes):
        data = bytes.fromhex(m["data"])
        for row in range(m["height"]):
            for col in range(m["width"]):
                v = data[row * m["width"] + col]
                colour = (255, 255, 255) if v == 0 else (170, 170, 170) if v == 0xFF else (0, 0, 0)
                i = int((x0 + (col + 0.5) * m["resolution"] - wx0) / res)
                j = h - 1 - int((y0 + (row + 0.5) * m["resolution"] - wy0) / res)
                if 0 <= i < w and 0 <= j < h:
                    img[j][i] = colour
    robots = sorted({p["topic"] for p in out["paths"]})
    for p in out["paths"]:
        place = out["placements"].get(p["frame"], {"x": 0.0, "y": 0.0})
        colour = COLOURS[robots.index(p["topic"]) % len(COLOURS)]
        for x, y in p["poses"]:
            put(place["x"] + x, place["y"] + y, colour, 1)
    png(path, w, h, [[c for px in row for c in px] for row in img])
    out["render"] = {"width": w, "height": h, "resolution": res, "origin": [wx0, wy0]}


def main():
    src, out_json, out_png = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
    files = sorted(src.glob("*.mcap")) if src.is_dir() else [src]
    out = read(files)
    out["files"] = len(files)
    render(out, out_png)
    for m in out["maps"].values():
        del m["data"]
    with open(out_json, "w") as f:
        json.dump(out, f)


if __name__ == "__main__":
    main()
