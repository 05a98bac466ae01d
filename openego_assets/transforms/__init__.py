"""Plain-numpy transforms shared by the source readers (no Dagster, no I/O)."""
