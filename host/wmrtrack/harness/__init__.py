"""The closed loop and what is built on it: a controller and the float64 plant stepped
together (closed_loop), the controller interface every model implements (controllers),
MIL against SIL bit for bit (lockstep), Monte Carlo (sweep)."""
