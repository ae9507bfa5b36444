"""pipesph-walls: solid walls (Adami, Hu & Adams 2012 dummy particles) for pipesph, with the
energy exchanged through them booked, and the tank, dam-break and cavity cases."""
__version__ = "0.1.0"
