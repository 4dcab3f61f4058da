"""Numeric primitives shared by the compiled kernels of several packages.

Small ``@njit(cache=True)`` building blocks that repeat NumPy's floating-point
operations in NumPy's order, so that a kernel built from them gives the numbers
of the NumPy code it replaces bit for bit.  Imported module by module (this
package re-exports nothing):

- :mod:`dpafsa.numerics.scalar`: ``np.maximum`` / ``np.minimum`` for scalars
  (NaN propagates);
- :mod:`dpafsa.numerics.geometry`: squared norms in NumPy's association, the
  obstacle rows (sphere, capped cylinder, box) and their signed distances;
- :mod:`dpafsa.numerics.summation`: NumPy's pairwise summation;
- :mod:`dpafsa.numerics.splitmix`: the SplitMix64 generator and its unit floats.

This package imports numpy and numba only, and no other dpafsa module.
"""
