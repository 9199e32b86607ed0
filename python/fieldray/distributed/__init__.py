"""Solvers over MPI ranks (thesis Sections 7.6 and 8.5): a z-slab
decomposition with ghost planes (:mod:`.slabs`) and the preconditioned
conjugate-gradient Poisson solver on it (:mod:`.poisson`), used through
``fieldray.poisson.solve(..., comm=MPI.COMM_WORLD)`` or, for domains larger
than one rank's memory, :func:`solve_slabs`; the tomographic projector over
slabs (:mod:`.tomo`), used through ``fieldray.tomo.reconstruct(..., comm=)``."""

from .poisson import solve_slabs
from .slabs import Slabs

__all__ = ["Slabs", "solve_slabs"]
