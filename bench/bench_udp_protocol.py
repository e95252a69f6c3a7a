"""The cost of protocol v2's authentication per packet, against protocol v1's CRC-32 framing
measured in the same run (a baseline written here: the v1 layout with ``zlib.crc32``).

For each codec it times encode + decode of one sample and one command packet (what the host does
per period: decode a sample, encode a command), ``--runs`` batches of ``--packets`` each, and
prints the median and p99 per packet in microseconds and the ratio v2 / v1. It does not pass or
fail: compare the ratio with the period (1 ms at 1 kHz).

    .venv/bin/python bench/bench_udp_protocol.py --runs 200 --packets 500 [--json]
"""
from __future__ import annotations

import argparse
import os
import struct
import time
import zlib

import numpy as np

from flexlink_hw import udp_protocol as proto

_V1_SAMPLE = struct.Struct("<2sBBIQIfHHIf")
_V1_COMMAND = struct.Struct("<2sBBIQfHH")
_CRC = struct.Struct("<I")


def v1_period(seq: int) -> None:
    body = _V1_SAMPLE.pack(b"FX", 1, 1, seq, seq * 1000, 7, 0.25, 1, 0, 3, 0.5)
    data = body + _CRC.pack(zlib.crc32(body))
    if _CRC.unpack_from(data, len(data) - 4)[0] != zlib.crc32(data[:-4]):
        raise RuntimeError("crc")
    _V1_SAMPLE.unpack_from(data)
    body = _V1_COMMAND.pack(b"FX", 1, 2, seq, 0, 0.5, 1, 0)
    zlib.crc32(body)


def v2_period(seq: int, key: bytes, sample: bytes) -> None:
    proto.decode_sample(sample, key)
    proto.encode_command(proto.CommandPacket(seq, 0, 0.5, 1, 1), key)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--packets", type=int, default=500)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    key = os.urandom(32)
    sample = proto.encode_sample(proto.SamplePacket(5, 5000, 7, 0.25, 1, 3, 0.5, 1), key)
    per = {"v1_crc32": [], "v2_hmac": []}
    for _ in range(args.runs):          # interleaved, so load changes hit both alike
        t = time.perf_counter_ns()
        for k in range(args.packets):
            v1_period(k)
        per["v1_crc32"].append((time.perf_counter_ns() - t) / args.packets / 1e3)
        t = time.perf_counter_ns()
        for k in range(args.packets):
            v2_period(k, key, sample)
        per["v2_hmac"].append((time.perf_counter_ns() - t) / args.packets / 1e3)
    out = {"load": os.getloadavg()[0], "runs": args.runs, "packets": args.packets}
    for name, values in per.items():
        out[f"{name}_p50_us"] = float(np.median(values))
        out[f"{name}_p99_us"] = float(np.percentile(values, 99))
    out["ratio_p50"] = out["v2_hmac_p50_us"] / out["v1_crc32_p50_us"]
    if args.json:
        import json
        print(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}))
    else:
        print(f"load {out['load']:.2f}; {args.runs} runs x {args.packets} periods "
              f"(decode one sample + encode one command)")
        for name in per:
            print(f"  {name:9s} p50 {out[f'{name}_p50_us']:.2f} us  p99 {out[f'{name}_p99_us']:.2f} us")
        print(f"  v2 / v1 (p50): {out['ratio_p50']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
