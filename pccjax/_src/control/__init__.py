"""The controller (eq. 17), the simulator and its adjoint gradient."""
