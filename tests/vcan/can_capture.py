"""Independent SocketCAN reader for the vcan tests, run as a SEPARATE process.

    python tests/vcan/can_capture.py --channel vcan0 [--timeout 120]

Opens python-can's ``socketcan`` interface on the channel, prints ``READY`` on a line of its
own once its socket is bound (so the sender knows no frame can be missed), then records every
frame until it receives the end marker (extended ID ``END_ID`` with data ``b"END"``), and
prints one JSON object: ``{"frames": [...], "errors": [...], "ended": bool}``.  Receive errors
(a plain ``OSError`` or a ``can.CanError``; e.g. ENETDOWN when the link goes down) are recorded
and the capture goes on.  Exit code 0 if the end marker arrived, 2 on timeout.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import can

END_ID = 0x1FFFFFFF
END_DATA = b"END"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--timeout", type=float, default=120.0, help="give up after this many s")
    args = ap.parse_args()

    frames: list[dict] = []
    errors: list[dict] = []
    ended = False
    with can.Bus(interface="socketcan", channel=args.channel) as bus:
        print("READY", flush=True)
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline:
            try:
                msg = bus.recv(timeout=0.5)
            except (can.CanError, OSError) as exc:
                errors.append({"t": time.time(), "type": type(exc).__name__, "text": str(exc),
                               "errno": getattr(exc, "error_code", None) or getattr(exc, "errno", None)})
                if len(errors) > 1000:
                    break
                continue
            if msg is None:
                continue
            if msg.is_extended_id and msg.arbitration_id == END_ID and bytes(msg.data) == END_DATA:
                ended = True
                break
            frames.append({"ts": msg.timestamp, "id": msg.arbitration_id, "ext": msg.is_extended_id,
                           "data": bytes(msg.data).hex(), "error_frame": msg.is_error_frame,
                           "remote": msg.is_remote_frame})
    json.dump({"frames": frames, "errors": errors, "ended": ended}, sys.stdout)
    sys.stdout.write("\n")
    return 0 if ended else 2


if __name__ == "__main__":
    sys.exit(main())
