"""Reads a candump -l log with python-can's CanutilsLogReader and prints one JSON object:
{"python_can": version, "frames": [{"ts": seconds, "id": int, "data": "hex", "channel": str}]}.

Used by tests/tests/views.rs to check that ckbot's recordings are standard candump logs.
"""

import json
import sys

import can


def main() -> None:
    path = sys.argv[1]
    frames = []
    for msg in can.CanutilsLogReader(path):
        frames.append(
            {
                "ts": msg.timestamp,
                "id": msg.arbitration_id,
                "data": bytes(msg.data).hex().upper(),
                "channel": msg.channel,
                "extended": msg.is_extended_id,
            }
        )
    print(json.dumps({"python_can": can.__version__, "frames": frames}))


if __name__ == "__main__":
    main()
