"""Offline tools on the core: experiment, identification, recording, report, command-line parsing."""
