"""2D hand landmark detection (MediaPipe HandLandmarker) and depth back-projection to 3D."""
