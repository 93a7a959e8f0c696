"""Onboard executor: flies a link's control protocol beside an autopilot."""
