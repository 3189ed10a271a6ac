"""What a run leaves for people: run folders (I/O only), figures, comparisons, provenance."""
