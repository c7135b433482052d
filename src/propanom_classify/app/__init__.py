"""End to end: the graph in one process (propanom-pipeline), the demo, the experiment."""
