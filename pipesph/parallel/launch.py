"""Is this process one rank of an MPI job? Decided from the launcher's environment, so a
plain ``pipesph run`` imports nothing of MPI.

``mpiexec``/``mpirun`` (MPICH's Hydra, Open MPI, Intel MPI) and ``srun`` set the job size in
the environment of every process they start. When one of those variables is present, mpi4py
is imported and ``MPI.COMM_WORLD`` must agree with it; any mismatch is a one-line error
(:class:`MpiSetupError`, exit status 2), because a distributed run that silently ran N
serial copies would overwrite one folder N times.
"""
from __future__ import annotations

import os

from ..engine.errors import PipesphError

#: environment variables holding the job size, by launcher
SIZE_VARIABLES = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS",
                  "SLURM_NTASKS")
#: ``PIPESPH_MPI=1`` asks for the distributed mode whatever the environment says (a launcher
#: this list does not know); ``PIPESPH_MPI=0`` runs serially even under mpiexec
FORCE_VARIABLE = "PIPESPH_MPI"


class MpiSetupError(PipesphError):
    """The MPI set-up cannot run a distributed simulation (exit status 2)."""

    exit_status = 2


def launcher_size() -> int | None:
    """The job size the launcher put in the environment, None outside a launcher."""
    for name in SIZE_VARIABLES:
        if name == "SLURM_NTASKS" and "SLURM_PROCID" not in os.environ:
            continue  # an allocation, not an srun step
        value = os.environ.get(name)
        if value and value.strip().isdigit():
            return int(value)
    return None


#: environment variables holding this process's rank, by launcher
RANK_VARIABLES = ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "PMIX_RANK", "SLURM_PROCID")


def launcher_rank() -> int | None:
    """This process's rank as the launcher put it in the environment (None outside one):
    known before MPI starts, so an input error found then is reported by rank 0 alone."""
    if launcher_size() is None:
        return None
    for name in RANK_VARIABLES:
        value = os.environ.get(name)
        if value and value.strip().isdigit():
            return int(value)
    return None


def refuse_under_launcher(command: str) -> None:
    """Raise :class:`MpiSetupError` when an MPI launcher started this process for a command
    that runs serially only (``pipesph sweep``: its Dask workers would inherit the
    launcher's environment and each fail to start MPI)."""
    size = launcher_size()
    if size is None or os.environ.get(FORCE_VARIABLE, "").strip() == "0":
        return
    ranks = f"{size} rank" + ("s" if size != 1 else "")
    raise MpiSetupError(f"`pipesph {command}` does not run under an MPI launcher (started "
                        f"by one, {ranks}): run it without mpiexec; its points run on Dask "
                        "workers, each a serial run (docs/parallel.md)")


_WORLD: list = []


def _share_cores(MPI) -> None:
    """Without NUMBA_NUM_THREADS, the ranks on one machine share its cores: each gets
    cores / (ranks on the machine) threads, at least 1 (numba would give each all cores)."""
    if "NUMBA_NUM_THREADS" in os.environ:
        return
    import numba

    local = MPI.COMM_WORLD.Split_type(MPI.COMM_TYPE_SHARED).Get_size()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    numba.set_num_threads(max(1, min(numba.config.NUMBA_NUM_THREADS, (cores or 1) // local)))


def current():
    """The communicator :func:`world` returned in this process, None before or if serial."""
    return _WORLD[0] if _WORLD else None


def world():
    """The run's communicator: None for a plain (serial) run, else a
    :class:`~pipesph.parallel.comm.MpiComm` of ``MPI.COMM_WORLD``. Raises
    :class:`MpiSetupError` with one line when the set-up cannot work."""
    force = os.environ.get(FORCE_VARIABLE, "").strip()
    if force == "0":
        return None
    size = launcher_size()
    if size is None and force != "1":
        return None
    try:
        from mpi4py import MPI
    except ImportError as exc:
        raise MpiSetupError(f"this process was started by an MPI launcher ({size or '?'} "
                            f"ranks) but mpi4py cannot be imported ({exc}); install it with "
                            "`pip install pipesph[mpi]`, or set PIPESPH_MPI=0 to run "
                            "serially") from None
    from .comm import MpiComm

    if _WORLD:
        return _WORLD[0]
    comm = MpiComm(MPI.COMM_WORLD)
    if size is None and comm.size == 1:
        raise MpiSetupError(f"{FORCE_VARIABLE}=1 asks for a distributed run, but this process "
                            "is one rank alone (no MPI launcher started it): run "
                            "`mpiexec -n N pipesph run ...`, or unset "
                            f"{FORCE_VARIABLE}")
    if size is not None and comm.size != size:
        raise MpiSetupError(f"the launcher started {size} ranks but mpi4py's MPI sees "
                            f"{comm.size}: mpiexec and mpi4py use different MPI libraries "
                            "(use the mpiexec of the environment mpi4py was built for, e.g. "
                            "the one `pip install pipesph[mpi]` installs)")
    _WORLD.append(comm)
    _share_cores(MPI)
    if not comm.is_root:  # rank 0 speaks for the job
        import warnings

        warnings.simplefilter("ignore")
    return comm
