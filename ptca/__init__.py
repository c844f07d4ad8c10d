"""ptca: the command-line entry point that ties the packages together.

The libraries live in the top-level packages ``actuator`` (the ground), ``sim``, ``robot`` and
``gateway``; this package only holds the ``ptca`` command and the system launcher.
"""

__version__ = "0.1.0"
