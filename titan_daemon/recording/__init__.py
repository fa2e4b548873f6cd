"""MCAP recording: the writer (Foxglove schemas and frames), its child process, and the
``log`` tools."""
