"""Run under mpiexec by tests/test_sortfirst_render.py: render the cases of
CASES.json with sort-first over the store, write the images and per-rank
statistics (rank 0) to OUT.npz."""

import json
import sys

import numpy as np
from mpi4py import MPI

import fieldray as fr
from fieldray.sortfirst import SortFirst

store, cases_path, out = sys.argv[1:4]
comm = MPI.COMM_WORLD
cases = json.load(open(cases_path))
results, stats = {}, {}
for name, case in cases.items():
    tf = fr.TransferFunction.from_dict(case["tf"])
    sf = SortFirst(store, tf, comm=comm, memory_budget=case.get("budget"),
                   cache=case.get("cache", "proximity"), **case["options"])
    read_keys = []
    plain_read = sf.store.read

    def counted(*key, _read=plain_read, read_keys=read_keys):
        read_keys.append(tuple(int(k) for k in key))
        return _read(*key)

    sf.store.read = counted
    for i, cam in enumerate(case["cameras"]):
        img = sf.render(fr.Camera(**cam), tuple(case["size"]))
        if comm.rank == 0:
            results[f"{name}/{i}"] = img
    if "then" in case:  # a new transfer function, and options for one frame
        sf.set_transfer_function(fr.TransferFunction.from_dict(case["then"]["tf"]))
        img = sf.render(fr.Camera(**case["cameras"][0]), tuple(case["size"]),
                        **case["then"]["overrides"])
        if comm.rank == 0:
            results[f"{name}/then"] = img
    everyone = comm.gather({"reads": read_keys, "peak": max(sf.last.resident_bytes),
                            "window": max(sf.last.window_bytes),
                            "regions": sf.last.regions}, root=0)
    if comm.rank == 0:
        stats[name] = everyone
if comm.rank == 0:
    np.savez(out, **results)
    json.dump(stats, open(out + ".json", "w"))
