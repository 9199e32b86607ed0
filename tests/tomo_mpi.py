"""Run under mpiexec by tests/test_tomo_mpi.py: the distributed projector
and reconstructions of CASES.npz (built by the test); rank 0 writes OUT.npz."""

import json
import sys

import numpy as np
from mpi4py import MPI

import fieldray.tomo as T
from fieldray.distributed.tomo import DistributedOperator

cases_path, out = sys.argv[1:3]
comm = MPI.COMM_WORLD
data = np.load(cases_path)
spec = json.loads(str(data["spec"]))
results = {}
for name, case in spec.items():
    views = [tuple(map(tuple, v)) for v in data[f"{name}/views"]]
    P = T.Projector(tuple(case["shape"]), views, tuple(case["image"]))
    b = data[f"{name}/b"]
    vol = data[f"{name}/volume"]
    channels = vol.shape[-1] if vol.ndim == 4 else None
    op = DistributedOperator(P, comm, channels)
    fx = op.images_out(op.forward(op.volume_in(vol)))
    ab = op.volume_out(op.adjoint(op.images_in(b)))
    # Adjointness across ranks: <A x, y> = <x, A^T y> with sums over the ranks.
    y = data[f"{name}/y"]
    lhs = float(np.dot(fx.ravel().astype(np.float64), y.ravel()))
    aty = op.adjoint(op.images_in(y))
    rhs = op.dot(op.volume_in(vol), aty)
    x, info = T.reconstruct(b, P, comm=comm, **case["options"])
    residual = np.asarray([i.residual for i in info]).T if channels else np.asarray(info.residual)
    same = comm.allgather((x.tobytes(), residual.tobytes()))
    assert all(s == same[0] for s in same), name
    if comm.rank == 0:
        results[f"{name}/forward"] = fx
        results[f"{name}/adjoint"] = ab
        results[f"{name}/x"] = x
        results[f"{name}/residual"] = residual
        results[f"{name}/adjointness"] = np.array([lhs, rhs])
if comm.rank == 0:
    np.savez(out, **results)
    json.dump({}, open(out + ".json", "w"))
