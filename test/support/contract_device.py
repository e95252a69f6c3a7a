"""A minimal protocol-v3 device written from docs/hardware.md ("The device protocol (version 3)")
alone.

It deliberately shares no code with ``flexlink_hw`` (no imports from it): its packet layouts,
MACs, session key, state machine and limits are typed in from the contract's tables and rules, so
a test that runs the bridge or the checker against it tests the document, not the emulator. It
has no physics: the encoder count and strain are constants, the torque it "applies" is only
reported and logged.

Run: ``python contract_device.py --key-file K --port 0 [--log FILE] [--period S]
[--stray-at K:JUMP] [--jump-at K:JUMP] [--ready-file PATH] [--bind ADDR] [--allow-host ADDR]``.
It prints ``contract device listening on HOST:PORT`` and, with ``--ready-file``, writes
``{"host", "port", "pid"}`` as JSON to PATH (a temporary file renamed into place), the readiness
a test waits for; these are the contract's flags for host builds, so ``flexlink-device-check
--spawn`` can start it. ``--stray-at K:JUMP`` sends, right after the K-th sample sent, one extra
authenticated sample with that sample's seq + JUMP (mod 2^32); ``--jump-at K:JUMP`` adds JUMP to
every seq from the K-th sample sent on. Log: JSON lines ``{"t", "event": "command", "seq",
"session", "torque", "enabled"}`` for every accepted command, ``{"event": "challenge",
"session"}`` for every hello answered, ``{"event": "drop", "why"}`` for every dropped datagram,
``{"event": "sample", "seq", "applied", "status"}`` for every sample sent.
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

HELLO = struct.Struct("<2sBB16sI")                 # offsets 0..23 of the hello table
CHALLENGE = struct.Struct("<2sBB16sI16sfI")        # offsets 0..47 of the challenge table
COMMAND = struct.Struct("<2sBBIIQfHH")             # offsets 0..27 of the command table
SAMPLE = struct.Struct("<2sBBIIQIfHHIf")           # offsets 0..39 of the sample table
MAC_LEN = 16                                       # "the first 16 bytes of HMAC(k, ...)"
LABEL = b"flexlink v3 session key"
TIMEOUT_S = 0.100                                  # "Command timeout: 100 ms"
TORQUE_LIMIT = 10.0                                # "Torque limit: L = 10 N m"
DRIVE_ENABLED, COMMAND_TIMEOUT, TORQUE_SATURATED = 1 << 0, 1 << 4, 1 << 5


def tag(key, body):
    return hmac.new(key, body, hashlib.sha256).digest()[:MAC_LEN]


def forward(new, last):
    """The command seq rule: (seq - last) mod 2^32 in [1, 2^31 - 1]."""
    return 1 <= (new - last) % 2**32 <= 2**31 - 1


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--key-file", required=True)
    ap.add_argument("--allow-host", "--host", dest="host", default="127.0.0.1")
    ap.add_argument("--bind", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--period", type=float, default=0.01)
    ap.add_argument("--log", default=None)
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
    sock.bind((args.bind, args.port))
    sock.setblocking(False)
    log = open(args.log, "a", buffering=1) if args.log else None
    port = sock.getsockname()[1]
    print(f"contract device listening on {args.bind}:{port}", flush=True)
    if args.ready_file:
        tmp = f"{args.ready_file}.tmp"
        with open(tmp, "w") as f:
            json.dump({"host": args.bind, "port": port, "pid": os.getpid()}, f)
        os.replace(tmp, args.ready_file)

    def write(event, **kw):
        if log:
            log.write(json.dumps({"t": time.monotonic(), "event": event, **kw}) + "\n")

    # Boot: a fresh random boot nonce, handshakes = 0, no pending, no active session, drive off.
    boot_nonce = os.urandom(16)
    t_boot = time.monotonic()
    handshakes = 0
    pending = None          # dict(number, key)
    active = None           # dict(number, key, last, next, port)
    torque, enabled, last_accept, timed_out = 0.0, False, None, False
    sent = 0
    next_t = time.monotonic()
    while not stop:
        while True:                               # every pending datagram
            try:
                data, addr = sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                break
            why = None
            if addr[0] != args.host:
                why = "foreign"
            elif len(data) == HELLO.size + MAC_LEN and data[0:2] == b"FX" and data[2] == 3 and data[3] == 3:
                if not hmac.compare_digest(tag(key, data[:-MAC_LEN]), data[-MAC_LEN:]):
                    why = "unauthenticated"
                else:
                    host_nonce = HELLO.unpack_from(data)[3]
                    handshakes += 1
                    pending = {"number": handshakes, "key": hmac.new(
                        key, LABEL + boot_nonce + struct.pack("<I", handshakes) + host_nonce,
                        hashlib.sha256).digest()}
                    body = CHALLENGE.pack(b"FX", 3, 4, boot_nonce, handshakes, host_nonce,
                                          TORQUE_LIMIT, int(TIMEOUT_S * 1e6))
                    sock.sendto(body + tag(key, body), addr)
                    write("challenge", session=handshakes)
                    continue
            elif len(data) != COMMAND.size + MAC_LEN or data[0:2] != b"FX" or data[2] != 3 or data[3] != 2:
                why = "malformed"
            if why is None:
                number = struct.unpack_from("<I", data, 4)[0]
                session = next((s for s in (active, pending) if s and s["number"] == number), None)
                if session is None:
                    why = "wrong session"
                elif not hmac.compare_digest(tag(session["key"], data[:-MAC_LEN]), data[-MAC_LEN:]):
                    why = "unauthenticated"
                else:
                    _, _, _, _, c_seq, _, c_torque, c_flags, _ = COMMAND.unpack_from(data)
                    last = session.get("last", 0)
                    if not math.isfinite(c_torque):
                        why = "malformed"
                    elif not forward(c_seq, last):
                        why = "replay"
            if why:
                write("drop", why=why)
                continue
            if session is pending:                # the handshake's first command: activate
                active, pending = {**pending, "next": 1}, None
                session = active
            session["last"], session["port"] = c_seq, addr[1]
            enabled = bool(c_flags & 1)
            torque = c_torque if enabled else 0.0
            last_accept = time.monotonic()
            if enabled:
                timed_out = False
            write("command", seq=c_seq, session=number, torque=c_torque, enabled=enabled)
        if active is not None:
            # Order each period: timeout, then enable, then fault (none here), then clamp.
            if last_accept is not None and time.monotonic() - last_accept > TIMEOUT_S:
                timed_out, enabled, torque = True, False, 0.0
            status = COMMAND_TIMEOUT if timed_out else 0
            applied = 0.0
            if enabled:
                status |= DRIVE_ENABLED
                applied = torque
                if abs(applied) > TORQUE_LIMIT:
                    applied = math.copysign(TORQUE_LIMIT, applied)
                    status |= TORQUE_SATURATED
            seq = active["next"]
            active["next"] = (seq + 1) % 2**32
            if jump and sent >= jump[0]:
                seq = (seq + jump[1]) % 2**32

            def sample(s):
                body = SAMPLE.pack(b"FX", 3, 1, active["number"], s,
                                   int((time.monotonic() - t_boot) * 1e6), 1000, 0.0, status, 0,
                                   active["last"], applied)
                return body + tag(active["key"], body)

            try:
                sock.sendto(sample(seq), (args.host, active["port"]))
                sent += 1
                write("sample", seq=seq, applied=applied, status=status)
                if stray and sent == stray[0]:
                    sock.sendto(sample((seq + stray[1]) % 2**32), (args.host, active["port"]))
                    write("stray", seq=(seq + stray[1]) % 2**32)
            except OSError:
                pass
        next_t += args.period
        delay = next_t - time.monotonic()
        if delay > 0:
            select.select([], [], [], delay)
        else:
            next_t = time.monotonic()             # behind: restart the schedule
    if log:
        log.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
