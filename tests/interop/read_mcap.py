#!/usr/bin/env python3
"""Reads a causil recording with nothing but the Python `mcap` package (pip install mcap).

Usage: read_mcap.py FILE

Decodes every message as JSON, checks it against its topic's JSON Schema (required fields,
array lengths), checks the counts per topic against the /episode records and the metadata,
and prints a JSON summary. Exits non-zero, naming the problem, if anything does not fit.
"""

import json
import sys
from collections import Counter, defaultdict

from mcap.reader import make_reader

TOPICS = ("/step", "/state", "/episode")


def fail(problem):
    sys.exit(f"read_mcap.py: {problem}")


def check_fields(topic, schema, message, where):
    """Checks the schema's required fields and fixed array lengths on one message."""
    missing = [f for f in schema["required"] if f not in message]
    if missing:
        fail(f"{where}: {topic} message lacks {missing}")
    for name, field in schema["properties"].items():
        value = message[name]
        if field["type"] == "array":
            if not all(isinstance(v, (int, float)) for v in value):
                fail(f"{where}: {topic} field {name} holds a non-number")
            if "minItems" in field and not field["minItems"] <= len(value) <= field["maxItems"]:
                fail(f"{where}: {topic} field {name} has {len(value)} numbers")


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        if "causil" not in metadata:
            fail(f"{path} has no causil metadata")
        info = json.loads(metadata["causil"]["info"])
        if str(info["format_version"]) != metadata["causil"]["format_version"]:
            fail("the flat format_version does not match the info")
        if info["env"] != metadata["causil"]["env"]:
            fail("the flat env does not match the info")

        summary = reader.get_summary()
        schemas = {}
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            if schema.encoding != "jsonschema" or channel.message_encoding != "json":
                fail(f"{channel.topic}: {schema.encoding} / {channel.message_encoding}")
            schemas[channel.topic] = json.loads(schema.data)
        if sorted(schemas) != sorted(TOPICS):
            fail(f"topics are {sorted(schemas)}")

        counts = Counter()
        # Per episode: the step indices seen on /step and /state.
        seen = defaultdict(lambda: {"/step": [], "/state": []})
        closed = {}
        last_episode = -1
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            topic = channel.topic
            where = f"log time {message.log_time}"
            record = json.loads(message.data)
            check_fields(topic, schemas[topic], record, where)
            counts[topic] += 1
            episode = record["episode"]
            # Sorted by log time, episodes come in order.
            if episode < last_episode:
                fail(f"{where}: episode {episode} after episode {last_episode}")
            last_episode = episode
            if topic == "/episode":
                closed[episode] = record
            else:
                seen[episode][topic].append(record["t"])
                if topic == "/state" and len(record["qacc_warmstart"]) != len(record["qvel"]):
                    fail(f"{where}: qacc_warmstart and qvel differ in length")

    if sorted(closed) != list(range(len(closed))) or sorted(seen) != sorted(closed):
        fail(f"episodes with steps {sorted(seen)}, closed {sorted(closed)}")
    for episode, record in closed.items():
        for topic in ("/step", "/state"):
            if sorted(seen[episode][topic]) != list(range(record["steps"])):
                fail(f"episode {episode}: {topic} steps do not match its {record['steps']} steps")
    stats = summary.statistics
    by_channel = {summary.channels[i].topic: n for i, n in stats.channel_message_counts.items()}
    if by_channel != dict(counts):
        fail(f"statistics count {by_channel}, messages {dict(counts)}")

    print(json.dumps({
        "env": info["env"],
        "format_version": info["format_version"],
        "obs_dim": info["obs_dim"],
        "act_dim": info["act_dim"],
        "episodes": len(closed),
        "steps": sum(r["steps"] for r in closed.values()),
        "messages": dict(counts),
        "returns": [closed[e]["return"] for e in sorted(closed)],
    }))


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
