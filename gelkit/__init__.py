"""gelkit: swelling and contraction mechanics of fiber-reinforced hydrogels.

The core (this package) holds interfaces, the plugin registry, the case schema, the
CLI and I/O. It imports nothing heavy at import time; physics lives in plugins.
"""

__version__ = "0.1.0"
