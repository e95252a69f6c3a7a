"""A minimal protocol-v2 device written from docs/hardware.md ("The device protocol") alone.

It deliberately shares no code with ``flexlink_hw`` (no imports from it): its packet layout, MAC
and acceptance rules are typed in from the contract's tables, so a test that runs the bridge or
the checker against it tests the document, not the emulator. It has no physics: the encoder
count and strain are constants, the torque it "applies" is only logged.

Run: ``python contract_device.py --key-file K --port 0 --log FILE [--period S]
[--stray-at K:JUMP] [--jump-at K:JUMP] [--ready-file PATH]``. It prints ``contract device
listening on HOST:PORT`` and, with ``--ready-file``, writes ``{"host", "port", "pid"}`` as JSON to
PATH (a temporary file renamed into place), the readiness a test waits for.
``--stray-at K:JUMP`` sends, right after the K-th sample sent, one extra authenticated sample
with that sample's seq + JUMP (mod 2^32); ``--jump-at K:JUMP`` adds JUMP to every seq from the
K-th sample sent on (a device that really jumped). Log: JSON lines ``{"t", "event": "command", "seq", "session", "torque",
"enabled"}`` for every accepted command, ``{"event": "drop", "why"}`` for every dropped datagram,
``{"event": "sample", "seq", "applied"}`` for every sample sent.
"""
import argparse
import hashlib
import hmac
import json
import math
import os
import select
import signal
import socket
import struct
import sys
import time

SAMPLE = struct.Struct("<2sBBQIQIfHHIf")       # offsets 0..43 of the sample table
COMMAND = struct.Struct("<2sBBQIQfHH")          # offsets 0..31 of the command table
MAC_LEN = 32
TIMEOUT_S = 0.100                               # "Command timeout: 100 ms"
DRIVE_ENABLED, COMMAND_TIMEOUT = 1 << 0, 1 << 4


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--key-file", required=True)
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--period", type=float, default=0.01)
    ap.add_argument("--log", required=True)
    ap.add_argument("--stray-at", default=None)
    ap.add_argument("--jump-at", default=None)
    ap.add_argument("--ready-file", default=None)
    args = ap.parse_args()
    key = bytes.fromhex(open(args.key_file).read().strip())
    stray = tuple(int(v) for v in args.stray_at.split(":")) if args.stray_at else None
    jump = tuple(int(v) for v in args.jump_at.split(":")) if args.jump_at else None
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", args.port))
    sock.setblocking(False)
    log = open(args.log, "a", buffering=1)
    print(f"contract device listening on 127.0.0.1:{sock.getsockname()[1]}", flush=True)
    if args.ready_file:
        tmp = f"{args.ready_file}.tmp"
        with open(tmp, "w") as f:
            json.dump({"host": "127.0.0.1", "port": sock.getsockname()[1], "pid": os.getpid()}, f)
        os.replace(tmp, args.ready_file)

    def write(event, **kw):
        log.write(json.dumps({"t": time.monotonic(), "event": event, **kw}) + "\n")

    session, last_seq, dest = 0, 0, None          # power-up: session 0, last seq 0, no host
    torque, enabled, last_accept = 0.0, False, None
    k, sent, t0 = 0, 0, time.monotonic()
    next_t = t0
    while not stop:
        while True:                               # every pending command
            try:
                data, addr = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                break
            why = None
            if addr[0] != args.host:
                why = "foreign"
            elif len(data) != COMMAND.size + MAC_LEN or data[0:2] != b"FX" or data[2] != 2 or data[3] != 2:
                why = "malformed"
            elif not hmac.compare_digest(hmac.new(key, data[:-MAC_LEN], hashlib.sha256).digest(),
                                         data[-MAC_LEN:]):
                why = "unauthenticated"
            else:
                _, _, _, c_session, c_seq, _, c_torque, c_flags, _ = COMMAND.unpack_from(data)
                if not math.isfinite(c_torque):
                    why = "malformed"
                elif c_session < session:
                    why = "earlier session"
                elif c_session == session and not 1 <= (c_seq - last_seq) % 2**32 < 2**31:
                    why = "replay"
            if why:
                write("drop", why=why)
                continue
            session, last_seq, dest = c_session, c_seq, (args.host, addr[1])
            enabled = bool(c_flags & 1)
            torque = c_torque if enabled else 0.0
            last_accept = time.monotonic()
            write("command", seq=c_seq, session=c_session, torque=c_torque, enabled=enabled)
        status = DRIVE_ENABLED if enabled else 0
        if last_accept is not None and time.monotonic() - last_accept > TIMEOUT_S:
            enabled, torque, status = False, 0.0, COMMAND_TIMEOUT
        k += 1
        seq = (k + (jump[1] if jump and sent >= jump[0] else 0)) % 2**32

        def sample(s):
            body = SAMPLE.pack(b"FX", 2, 1, session, s, int((time.monotonic() - t0) * 1e6),
                               1000, 0.0, status, 0, last_seq, torque)
            return body + hmac.new(key, body, hashlib.sha256).digest()

        if dest is not None:
            try:
                sock.sendto(sample(seq), dest)
                sent += 1
                write("sample", seq=seq, applied=torque)
                if stray and sent == stray[0]:
                    sock.sendto(sample((seq + stray[1]) % 2**32), dest)
                    write("stray", seq=(seq + stray[1]) % 2**32)
            except OSError:
                pass
        next_t += args.period
        delay = next_t - time.monotonic()
        if delay > 0:
            select.select([], [], [], delay)
        else:
            next_t = time.monotonic()             # behind: restart the schedule
    log.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
