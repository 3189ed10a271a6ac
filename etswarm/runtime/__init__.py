"""Process support shared by every process of a run: stop signals, fast exit, scheduling priorities (stdlib only)."""
