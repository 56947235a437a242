"""Reads an MCAP file with the Python `mcap` package (Foxglove's reader) and prints one JSON
object (`read_mcap.py FILE [TOPIC...]`):

    {"mcap": version,
     "profile": str, "library": str,
     "channels": {topic: {"schema": name, "schema_encoding": str, "message_encoding": str,
                          "messages": n}},
     "statistics": {topic: n}, "messages": n,
     "first": {topic: first message as JSON}, "all": {TOPIC: [every message as JSON]},
     "metadata": {name: {key: value}}, "unordered": n, "not_json": n}

`messages` per channel is counted by reading every message (CRCs checked); `statistics` is what
the file's summary says. Used by tests/tests/mcap.rs to check that `ckbot export --mcap` writes
a file other tools read, channel for channel.
"""

import importlib.metadata
import json
import sys

from mcap.reader import make_reader


def main() -> None:
    path = sys.argv[1]
    # Only the topics asked for are kept whole: a run's /log is too long to print.
    kept = {topic: [] for topic in sys.argv[2:]}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        header = reader.get_header()
        summary = reader.get_summary()
        channels = {}
        for ch in summary.channels.values():
            schema = summary.schemas.get(ch.schema_id)
            channels[ch.topic] = {
                "schema": schema.name if schema else None,
                "schema_encoding": schema.encoding if schema else None,
                "schema_is_json": _is_json_object(schema.data) if schema else False,
                "message_encoding": ch.message_encoding,
                "messages": 0,
            }
        statistics = {
            summary.channels[cid].topic: n
            for cid, n in summary.statistics.channel_message_counts.items()
        }
        first = {}
        unordered = 0
        not_json = 0
        last_time = None
        total = 0
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            total += 1
            channels[channel.topic]["messages"] += 1
            if last_time is not None and message.log_time < last_time:
                unordered += 1
            last_time = message.log_time
            try:
                value = json.loads(message.data)
            except ValueError:
                not_json += 1
                continue
            first.setdefault(channel.topic, value)
            if channel.topic in kept:
                kept[channel.topic].append(value)
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    print(
        json.dumps(
            {
                "mcap": importlib.metadata.version("mcap"),
                "profile": header.profile,
                "library": header.library,
                "channels": channels,
                "statistics": statistics,
                "messages": total,
                "first": first,
                "all": kept,
                "metadata": metadata,
                "unordered": unordered,
                "not_json": not_json,
            }
        )
    )


def _is_json_object(data: bytes) -> bool:
    try:
        return isinstance(json.loads(data), dict)
    except ValueError:
        return False


if __name__ == "__main__":
    main()
