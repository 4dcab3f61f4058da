"""Vehicle models. ``DoubleIntegrator`` is paper Eq. 1 with speed/acceleration limits."""

from dpafsa.dynamics.double_integrator import DoubleIntegrator, saturate_norm

__all__ = ["DoubleIntegrator", "saturate_norm"]
