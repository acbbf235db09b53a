"""wmrtrack: the double closed-loop trajectory tracker of Yang et al. (2020) for a
differential-drive wheeled mobile robot, as a golden model, a simulator and tools.

Layout, in layers (README.md, "Layout", has every module): ``numerics`` the float64 and
float32 arithmetic; ``golden`` the controller the firmware computes, in both; ``sim``
the float64 robot (plant, disturbances, actuators, sensors); ``proto`` the wire alone;
``boards`` what drives a board over it (QEMU, the virtual board, a robot: capture,
replay, PIL); ``hil`` the image on the virtual HIL; ``harness`` the closed loop,
lockstep and Monte Carlo; ``analysis`` run files, metrics and plots; ``report`` the
report; ``scenarios`` the TOML scenario files; ``cli`` the command.
"""

from .version import __version__

__all__ = ["__version__"]     # one version: see version.py
