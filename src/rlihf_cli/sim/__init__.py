"""The robot side: the pick-and-place scene, its ideal path, metrics, rewards and the observer."""
