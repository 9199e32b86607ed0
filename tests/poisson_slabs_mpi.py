"""Run under mpiexec by tests/test_poisson_mpi.py: the slab-local form from a
Zarr cell-type volume and from callbacks; each rank reads only its planes
and two beyond each side (the multigrid: its coarse levels' cell types from
the planes under its own). Rank 0 writes the gathered solution to OUT.npz."""

import json
import sys

import numpy as np
import zarr
from mpi4py import MPI

from fieldray.distributed import solve_slabs

store, out = sys.argv[1:3]
comm = MPI.COMM_WORLD
group = zarr.open_group(store, mode="r")
types, b = group["types"], group["b"]
results, stats = {}, {}
for source in ("zarr", "callback", "mg"):  # mg: from callbacks, the multigrid
    reads = []

    def planes(z0, z1, arr=None, reads=reads):
        reads.append((z0, z1))
        return arr[z0:z1]

    if source == "zarr":
        args = (types, b)
        kw = {}
    else:
        args = (lambda z0, z1: planes(z0, z1, arr=types), lambda z0, z1: planes(z0, z1, arr=b))
        kw = {"shape": types.shape}
    x, info, (z0, z1) = solve_slabs(*args, comm, spacing=(1.0, 0.8, 1.2), outside="air",
                                    precond="mg" if source == "mg" else "ip", rtol=1e-12, **kw)
    parts = comm.gather(x, root=0)
    spans = comm.gather((z0, z1, reads), root=0)
    if comm.rank == 0:
        results[source] = np.concatenate(parts, axis=0)
        stats[source] = {"iterations": info.iterations, "converged": info.converged,
                         "spans": spans}
if comm.rank == 0:
    np.savez(out, **results)
    json.dump(stats, open(out + ".json", "w"))
