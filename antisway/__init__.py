"""The shell: CLI, config, Zenoh bus, the two daemons, runs and reports."""
