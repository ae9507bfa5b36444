"""One run on many processes: MPI domain decomposition (``pip install pipesph[mpi]``).

``mpiexec -n N pipesph run PIPELINE`` runs one simulation on N ranks. Nothing here is
imported by a plain ``pipesph run``; mpi4py is imported only when an MPI launcher started
the process (:mod:`pipesph.parallel.launch`).

- :mod:`~pipesph.parallel.launch` -- is this process one rank of an MPI job? (one-line errors
  for a bad set-up);
- :mod:`~pipesph.parallel.comm` -- the MPI communicator behind ``access.comm``;
- :mod:`~pipesph.parallel.decomposition` -- recursive coordinate bisection by particle count;
- :mod:`~pipesph.parallel.halo` -- which particles each rank needs of its peers, and the
  exchange of the fields a neighbour group reads;
- :mod:`~pipesph.parallel.tools` -- the pipeline tools ``parallel.decompose``,
  ``parallel.migrate``, ``parallel.halo``;
- :mod:`~pipesph.parallel.distribute` -- places those tools in a built pipeline and checks
  that every tool can run distributed.

``docs/parallel.md`` describes the design, its tests and its measured cost.
"""
