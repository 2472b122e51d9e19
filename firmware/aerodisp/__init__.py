"""aerodisp: UAV payload firmware measuring 3-component structural displacement.

Importing the package is cheap and side-effect free: heavy or noisy dependencies (depthai,
MAVSDK, matplotlib) are imported lazily by the modules that need them.
"""

__version__ = "0.1.0"
