#!/usr/bin/env python3
"""Checks that MCAP recordings open in Foxglove as its layouts expect, with readers that know
nothing of keyest: the `mcap` package, its protobuf decoder (the descriptors come from the
file), and JSON.

    python3 tools/check_foxglove.py [--layout LAYOUT.json ...] RECORDING.mcap ...

- `/robot` (foxglove.SceneUpdate) decodes, has one frame-locked entity per body with boxes,
  cylinders or spheres of positive size, and every entity's frame has a pose on `/tf`
  (foxglove.FrameTransforms) whose parent chain reaches `world`;
- every JSON message's fields are declared by its channel's JSON schema;
- every topic a layout's panels name is in a recording, and every plot path of a layout
  resolves to a number in that topic's messages (a topic in no recording given is an error).

Needs `pip install mcap mcap-protobuf-support`. Exits non-zero naming the first failure.
"""

import argparse
import json
import re
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def fail(msg):
    sys.exit(f"check_foxglove: {msg}")


def read(path):
    """Messages by topic: (schema name, encoding, decoded message) in log-time order."""
    by_topic = {}
    factory, decoders = DecoderFactory(), {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.message_encoding == "json":
                decoded = json.loads(message.data)
                props = json.loads(schema.data)["properties"]
                extra = set(decoded) - set(props)
                if extra:
                    fail(f"{path} {channel.topic}: fields {sorted(extra)} not in schema {schema.name}")
            elif channel.message_encoding == "protobuf":
                if schema.id not in decoders:
                    decoders[schema.id] = factory.decoder_for(channel.message_encoding, schema)
                decoded = decoders[schema.id](message.data)
            else:
                fail(f"{path} {channel.topic}: message encoding {channel.message_encoding}")
            by_topic.setdefault(channel.topic, []).append((schema.name, channel.message_encoding, decoded))
    return by_topic


def check_robot(path, msgs):
    scenes = msgs.get("/robot")
    if not scenes:
        fail(f"{path}: no /robot channel")
    name, encoding, scene = scenes[0]
    if (name, encoding) != ("foxglove.SceneUpdate", "protobuf"):
        fail(f"{path} /robot: {name} as {encoding}, not foxglove.SceneUpdate as protobuf")
    if len(scene.entities) < 2:
        fail(f"{path} /robot: {len(scene.entities)} entities")
    shapes = 0
    for e in scene.entities:
        if not e.frame_locked or e.frame_id != e.id:
            fail(f"{path} /robot: entity {e.id} is not locked to its own frame")
        for prim in list(e.cubes) + list(e.cylinders) + list(e.spheres):
            s = prim.size
            if not (s.x > 0 and s.y > 0 and s.z > 0):
                fail(f"{path} /robot: {e.id} has a shape of size {s}")
            shapes += 1
    tf = msgs.get("/tf")
    if not tf or tf[0][0] != "foxglove.FrameTransforms":
        fail(f"{path}: no /tf of foxglove.FrameTransforms")
    parents = {t.child_frame_id: t.parent_frame_id for t in tf[-1][2].transforms}
    for e in scene.entities:
        frame, hops = e.frame_id, 0
        while frame != "world":
            if frame not in parents or hops > 64:
                fail(f"{path}: frame {e.frame_id} has no pose chain to world on /tf")
            frame, hops = parents[frame], hops + 1
    print(f"{path}: /robot draws {len(scene.entities)} bodies with {shapes} shapes; "
          f"/tf poses them in world ({len(tf)} messages)")


PATH = re.compile(r"^(/[^.\[]+)((?:\.[A-Za-z_][A-Za-z0-9_]*|\[\d+\])*)$")


def resolve(value, rest):
    for part in re.findall(r"\.([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]", rest):
        key, index = part
        if key:
            value = value.get(key) if isinstance(value, dict) else getattr(value, key, None)
        else:
            value = value[int(index)] if isinstance(value, (list, tuple)) and int(index) < len(value) else None
        if value is None:
            return None
    return value


def check_layout(layout_path, topics):
    layout = json.load(open(layout_path))
    checked = 0
    for panel, cfg in layout["configById"].items():
        paths = [p["value"] for p in cfg.get("paths", [])]
        if isinstance(cfg.get("xAxisPath"), dict):
            paths.append(cfg["xAxisPath"]["value"])
        if "topicPath" in cfg:
            paths.append(cfg["topicPath"])
        for topic in cfg.get("topics", {}):
            paths.append(topic)
        for p in paths:
            m = PATH.match(p)
            if not m:
                fail(f"{layout_path} {panel}: path {p!r} is not /topic.field[index]")
            topic, rest = m.groups()
            if topic not in topics:
                fail(f"{layout_path} {panel}: topic {topic} is in no recording given")
            if rest:
                values = [resolve(d, rest) for _, _, d in topics[topic][:50]]
                if not any(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
                    fail(f"{layout_path} {panel}: {p} is not a number in {topic}'s messages")
            checked += 1
    print(f"{layout_path}: {checked} panel paths resolve in the recordings")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--layout", action="append", default=[])
    ap.add_argument("recordings", nargs="+")
    a = ap.parse_args()
    topics = {}
    for path in a.recordings:
        msgs = read(path)
        if "/robot" in msgs:
            check_robot(path, msgs)
        topics.update(msgs)
    for layout in a.layout:
        check_layout(layout, topics)


if __name__ == "__main__":
    main()
