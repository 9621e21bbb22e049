"""Camera service: rendered underwater camera (scenario + pose) or a real OpenCV source."""
