"""wmrtrack: the double closed-loop trajectory tracker of Yang et al. (2020) for a
differential-drive wheeled mobile robot, as a golden model, a simulator and tools.

Layout: ``golden`` is the controller the firmware computes (float64 and float32
modes), ``sim`` the float64 plant and closed-loop runner, ``analysis`` run files,
metrics and plots, ``scenarios`` the TOML scenario files.
"""

from .version import __version__

__all__ = ["__version__"]     # one version: see version.py
