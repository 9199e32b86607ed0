"""Run under mpiexec by tests/test_sortfirst_shadows.py: render the shadow
cases of CASES.json with hybrid-partitioned sort-first over the store, write
the images and per-rank statistics (rank 0) to OUT.npz."""

import json
import sys

import numpy as np
from mpi4py import MPI

import fieldray as fr
from fieldray.sortfirst import SortFirst


def light(spec):
    kind, value = spec
    return fr.DirectionalLight(tuple(value)) if kind == "directional" else \
        fr.PointLight(tuple(value))


store, cases_path, out = sys.argv[1:4]
comm = MPI.COMM_WORLD
cases = json.load(open(cases_path))
results, stats = {}, {}
for name, case in cases.items():
    tf = fr.TransferFunction.from_dict(case["tf"])
    options = dict(case["options"], lights=[light(s) for s in case["lights"]])
    sf = SortFirst(store, tf, comm=comm, memory_budget=case.get("budget"),
                   shadows=case.get("shadows", "auto"), **options)
    read_keys = []
    plain_read = sf.store.read

    def counted(*key, _read=plain_read, read_keys=read_keys):
        read_keys.append(tuple(int(k) for k in key))
        return _read(*key)

    sf.store.read = counted
    frames = []
    for i, cam in enumerate(case["cameras"]):
        img = sf.render(fr.Camera(**cam), tuple(case["size"]))
        frames.append({"regions": sf.last.regions, "needed": sf.last.needed_bytes,
                       "resident": sf.last.resident_bytes, "window": sf.last.window_bytes,
                       "hybrid": "light_regions" in sf.last.extra})
        if comm.rank == 0:
            results[f"{name}/{i}"] = img
    everyone = comm.gather({"reads": read_keys}, root=0)
    if comm.rank == 0:
        stats[name] = {"ranks": everyone, "frames": frames}
if comm.rank == 0:
    np.savez(out, **results)
    json.dump(stats, open(out + ".json", "w"))
