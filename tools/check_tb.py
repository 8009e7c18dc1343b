#!/usr/bin/env python3
"""Reads TensorBoard event files the way TensorBoard does and checks them.

usage: check_tb.py PATH [--expect EXPECT.json] [--json]

PATH is an event file or a run directory (all its *tfevents* files, in name order, as
TensorBoard reads them). For each file it

  1. checks the TFRecord framing itself (u64 length, masked CRC-32C of the length, data,
     masked CRC-32C of the data), independently of TensorBoard's reader;
  2. parses every record as a tensorflow.Event (tensorboard.compat.proto.event_pb2) and checks
     that the first one is {file_version: "brain.Event:2"};

then loads PATH with tensorboard's EventAccumulator (the loader behind the TensorBoard UI,
including its purge of events orphaned by a restart) and prints each scalar tag with its
number of points and its last value.

--json         print {"files": [{"path", "records", "scalars"}], "scalars": {tag: [[step, f32 bits], ...]}}
               instead of the summary.
--expect FILE  FILE is JSON {tag: [[step, f32 bits], ...]}; exit 1 unless the accumulated scalars
               are exactly these (same tags, same steps in order, same float32 bits; NaN matches
               any NaN).

Needs the reference venv: tools/setup.sh --venv installs tensorboard into .deps/venv.
"""
import argparse
import json
import math
import os
import struct
import sys

try:
    from tensorboard.backend.event_processing import event_accumulator
    from tensorboard.compat.proto import event_pb2
except ImportError as e:  # pragma: no cover
    sys.exit(f"check_tb.py: cannot import tensorboard ({e}); run tools/setup.sh --venv and use .deps/venv/bin/python")


def _crc32c_table():
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x82F63B78 if c & 1 else c >> 1
        table.append(c)
    return table


_TABLE = _crc32c_table()


def crc32c(data: bytes) -> int:
    crc = 0xFFFFFFFF
    for b in data:
        crc = _TABLE[(crc ^ b) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


def masked_crc32c(data: bytes) -> int:
    c = crc32c(data)
    return (((c >> 15) | (c << 17)) + 0xA282EAD8) & 0xFFFFFFFF


assert crc32c(b"123456789") == 0xE3069283


def read_records(path):
    with open(path, "rb") as f:
        buf = f.read()
    pos, out = 0, []
    while pos < len(buf):
        if len(buf) - pos < 12:
            raise ValueError(f"{path}: record {len(out)} at byte {pos}: truncated header")
        header = buf[pos : pos + 8]
        (length,) = struct.unpack("<Q", header)
        (hcrc,) = struct.unpack("<I", buf[pos + 8 : pos + 12])
        if hcrc != masked_crc32c(header):
            raise ValueError(f"{path}: record {len(out)} at byte {pos}: length CRC mismatch")
        end = pos + 12 + length + 4
        if end > len(buf):
            raise ValueError(f"{path}: record {len(out)} at byte {pos}: truncated data")
        data = buf[pos + 12 : pos + 12 + length]
        (dcrc,) = struct.unpack("<I", buf[end - 4 : end])
        if dcrc != masked_crc32c(data):
            raise ValueError(f"{path}: record {len(out)} at byte {pos}: data CRC mismatch")
        out.append(data)
        pos = end
    return out


def f32_bits(v: float) -> int:
    return struct.unpack("<I", struct.pack("<f", v))[0]


def bits_is_nan(b: int) -> bool:
    return (b & 0x7F800000) == 0x7F800000 and (b & 0x007FFFFF) != 0


def event_files(path):
    if os.path.isfile(path):
        return [path]
    names = sorted(n for n in os.listdir(path) if "tfevents" in n)
    return [os.path.join(path, n) for n in names]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("path")
    ap.add_argument("--expect")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    files = event_files(args.path)
    if not files:
        sys.exit(f"check_tb.py: no event files in {args.path}")
    file_info = []
    for fp in files:
        try:
            recs = read_records(fp)
        except ValueError as e:
            sys.exit(f"check_tb.py: {e}")
        if not recs:
            sys.exit(f"check_tb.py: {fp}: empty event file")
        events = [event_pb2.Event.FromString(r) for r in recs]
        if events[0].file_version != "brain.Event:2":
            sys.exit(f"check_tb.py: {fp}: first event has file_version {events[0].file_version!r}, expected 'brain.Event:2'")
        n_scalars = sum(
            1 for e in events if e.HasField("summary") for v in e.summary.value if v.HasField("simple_value")
        )
        file_info.append({"path": fp, "records": len(recs), "scalars": n_scalars})

    acc = event_accumulator.EventAccumulator(args.path, size_guidance={event_accumulator.SCALARS: 0})
    acc.Reload()
    scalars = {}
    for tag in sorted(acc.Tags()["scalars"]):
        scalars[tag] = [[e.step, f32_bits(e.value)] for e in acc.Scalars(tag)]

    if args.json:
        json.dump({"files": file_info, "scalars": scalars}, sys.stdout)
        print()
    else:
        for fi in file_info:
            print(f"{fi['path']}: {fi['records']} records, {fi['scalars']} scalars")
        for tag, pts in scalars.items():
            last = struct.unpack("<f", struct.pack("<I", pts[-1][1]))[0]
            print(f"  {tag}: {len(pts)} points, steps {pts[0][0]}..{pts[-1][0]}, last {last!r}")

    if args.expect:
        with open(args.expect) as f:
            want = json.load(f)
        if sorted(want) != sorted(scalars):
            sys.exit(f"check_tb.py: tags differ: expected {sorted(want)}, got {sorted(scalars)}")
        for tag in sorted(want):
            w, g = want[tag], scalars[tag]
            if len(w) != len(g):
                sys.exit(f"check_tb.py: {tag}: expected {len(w)} points, got {len(g)} (steps {[p[0] for p in g]})")
            for i, ((ws, wb), (gs, gb)) in enumerate(zip(w, g)):
                same = wb == gb or (bits_is_nan(wb) and bits_is_nan(gb))
                if ws != gs or not same:
                    sys.exit(
                        f"check_tb.py: {tag}[{i}]: expected step {ws} bits {wb:#010x}, got step {gs} bits {gb:#010x}"
                    )
        n = sum(len(v) for v in want.values())
        print(f"check_tb.py: OK, {len(want)} tags, {n} points match", file=sys.stderr)


if __name__ == "__main__":
    main()
