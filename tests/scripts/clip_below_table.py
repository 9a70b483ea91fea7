#!/usr/bin/env python3
"""An external stage for robocal (protocol robocal-external/1, docs/external-stages.md).

Reads the scan's point cloud as an Arrow IPC stream on stdin and writes the points it keeps
to stdout: here, those at least MIN_Z_MM above the table (base z), given as the first
argument. It is what a user's own filter looks like; the acceptance tests run it.
"""
import sys

import pyarrow as pa
import pyarrow.compute as pc


def main() -> int:
    min_z_mm = float(sys.argv[1])
    table = pa.ipc.open_stream(sys.stdin.buffer).read_all()
    meta = table.schema.metadata or {}
    if meta.get(b"robocal.protocol") != b"robocal-external/1":
        print("not a robocal-external/1 stream", file=sys.stderr)
        return 2
    kept = table.filter(pc.greater_equal(table["z_mm"], min_z_mm))
    kept = kept.select(["frame", "point", "x_mm", "y_mm", "z_mm"])
    with pa.ipc.new_stream(sys.stdout.buffer, kept.schema) as w:
        w.write_table(kept)
    print(f"kept {kept.num_rows} of {table.num_rows} points", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
