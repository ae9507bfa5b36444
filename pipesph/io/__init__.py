"""Input/output of pipesph runs.

:mod:`pipesph.io.vtkhdf` writes particle snapshots for ParaView (VTKHDF with time steps);
:mod:`pipesph.io.netcdf` holds the incremental, crash-tolerant NetCDF writers
(:class:`~pipesph.io.netcdf.SeriesWriter` for scalar time series and
:class:`~pipesph.io.netcdf.ParticleWriter` for per-particle snapshots);
:mod:`pipesph.io.appending` what both kinds of writer share (the file appended to record by
record); :mod:`pipesph.io.checkpoint` the checkpoints.
"""
