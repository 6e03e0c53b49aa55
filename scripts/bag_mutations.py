"""Hostile bags through the commands that read them: a valid bag of a synthetic sequence
(written by Foxglove's Python packages, tests/fixtures/mcap/bag.py), mutated N times as a
corrupt disk or a hostile writer would (truncations, random byte flips, and the 8-byte
record lengths and 4-byte string lengths overwritten with large values), each mutation
run through `data inspect`, `convert --from mcap` and, given a run, `infer --format mcap`,
every one under an address-space limit. Prints each exit code's count per command and
fails unless every run exited 0 (read) or 1 (refused in words): no abort, no panic.

  .venv/bin/python scripts/bag_mutations.py --work /tmp/bags [--count 60] [--run RUN]
"""
import argparse
import collections
import os
import random
import resource
import shutil
import struct
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "radarmoseve")


def records(bag):
    """(offset, opcode, body length) of each top-level record."""
    at, out = 8, []
    while at + 9 <= len(bag):
        op, n = bag[at], struct.unpack_from("<Q", bag, at + 1)[0]
        out.append((at, op, n))
        at += 9 + n
    return out


def mutate(valid, rng):
    b = bytearray(valid)
    recs = records(valid)
    kind = rng.randrange(4)
    if kind == 0:
        return bytes(b[: rng.randrange(len(b))]), "truncated"
    if kind == 1:
        for _ in range(rng.randrange(1, 9)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        return bytes(b), "bytes flipped"
    at, op, n = rng.choice(recs)
    big = rng.choice([2**64 - 1, 17961439000043280, 2**40, len(b) * 1000, n + 1])
    if kind == 2:
        struct.pack_into("<Q", b, at + 1, big)
        return bytes(b), "an 8-byte record length"
    # A 4-byte length: the first string of a record (a schema's or channel's name follows
    # its 2-byte id; a chunk's codec follows 28 bytes of sizes and times).
    off = at + 9 + (28 if op == 0x06 else 2 if op in (0x03, 0x04) else 0)
    struct.pack_into("<I", b, off, min(big, 2**32 - 1))
    return bytes(b), "a 4-byte string length"


def limited(gib):
    def apply():
        limit = gib << 30
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    return apply


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--work", required=True, help="a new folder for the bags and outputs")
    p.add_argument("--count", type=int, default=60)
    p.add_argument("--frames", type=int, default=400)
    p.add_argument("--seed", type=int, default=11)
    p.add_argument("--limit-gib", type=int, default=3)
    p.add_argument("--run", help="a run folder, for infer --format mcap")
    a = p.parse_args()
    os.makedirs(a.work)
    data, valid_path = os.path.join(a.work, "data"), os.path.join(a.work, "valid.mcap")
    subprocess.run([BIN, "synth", "--frames", str(a.frames), "--seed", "5", "--out", data], check=True,
                   stdout=subprocess.DEVNULL)
    subprocess.run([sys.executable, os.path.join(ROOT, "tests/fixtures/mcap/bag.py"), "write", data, valid_path],
                   check=True)
    valid = open(valid_path, "rb").read()
    rng = random.Random(a.seed)
    codes = collections.defaultdict(collections.Counter)
    bad = []
    for i in range(a.count):
        bag, what = mutate(valid, rng)
        path = os.path.join(a.work, f"m{i:03d}.mcap")
        open(path, "wb").write(bag)
        commands = {"data inspect": ["data", "inspect", path],
                    "convert": ["convert", "--from", "mcap", path, "--to", os.path.join(a.work, f"c{i:03d}")]}
        if a.run:
            commands["infer"] = ["infer", "--run", a.run, "--data", path, "--format", "mcap", "--out",
                                 os.path.join(a.work, f"i{i:03d}")]
        for name, args in commands.items():
            r = subprocess.run([BIN] + args, capture_output=True, text=True, preexec_fn=limited(a.limit_gib))
            codes[name][r.returncode] += 1
            if r.returncode not in (0, 1):
                bad.append((i, what, name, r.returncode, r.stderr.strip().splitlines()[-1:]))
        for out in ("c", "i"):
            shutil.rmtree(os.path.join(a.work, f"{out}{i:03d}"), ignore_errors=True)
    for name, counter in codes.items():
        print(f"{name}: " + ", ".join(f"exit {c}: {n}" for c, n in sorted(counter.items())))
    for b in bad:
        print("NOT 0 OR 1:", *b)
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
