"""The host's per-period cost of UDP protocol v3 against protocol v2, measured in the same run
(the baseline is v2's own codec, ``flexlink_hw/udp_protocol.py`` as of commit 940645b, loaded
from git: its layouts and its full 32-byte HMAC-SHA256 from cached inner/outer SHA-256 states).

Per period the host decodes and authenticates one sample and encodes and signs one command
(about two commands per sample in the bridge: the tick's and the answer's; both are shown). For
v3 that is :func:`flexlink_hw.udp_protocol.decode_sample` under the session key, the window
checks of :class:`flexlink_hw.udp_driver.UdpDriver` on it, and
:func:`~flexlink_hw.udp_protocol.encode_command`. ``--runs`` batches of ``--packets`` periods,
v2 and v3 interleaved so load hits both alike; prints the median and p99 per period [us] and
the ratio v3 / v2. It does not pass or fail: compare the numbers with the period (1 ms at 1 kHz).

    .venv/bin/python bench/bench_udp_protocol.py --runs 200 --packets 500 [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import types

import numpy as np

from flexlink_hw import udp_protocol as proto
from flexlink_hw.udp_driver import HostSession, UdpConfig, UdpDriver

#: The last commit with protocol v2's codec: the baseline is that code itself, loaded from git.
V2_COMMIT = "940645b"


def load_v2_codec():
    """``flexlink_hw/udp_protocol.py`` as of :data:`V2_COMMIT`, as a module (needs the git
    history of the clone)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        source = subprocess.run(["git", "show", f"{V2_COMMIT}:flexlink_hw/udp_protocol.py"],
                                cwd=root, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        raise SystemExit(f"bench_udp_protocol: cannot read protocol v2's codec from git commit "
                         f"{V2_COMMIT} ({exc}); run it in a clone with its history") from None
    module = types.ModuleType("udp_protocol_v2")
    sys.modules[module.__name__] = module          # dataclasses look their module up there
    exec(compile(source, f"{V2_COMMIT}:flexlink_hw/udp_protocol.py", "exec"), module.__dict__)
    return module


def v2_period(v2, key: bytes, sample: bytes, seq: int, commands: int) -> None:
    """What the v2 host did per period: decode the sample, its window (the seq against the last
    one), and sign the command(s)."""
    packet = v2.decode_sample(sample, key)
    if not 0 < v2.seq_delta(packet.seq, packet.seq - 1) <= 256:
        raise RuntimeError("window")
    for _ in range(commands):
        v2.encode_command(v2.CommandPacket(seq, 0, 0.5, 1, 1), key)


def v3_setup(key: bytes):
    """A driver holding a session (its windows are part of the per-sample work), and the
    session key."""
    driver = UdpDriver(UdpConfig(key=key))
    sk = proto.session_key(key, os.urandom(16), 1, os.urandom(16))
    driver.session = HostSession(1, sk, b"", 10.0, 100000)
    driver._cmd_seq = 100          # commands sent: the sample's acknowledgement is within them
    return driver, sk


def v3_period(driver: UdpDriver, sk: bytes, sample: bytes, seq: int, commands: int) -> None:
    packet = proto.decode_sample(sample, sk)
    # Each sample is the next one (every window check runs and passes).
    driver._last_seq, driver._last_time_us = packet.seq - 1, packet.device_time_us - 1000
    if not driver._in_window(packet):
        raise RuntimeError("window")
    for _ in range(commands):
        proto.encode_command(proto.CommandPacket(seq, 0, 0.5, 1, 1), sk)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--packets", type=int, default=500)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.runs < 1 or args.packets < 1:
        ap.error("--runs and --packets must be >= 1")
    key = os.urandom(32)
    v2 = load_v2_codec()
    v2_sample = v2.encode_sample(v2.SamplePacket(5, 5000, 7, 0.25, 1, 3, 0.5, 1), key)
    driver, sk = v3_setup(key)
    v3_sample = proto.encode_sample(proto.SamplePacket(5, 5000, 7, 0.25, 1, 0, 0.5, 1), sk)
    cases = {f"{name}_{n}cmd": [] for n in (1, 2) for name in ("v2", "v3")}
    for _ in range(args.runs):          # interleaved, so load changes hit both alike
        for n in (1, 2):
            t = time.perf_counter_ns()
            for k in range(args.packets):
                v2_period(v2, key, v2_sample, k, n)
            cases[f"v2_{n}cmd"].append((time.perf_counter_ns() - t) / args.packets / 1e3)
            t = time.perf_counter_ns()
            for k in range(args.packets):
                v3_period(driver, sk, v3_sample, k, n)
            cases[f"v3_{n}cmd"].append((time.perf_counter_ns() - t) / args.packets / 1e3)
    out = {"load": os.getloadavg()[0], "runs": args.runs, "packets": args.packets}
    for name, values in cases.items():
        out[f"{name}_p50_us"] = float(np.median(values))
        out[f"{name}_p99_us"] = float(np.percentile(values, 99))
    for n in (1, 2):
        out[f"ratio_{n}cmd_p50"] = out[f"v3_{n}cmd_p50_us"] / out[f"v2_{n}cmd_p50_us"]
    if args.json:
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}))
    else:
        print(f"load {out['load']:.2f}; {args.runs} runs x {args.packets} periods "
              f"(decode one sample + encode 1 or 2 commands)")
        for name in cases:
            print(f"  {name:8s} p50 {out[f'{name}_p50_us']:.2f} us  p99 {out[f'{name}_p99_us']:.2f} us")
        for n in (1, 2):
            print(f"  v3 / v2 (p50), {n} command(s): {out[f'ratio_{n}cmd_p50']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
