"""A run in its folder, one job per module: ``folders`` (run folder names, the files of a run,
the per-folder lock), ``summary`` (``run.json``, provenance, the result of a run),
``execute`` (load, prepare the folder, run, record the outcome) and ``resume``.
:mod:`pipesph.api` re-exports the names users import."""
