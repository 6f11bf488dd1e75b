"""The mathematics of the coordinated guiding vector field (CGVF), pure.

Functions of numpy arrays only: no I/O, no clock, no globals. Every process of the
swarm imports this package; it imports nothing but numpy, scipy (and sympy for
user-defined surfaces).
"""
