"""Solvers over MPI ranks (thesis Sections 7.6 and 8.5): a z-slab
decomposition with ghost planes (:mod:`.slabs`) and the preconditioned
conjugate-gradient Poisson solver on it (:mod:`.poisson`). Used through
``fieldray.poisson.solve(..., comm=MPI.COMM_WORLD)``."""

from .slabs import Slabs

__all__ = ["Slabs"]
