"""The simulated rig behind a pipe: the plant of the C reference device's host port.

``build/firmware/flexlink_device`` (docs/firmware.md) runs the reference device library on the
host and starts this module as its child, ``python -m flexlink_sim.rig_pipe [options]``, with
its standard input and output as pipes. The physics stays here (:class:`SimulatedRig`); the C
side is the device: its hardware reads and writes become one exchange per period. ROS-free.

The exchange (fixed-size little-endian records, no framing beyond their size):

- once, after start-up, this process writes the **hello** (24 bytes): ``4s`` magic ``b"FLRG"``,
  ``u32`` version 1, ``f64`` the drive's torque limit [N m] (the model's ``torque_limit``),
  ``u32`` encoder counts per revolution, ``u32`` 0;
- then per period the device writes a **step** (12 bytes): ``u32`` periods to integrate (>= 1;
  more than 1 after the device fell behind, as the Python emulator integrates every period it
  missed), ``f32`` the torque written [N m], ``u32`` flags (bit 0: drive enabled); and this
  process integrates that many periods with that torque and answers with a **sample**
  (8 bytes): ``u32`` the raw encoder count (the counter of an incremental encoder: 0 at the
  initial position, plus ``--encoder-start``, modulo 2^``--counter-bits``), ``f32`` the
  strain amplifier output [V].

A step with 0 periods, the end of the input or a closed output (the device process is gone,
e.g. killed: a power cut) ends the process (exit 0).

Like ``udp_emulator``, the link is held at its initial angle (the torque
:meth:`SimulatedRig.reset` applies) until the device first enables the drive, and the model is
integrated one period ahead of the device's clock: the sample a step returns is the state at the
end of the period the torque is applied over, so the command answering a sample affects the
next sample (the simulator's one-sample delay).
"""
from __future__ import annotations

import argparse
import math
import os
import struct
import sys

__all__ = ["main", "build_parser", "HELLO", "STEP", "SAMPLE", "MAGIC", "VERSION"]

MAGIC = b"FLRG"
VERSION = 1
HELLO = struct.Struct("<4sIdII")
STEP = struct.Struct("<IfI")
SAMPLE = struct.Struct("<If")
FLAG_ENABLED = 1
#: Largest catch-up of one step [periods]: the C side restarts its schedule after a 1 s stall
#: (as the emulator does); a bigger request is a protocol error.
MAX_STEPS = 100_000


def add_rig_arguments(ap: argparse.ArgumentParser) -> None:
    """The simulated rig's options, shared by every program that runs one behind a device
    (this pipe for the C device, and ``udp_emulator``), so both take the same flags."""
    ap.add_argument("--period", type=float, default=1e-3, help="sample period [s]")
    ap.add_argument("--params", default=None, help="link parameter YAML (default: Table I)")
    ap.add_argument("--initial-position", type=float, default=0.0, help="hub angle at rest [rad]")
    ap.add_argument("--seed", type=int, default=0, help="sensor noise seed")
    ap.add_argument("--no-sensor-noise", action="store_true", help="strain noise off")
    ap.add_argument("--counter-bits", type=int, default=32, help="encoder counter width")
    ap.add_argument("--encoder-start", type=int, default=0,
                    help="counter value at the initial position (to exercise wrap-around)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m flexlink_sim.rig_pipe",
                                 description=__doc__.split("\n\n")[0])
    add_rig_arguments(ap)
    return ap


def _read_exact(stream, n: int) -> bytes | None:
    data = b""
    while len(data) < n:
        chunk = stream.read(n - len(data))
        if not chunk:
            return None
        data += chunk
    return data


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if not (math.isfinite(args.period) and 1e-4 <= args.period <= 0.1):
        print(f"rig_pipe: --period must be in [1e-4, 0.1] s, got {args.period}", file=sys.stderr)
        return 2
    if not 8 <= args.counter_bits <= 32:
        print(f"rig_pipe: --counter-bits must be in [8, 32], got {args.counter_bits}",
              file=sys.stderr)
        return 2
    from flexlink_plant.realtime import apply_realtime, request_from_environment
    from flexlink_model import FlexibleLinkModel, link_parameters
    from . import RigConfig, SimulatedRig
    # The device's plant paces the loop with it: the same real-time set-up (the environment
    # flexlink-bringup --rt-priority gives the device's process, inherited by this child).
    try:
        for error in apply_realtime(request_from_environment()).errors:
            print(f"rig_pipe: {error}; running as a normal process", file=sys.stderr)
    except ValueError as exc:
        print(f"rig_pipe: {exc}", file=sys.stderr)
        return 2
    params = link_parameters(args.params)
    rig = SimulatedRig(FlexibleLinkModel(params), RigConfig(
        dt=args.period, seed=args.seed, strain_noise=not args.no_sensor_noise))
    try:
        return _serve(rig, args, sys.stdin.buffer, sys.stdout.buffer, float(params.torque_limit))
    except BrokenPipeError:
        # Python's own flush at exit would report the closed pipe again (its docs' recipe).
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def _serve(rig, args, inp, out, torque_limit: float) -> int:
    """The hello, then one sample per step until the device ends the exchange."""
    count0 = int(rig.reset(args.initial_position).encoder_count)
    hold_torque, holding = rig.applied_torque, True
    counter_mod = 1 << args.counter_bits
    out.write(HELLO.pack(MAGIC, VERSION, torque_limit, rig.encoder.counts_per_rev, 0))
    out.flush()
    while True:
        data = _read_exact(inp, STEP.size)
        if data is None:
            return 0
        periods, torque, flags = STEP.unpack(data)
        if periods == 0:
            return 0
        if periods > MAX_STEPS or not math.isfinite(torque):
            print(f"rig_pipe: bad step ({periods} periods, torque {torque})", file=sys.stderr)
            return 1
        holding = holding and not flags & FLAG_ENABLED
        applied = hold_torque if holding else float(torque)
        for _ in range(periods):
            sample = rig.step(applied)
        out.write(SAMPLE.pack((int(sample.encoder_count) - count0 + args.encoder_start) % counter_mod,
                              float(sample.strain_volts)))
        out.flush()


if __name__ == "__main__":
    raise SystemExit(main())
