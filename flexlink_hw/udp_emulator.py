"""``udp_emulator``: a device that speaks the flexlink UDP protocol, backed by the simulated rig.

It behaves like the microcontroller of a real rig: it samples the plant (``SimulatedRig``: the
nonlinear model with encoder quantisation, strain noise and torque saturation) at its own fixed
rate on the steady clock, streams one sample packet per period to its configured host, and
applies the latest accepted torque in the next period. It implements the device side of protocol
v3 (docs/hardware.md, "The device protocol (version 3)") with
:class:`flexlink_hw.udp_device.DeviceProtocol`: a fresh boot nonce at every boot, the handshake,
session keys, the command sequence rule, the device-side command timeout, torque clamp and
position limit. SIGHUP reboots it in place (a new boot nonce, no session, drive disabled, the
encoder counter and the device clock start again while the link stays where it is: a
re-zeroing restart); logged as ``{"event": "boot", ...}``.

The plant's time is the wall clock, as a real link's is: when this process is descheduled for a
few periods (a loaded host), it integrates every period it missed with the torque in force (the
drive holds it) and sends only the newest sample, so the samples it could not send on time look
to the host like lost packets (a gap in the sequence numbers), never like a link that slowed
down. Only a stall longer than ``MAX_CATCH_UP_S`` (the machine was suspended) restarts the
schedule, logged as a ``stall`` event. Like firmware should, it has its own command timeout
(``--device-timeout``, the contract's 0.1 s): no accepted command for that long -> zero torque,
drive disabled and ``STATUS_COMMAND_TIMEOUT``; it clamps to its own torque limit (``--torque-limit``,
the contract's 10 N m; ``applied_torque`` in its samples is what it tells the drive), refuses torque
pushing beyond ``--position-limit``, and only accepts commands from, and streams only to,
``--allow-host`` (the configured host; the port is that of the latest accepted command).

Evidence for tests: ``--log FILE`` writes one JSON line per event, with ``t`` the host's
``time.monotonic()`` (CLOCK_MONOTONIC is system-wide, so a test process can compare it with its
own clock)::

    {"event": "command", "t": ..., "seq": 12, "session": 1, "torque": 0.5, "enabled": true,
        "sent": ...}  every accepted command; ``sent`` is the host's steady clock when sent [s]
    {"event": "challenge", "t": ..., "session": 2, "port": ...}  every hello answered
    {"event": "session", "t": ..., "session": 2}  a handshake completed
    {"event": "boot", "t": ..., "boots": 2, "q": 0.17}  a reboot (SIGHUP)
    {"event": "malformed", "t": ..., "reason": "packet has 3 bytes ..."}  every malformed packet
    {"event": "rejected", "t": ..., "why": "unauthenticated"}  also replayed, wrong_session, foreign
    {"event": "step", "t": ..., "k": 100, "q": 0.01, "applied": 0.5, "status": 1}  every
        --log-steps-th step
    {"event": "stall", "t": ..., "k": 100, "behind_s": 2.5}  a stall beyond MAX_CATCH_UP_S
    {"event": "ready", "t": ..., "port": 47000}  /  {"event": "stopped", ...}

Fault injection (deterministic, by sample index k >= 1): ``--drop-every N`` (never send sample
k when k % N == 0), ``--duplicate-every N``, ``--reorder-every N`` (hold sample k back and send
it after k+1), ``--corrupt-every N`` (flip a byte), ``--silence-after S --silence-for D`` (send
nothing for D seconds, keep receiving), SIGUSR1 (start a silence; the next SIGUSR1 ends it; logged
as ``{"event": "silence", "on": ...}``), ``--stop-after S`` (exit after S seconds).

Deliberate defects, to show that ``flexlink-device-check`` catches them (never on a rig):
``--defect NAME``, one rule each (:data:`flexlink_hw.udp_device.DEFECTS`): ``accept-bad-mac``,
``accept-replay``, ``stream-to-sender`` (protocol v2's), ``no-timeout`` (also
``--device-timeout 0``), ``no-clamp``, ``any-address``, ``replay-after-restart`` (the session is
kept in ``--nvram`` across restarts), ``no-restart-detection`` (a constant boot nonce).

It binds to 127.0.0.1 unless ``--bind`` says otherwise; ``--port 0`` picks a free port, which is
printed on stdout as ``udp_emulator listening on HOST:PORT`` (for people), logged in the ``ready``
event and, with ``--ready-file PATH``, written to PATH as JSON (``host``, ``port``, ``pid``) once
the socket is bound: the file a program waits for (:mod:`flexlink_ros.readiness`).
"""
from __future__ import annotations

import argparse
import json
import math
import select
import signal
import socket
import sys
import time

from flexlink_common.ready_file import write_ready_file
from flexlink_plant.realtime import apply_realtime, request_from_environment
from flexlink_sim.rig_pipe import add_rig_arguments

from . import udp_protocol as proto
from .key_file import KeyFileError, load_key
from .udp_device import DEFECTS, DeviceProtocol

__all__ = ["main", "build_parser", "MAX_CATCH_UP_S", "DEFECTS"]

#: Longest stall [s] the emulated plant catches up on; beyond it the schedule restarts (a
#: suspended machine, not a busy one: catching up on it would integrate for seconds in a burst).
MAX_CATCH_UP_S = 1.0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="udp_emulator", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bind", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    ap.add_argument("--port", type=int, default=47000, help="UDP port (0 = any free port)")
    ap.add_argument("--key-file", required=True,
                    help="pre-shared key: 64 hex characters on one line, mode 0600")
    ap.add_argument("--allow-host", "--host", dest="allow_host", default="127.0.0.1",
                    help="the configured host (IPv4): only its commands are accepted and only it "
                         "gets samples")
    add_rig_arguments(ap)
    ap.add_argument("--device-timeout", type=float, default=proto.DEVICE_TIMEOUT_S,
                    help="device-side command timeout [s] (default: the contract's value; "
                         "0 disables it, a deliberate defect)")
    ap.add_argument("--position-limit", type=float, default=proto.DEVICE_POSITION_LIMIT_RAD,
                    help="device-side hub angle limit [rad] (default: the contract's value)")
    ap.add_argument("--defect", action="append", default=[], choices=sorted(DEFECTS),
                    help="deliberate protocol defect, for testing flexlink-device-check: "
                         + "; ".join(f"{k}: {v}" for k, v in DEFECTS.items()))
    ap.add_argument("--nvram", default=None, metavar="PATH",
                    help="where --defect replay-after-restart keeps its session across "
                         "restarts (default: KEY_FILE.nvram)")
    ap.add_argument("--torque-limit", type=float, default=None,
                    help="device torque clamp L [N m] (default: the contract's 10 N m)")
    ap.add_argument("--ready-file", default=None, metavar="PATH",
                    help="once listening, write {\"host\", \"port\", \"pid\"} as JSON to PATH "
                         "(atomically: a reader sees all of it or nothing)")
    ap.add_argument("--mirror", type=int, default=None, metavar="PORT",
                    help="copy every datagram received and sent to 127.0.0.1:PORT (a switch's "
                         "mirror port: what an attacker on the rig network sees; for tests)")
    ap.add_argument("--log", default=None, help="JSON-lines event log (see module doc)")
    ap.add_argument("--log-steps", type=int, default=0,
                    help="log every N-th plant step (0: none)")
    for name in ("drop", "duplicate", "reorder", "corrupt"):
        ap.add_argument(f"--{name}-every", type=int, default=0, metavar="N",
                        help=f"{name} every N-th sample packet (0: never)")
    ap.add_argument("--silence-after", type=float, default=None, metavar="S")
    ap.add_argument("--silence-for", type=float, default=0.0, metavar="D")
    ap.add_argument("--stop-after", type=float, default=None, metavar="S")
    return ap


class _EventLog:
    def __init__(self, path):
        self._f = open(path, "a", buffering=1) if path else None

    def write(self, event: str, **fields):
        if self._f is not None:
            self._f.write(json.dumps({"event": event, "t": time.monotonic(), **fields}) + "\n")

    def close(self):
        if self._f is not None:
            self._f.close()


def _make_rig(args):
    from flexlink_model import FlexibleLinkModel, link_parameters
    from flexlink_sim import RigConfig, SimulatedRig
    params = link_parameters(args.params)
    rig = SimulatedRig(FlexibleLinkModel(params), RigConfig(dt=args.period, seed=args.seed,
                                                            strain_noise=not args.no_sensor_noise))
    return rig, params


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if not (math.isfinite(args.period) and 1e-4 <= args.period <= 0.1):
        print(f"udp_emulator: --period must be in [1e-4, 0.1] s, got {args.period}", file=sys.stderr)
        return 2
    for name in ("drop_every", "duplicate_every", "reorder_every", "corrupt_every"):
        if getattr(args, name) < 0:
            print(f"udp_emulator: --{name.replace('_', '-')} must be >= 0", file=sys.stderr)
            return 2
    try:
        key = load_key(args.key_file)
    except KeyFileError as exc:
        print(f"udp_emulator: {exc}", file=sys.stderr)
        return 2
    if not (math.isfinite(args.device_timeout) and 0.0 <= args.device_timeout <= 10.0):
        print(f"udp_emulator: --device-timeout must be in [0, 10] s, got {args.device_timeout}",
              file=sys.stderr)
        return 2
    defects = set(args.defect)
    # A device keeps its own time: with the loop nodes' real-time set-up (flexlink-bringup
    # --rt-priority sets it for the emulator too), the device pacing the loop gets it as well.
    try:
        request = request_from_environment()
    except ValueError as exc:
        print(f"udp_emulator: {exc}", file=sys.stderr)
        return 2
    for error in apply_realtime(request).errors:
        print(f"udp_emulator: {error}; running as a normal process", file=sys.stderr)
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda s, _f: stop.append(s))
    # SIGUSR1 starts a silence, the next one ends it: a test triggers it once the loop runs,
    # where a silence on the emulator's clock may be over before a slow start-up ends.
    toggles = []
    signal.signal(signal.SIGUSR1, lambda _s, _f: toggles.append(time.monotonic()))
    silenced_by_signal = False

    rig, params = _make_rig(args)
    torque_limit = proto.DEVICE_TORQUE_LIMIT_NM if args.torque_limit is None else args.torque_limit
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((args.bind, args.port))
    except OSError as exc:
        print(f"udp_emulator: cannot bind {args.bind}:{args.port}: {exc}", file=sys.stderr)
        return 2
    sock.setblocking(False)
    host, port = sock.getsockname()
    device = DeviceProtocol(key, args.allow_host, torque_limit,
                            0.0 if args.device_timeout == 0 else args.device_timeout,
                            args.position_limit, frozenset(defects),
                            nvram=args.nvram or f"{args.key_file}.nvram")
    # SIGHUP reboots the device in place: the link stays where it is, the device forgets it.
    mirror = None if args.mirror is None else ("127.0.0.1", args.mirror)
    reboots = []
    signal.signal(signal.SIGHUP, lambda _s, _f: reboots.append(time.monotonic()))
    log = _EventLog(args.log)
    log.write("ready", port=port, host=host)
    print(f"udp_emulator listening on {host}:{port}", flush=True)
    if args.ready_file:
        write_ready_file(args.ready_file, host=host, port=port)

    counter_mod = 1 << args.counter_bits
    sample = rig.reset(args.initial_position)
    # The device's view at its last boot: the counter reads --encoder-start there, its clock 0,
    # and its own angle (for the position limit) is the home angle --initial-position.
    boot_count, boot_t, boot_q = int(sample.encoder_count), sample.t, float(sample.position)
    # Like sim_node, the link starts at rest at the initial angle, held there (by the start-up
    # torque SimulatedRig.reset applies) until the host first enables the drive.
    hold_torque, holding = rig.applied_torque, True
    late_steps = 0   # integrated in a catch-up, not sent
    rejected = {}
    held = None     # a sample packet held back for reordering
    t0 = time.monotonic()
    next_deadline = t0
    k = 0
    try:
        while not stop:
            now = time.monotonic()
            if args.stop_after is not None and now - t0 >= args.stop_after:
                break
            if reboots:
                reboots.clear()
                device.boot()
                boot_count, boot_t, boot_q = int(sample.encoder_count), sample.t, float(sample.position)
                held = None
                log.write("boot", k=k, boots=device.boots, q=boot_q)
            device_time = sample.t - boot_t
            # 1. receive every pending datagram (never block: the plant does not wait).
            while True:
                try:
                    data, addr = sock.recvfrom(2048)
                except (BlockingIOError, InterruptedError):
                    break
                except ConnectionRefusedError:
                    continue   # ICMP from a host that went away
                if mirror is not None:
                    sock.sendto(data, mirror)
                got = device.receive(data, addr, device_time)
                if got.reply is not None:
                    try:
                        sock.sendto(*got.reply)
                    except OSError:
                        pass
                    log.write("challenge", session=device.handshakes, port=addr[1])
                if got.why:
                    rejected[got.why] = rejected.get(got.why, 0) + 1
                    if got.why == "malformed":
                        log.write("malformed", reason=got.reason)
                    else:
                        log.write("rejected", why=got.why)
                    continue
                cmd = got.command
                if cmd is None:
                    continue
                if got.new_session:
                    log.write("session", session=cmd.session)
                holding = holding and not cmd.enabled
                log.write("command", seq=cmd.seq, session=cmd.session, torque=cmd.torque,
                          enabled=cmd.enabled, sent=cmd.host_time_us * 1e-6)
            # 2. the device's rules, then one plant step with the torque in force now.
            q_device = float(sample.position) - boot_q + args.initial_position
            out = device.drive(device_time, q_device)
            applied = hold_torque if holding else out.applied
            # The periods that are due by now (more than one after a stall of this process):
            # the link kept moving under the held torque, so integrate them all.
            due = 1 + max(0, int((time.monotonic() - next_deadline) / args.period))
            if due * args.period > MAX_CATCH_UP_S:
                log.write("stall", k=k, behind_s=(due - 1) * args.period)
                next_deadline, due = time.monotonic(), 1
            for _ in range(due):
                sample = rig.step(applied)
                k += 1
                if args.log_steps and k % args.log_steps == 0:
                    log.write("step", k=k, q=float(sample.position), applied=out.applied,
                              commanded=device.requested, status=out.status)
            late_steps += due - 1
            device.skip_samples(due - 1)
            next_deadline += (due - 1) * args.period
            # 3. stream the sample (with fault injection) to the host of the session.
            packet = device.sample(
                device_time_us=int(round((sample.t - boot_t) * 1e6)),
                encoder_count=(int(sample.encoder_count) - boot_count + args.encoder_start) % counter_mod,
                strain_volts=float(sample.strain_volts), out=out)
            if (len(toggles) % 2 == 1) != silenced_by_signal:
                silenced_by_signal = not silenced_by_signal
                log.write("silence", on=silenced_by_signal, k=k)
            silent = silenced_by_signal or (
                args.silence_after is not None
                and args.silence_after <= now - t0 < args.silence_after + args.silence_for)
            if packet is not None and device.peer is not None and not silent:
                outgoing = _inject(packet, k, args)
                if held is not None:
                    outgoing = outgoing + [held]
                    held = None
                if args.reorder_every and k % args.reorder_every == 0 and outgoing == [packet]:
                    held, outgoing = packet, []
                for data in outgoing:
                    try:
                        sock.sendto(data, device.peer)
                        if mirror is not None:
                            sock.sendto(data, mirror)
                    except OSError:
                        pass   # host gone: keep sampling, like a device would
            # 4. wait for the next period on the steady clock (absolute deadlines).
            next_deadline += args.period
            delay = next_deadline - time.monotonic()
            if delay > 0:
                select.select([], [], [], delay)
    finally:
        log.write("stopped", steps=k, late_steps=late_steps, **rejected)
        log.close()
        sock.close()
    return 0


def _inject(packet: bytes, k: int, args) -> list[bytes]:
    """Apply the drop / duplicate / corrupt faults for sample k."""
    if args.drop_every and k % args.drop_every == 0:
        return []
    if args.corrupt_every and k % args.corrupt_every == 0:
        mid = len(packet) // 2
        return [packet[:mid] + bytes([packet[mid] ^ 0xFF]) + packet[mid + 1:]]
    if args.duplicate_every and k % args.duplicate_every == 0:
        return [packet, packet]
    return [packet]


if __name__ == "__main__":
    raise SystemExit(main())
