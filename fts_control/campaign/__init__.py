"""The fault campaign: faults injected into a running cell over real DDS."""
