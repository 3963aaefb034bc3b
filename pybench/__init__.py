"""pybench: the Python bench of amsmc.

It simulates the electropneumatic rig, identifies the controller's model on it,
and (in later issues) drives scenarios against the real controller over LCM.
"""

__all__ = ["__version__"]
__version__ = "0.1.0"
