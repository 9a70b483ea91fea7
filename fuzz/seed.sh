#!/usr/bin/env bash
# Seeds the fuzz corpora from the repository's own files, so that the fuzzers start from valid
# input and mutate it: a simulated session (its four text files joined by NUL bytes, and its
# images), and the shipped pipeline configurations. Run from fuzz/.
set -euo pipefail
root=$(cd .. && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
(cd "$root" && cargo run -q -p robocal -- simulate --preset paper --seed 3 --poses 3 --scan-frames 2 --out "$tmp/sim")
session=$(find "$tmp/sim" -name session.yaml -printf '%h\n' | head -1)
mkdir -p corpus/session_reader corpus/image_decode corpus/circles corpus/stripe corpus/config
{
  cat "$session/session.yaml"; printf '\0'
  cat "$session/poses.csv"; printf '\0'
  cat "$session/scan.csv"; printf '\0'
  cat "$session/truth.yaml"
} > corpus/session_reader/simulated
# Images of the target's own size (64 x 48), so that mutations reach the decoders.
python3 - <<'PY'
import struct, zlib
w, h = 64, 48
rows = b"".join(b"\0" + bytes((x * 4 + y) % 256 for x in range(w)) for y in range(h))
def chunk(t, d):
    return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xffffffff)
png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)) \
    + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")
open("corpus/image_decode/grey.png", "wb").write(png)
pixels = b"".join(bytes((x * 4 + y) % 256 for x in range(w) for _ in range(3)) for y in range(h))
bmp = b"BM" + struct.pack("<IHHI", 54 + len(pixels), 0, 0, 54) \
    + struct.pack("<IiiHHIIiiII", 40, w, h, 1, 24, 0, len(pixels), 2835, 2835, 0, 0) + pixels
open("corpus/image_decode/rgb.bmp", "wb").write(bmp)
PY
cp "$root"/configs/*.yaml corpus/config/
echo "corpora seeded from $session"
