#!/usr/bin/env python3
"""Independent check of a clampd MCAP recording with python `mcap` and `jsonschema` (PyPI).

Usage: mcap_independent_reader.py FILE.mcap EXPECT_JSON
EXPECT_JSON: {"row": N, "rows": R, "<column>": value, ...} for columns q_left_j6,
wrench_left_raw_tz and squeeze of row N. Every message of row N and the first of every other
channel is validated against its channel's JSON schema (draft 2020-12). Exits non-zero (with the
reason) on any mismatch, and when python `mcap` or `jsonschema` is not installed: the test that
runs this must fail, not skip.
"""
import json
import sys

from jsonschema import Draft202012Validator
from mcap.reader import make_reader

CHANNELS = {
    "/joint_states": "clampd.JointState",
    "/wrench/left": "clampd.WrenchStamped",
    "/wrench/left/raw": "clampd.WrenchStamped",
    "/wrench/right": "clampd.WrenchStamped",
    "/wrench/right/raw": "clampd.WrenchStamped",
    "/joints": "clampd.Joints",
    "/clamp": "clampd.Clamp",
    "/ground_truth": "clampd.GroundTruth",
    "/events": "foxglove.Log",
    "/telemetry/dropped": "clampd.Dropped",
}


def fail(msg):
    print("FAIL:", msg)
    sys.exit(1)


def main():
    path, expect = sys.argv[1], json.loads(sys.argv[2])
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            fail("no summary section")
        topics = {c.topic: c for c in summary.channels.values()}
        for topic, schema_name in CHANNELS.items():
            ch = topics.get(topic)
            if ch is None:
                fail(f"no channel {topic}; have {sorted(topics)}")
            schema = summary.schemas[ch.schema_id]
            if schema.name != schema_name or schema.encoding != "jsonschema":
                fail(f"{topic}: schema {schema.name}/{schema.encoding}")
            if ch.message_encoding != "json":
                fail(f"{topic}: message encoding {ch.message_encoding}")
            json.loads(schema.data)  # the schema is JSON
        chunks = summary.chunk_indexes
        if not chunks or any(c.compression != "lz4" for c in chunks):
            fail("chunks missing or not lz4-compressed")
        metas = {m.name: m.metadata for m in reader.iter_metadata()}
        if metas.get("clampd", {}).get("format") != "clampd-telemetry":
            fail(f"clampd metadata: {metas}")
        if metas.get("clampd_end", {}).get("rows") != str(expect["rows"]):
            fail(f"clampd_end metadata: {metas.get('clampd_end')}")

        validators = {}
        for ch in summary.channels.values():
            js = json.loads(summary.schemas[ch.schema_id].data)
            Draft202012Validator.check_schema(js)
            validators[ch.topic] = Draft202012Validator(js)

        n = expect["row"]
        seen = {}
        counts = {}
        validated = 0
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if counts[channel.topic] == 1 or message.sequence == n:
                errors = list(validators[channel.topic].iter_errors(json.loads(message.data)))
                if errors:
                    fail(f"{channel.topic} message {message.sequence} breaks its schema: {errors[0].message}")
                validated += 1
            if message.sequence == n and channel.topic in ("/joint_states", "/wrench/left/raw", "/clamp"):
                seen[channel.topic] = (message, json.loads(message.data))
        for topic in ("/joint_states", "/joints", "/clamp", "/wrench/left"):
            if counts.get(topic) != expect["rows"]:
                fail(f"{topic}: {counts.get(topic)} messages, want {expect['rows']}")
        msg, js = seen["/joint_states"]
        if msg.log_time != round(n * 0.001 * 1e9) or msg.publish_time != msg.log_time:
            fail(f"log_time {msg.log_time} publish_time {msg.publish_time}")
        if js["name"][5] != "left_j6" or len(js["position"]) != 14:
            fail(f"joint_states shape: {js}")
        if js["position"][5] != expect["q_left_j6"]:
            fail(f"position[5] = {js['position'][5]}, want {expect['q_left_j6']}")
        _, w = seen["/wrench/left/raw"]
        if w["wrench"]["torque"]["z"] != expect["wrench_left_raw_tz"]:
            fail(f"wrench: {w}")
        _, c = seen["/clamp"]
        if c["squeeze"] != expect["squeeze"] or c["t"] != n * 0.001:
            fail(f"clamp: {c}")
    print(f"ok: {validated} messages valid against their JSON schemas")
    print(f"ok: {len(CHANNELS)} channels, {len(chunks)} lz4 chunks, row {n} matches")


if __name__ == "__main__":
    main()
