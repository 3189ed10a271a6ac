"""The commands and the launcher: argument parsing, launches (plans, ports, viewers, supervision), hosts."""
