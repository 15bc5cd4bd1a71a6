"""Code that flies on each UAV. It imports neither ``sim`` nor ``groundstation``."""
