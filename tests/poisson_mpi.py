"""Run under mpiexec by tests/test_poisson_mpi.py: solve the cases of
CASES.npz (built by the test) over the ranks, write each solution, its
SolveInfo's iterations and residual history (rank 0) to OUT.npz."""

import json
import sys

import numpy as np
from mpi4py import MPI

import fieldray.distributed.multigrid as M
import fieldray.poisson as P

cases_path, out = sys.argv[1:3]
comm = MPI.COMM_WORLD
data = np.load(cases_path)
spec = json.loads(str(data["spec"]))
results, stats = {}, {}
gather_default = M.GATHER_CELLS
for name, case in spec.items():
    dom = P.Domain(data[f"{name}/types"], case["spacing"], case["outside"])
    b = data[f"{name}/b"]
    planes = case.get("planes", {}).get(str(comm.size))
    for pc in case["preconds"]:
        # mg-deep: every multigrid level but the coarsest over the ranks.
        M.GATHER_CELLS = 1 if pc == "mg-deep" else gather_default
        for overlap in (True, False):
            x, info = P.solve(b, dom, precond=pc.split("-deep")[0], rtol=case["rtol"],
                              comm=comm, overlap=overlap, planes=planes, block=case["block"])
            key = f"{name}/{pc}/{'ov' if overlap else 'no'}"
            # Every rank returns the same: compare with rank 0's.
            same = comm.allgather((x.tobytes(), info.iterations, info.true_residual))
            assert all(s == same[0] for s in same), key
            if comm.rank == 0:
                results[key] = x
                results[key + "/residuals"] = info.residuals
                stats[key] = {"iterations": info.iterations, "converged": info.converged,
                              "reason": info.reason, "projected": info.projected}
if comm.rank == 0:
    np.savez(out, **results)
    json.dump(stats, open(out + ".json", "w"))
