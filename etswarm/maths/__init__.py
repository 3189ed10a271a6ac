"""The maths of the scheme (thesis ch. 2): graph, tasks, trajectory, observer, controller, triggers, metrics, analysis."""
