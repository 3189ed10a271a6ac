"""The engines that run the maths: the batch engine, sweep points, one agent's share, the records."""
