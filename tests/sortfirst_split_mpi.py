"""Run under ``mpiexec -n N``: every rank checks that split_distributed,
from the SAT of its own region only, gives the regions of the serial split
of the whole cost image, for a previous partition from another frame and for
the first frame (rank 0 holds everything). Prints one line per rank; exits
non-zero on any mismatch."""

import sys

import numpy as np
from mpi4py import MPI

from fieldray.sortfirst import split, split_distributed, summed_area

comm = MPI.COMM_WORLD
rank, n = comm.Get_rank(), comm.Get_size()
ok = True
for seed in range(4):
    rng = np.random.default_rng(seed)  # the same images on every rank
    h, w = rng.integers(n + 3, 40, 2)
    cost = rng.gamma(0.7, 3.0, (h, w)) * (rng.random((h, w)) < 0.7)
    previous = rng.gamma(1.0, 1.0, (h, w))
    for before in (split(previous, n), [(0, 0, w, h)] + [(0, 0, 0, 0)] * (n - 1)):
        x0, y0, x1, y1 = before[rank]
        regions, sent = split_distributed(comm, before[rank],
                                          summed_area(cost[y0:y1, x0:x1]), (h, w), n)
        expected = split(cost, n)
        if regions != expected:
            ok = False
            print(f"rank {rank} seed {seed}: {regions} != {expected}", flush=True)
        # Only a column and a few rows of the SAT travel, not the image.
        if sent > 8 * (h + (len(regions) + 1) * w) + 32:
            ok = False
            print(f"rank {rank} seed {seed}: sent {sent} bytes", flush=True)
ok = comm.allreduce(ok, op=MPI.LAND)
print(f"rank {rank}/{n}: {'OK' if ok else 'FAIL'}", flush=True)
sys.exit(0 if ok else 1)
