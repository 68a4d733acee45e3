"""dagger_lightning: imitation learning with DAgger on vision-based driving.

Run ``python -m dagger_lightning --help`` for the command line.
"""

__version__ = "0.1.0"
