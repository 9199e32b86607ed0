"""Run under mpiexec by tests/test_sortlast.py: render the cases of
CASES.json with sort-last (each case's compositing schemes) over its store,
write the images (rank 0) to OUT.npz and per-rank statistics to OUT.npz.json.

A case whose compositing scheme refuses this number of ranks records the
refusal's message instead of images."""

import json
import sys

import numpy as np
from mpi4py import MPI

import fieldray as fr
from fieldray.bricks import BrickStore
from fieldray.sortfirst.sortlast import SortLast

cases_path, out = sys.argv[1:3]
comm = MPI.COMM_WORLD
cases = json.load(open(cases_path))
results, stats = {}, {}
for name, case in cases.items():
    tf = fr.TransferFunction.from_dict(case["tf"])
    for compositing in case["compositing"]:
        key = f"{name}/{compositing}"
        store = BrickStore(case["store"])
        read_keys = []
        plain_read = store.read

        def counted(*k, _read=plain_read, read_keys=read_keys):
            read_keys.append(tuple(int(v) for v in k))
            return _read(*k)

        store.read = counted
        try:
            sl = SortLast(store, tf, comm=comm, compositing=compositing, **case["options"])
        except ValueError as e:
            if comm.rank == 0:
                stats[key] = {"refused": str(e)}
            continue
        after_load = len(read_keys)
        frames = []
        for i, cam in enumerate(case["cameras"]):
            img = sl.render(fr.Camera(**cam), tuple(case["size"]))
            if comm.rank == 0:
                results[f"{key}/{i}"] = img
            frames.append({k: getattr(sl.last, k) for k in
                           ("rects", "samples", "render_seconds", "composite_seconds",
                            "bytes_sent", "gather_bytes", "window_bytes")})
        everyone = comm.gather({"reads": read_keys, "reads_after_load": len(read_keys) - after_load,
                                "loaded": sl.loaded}, root=0)
        if comm.rank == 0:
            stats[key] = {"boxes": sl.last.boxes, "ranks": everyone, "frames": frames}
if comm.rank == 0:
    np.savez(out, **results)
    json.dump(stats, open(out + ".json", "w"))
