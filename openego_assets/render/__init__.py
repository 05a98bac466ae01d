"""Pictures of the data: skeleton overlays on video frames and trajectory plots (viewer, CLI, Dagster)."""
