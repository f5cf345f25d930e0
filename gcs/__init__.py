"""SafeLand: a ground-station supervisor that lands several PX4 multicopters on moving UGVs.

``__version__`` is the one place the version is written: the package metadata
(``pyproject.toml`` reads it from here) and ``safeland --version`` both take it from it.
"""

__version__ = "0.1.0"
