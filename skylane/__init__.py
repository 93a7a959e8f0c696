"""skylane: the command line and the scenarios that wire protocols, sitl, onboard and ground."""

__version__ = "0.1.0"
