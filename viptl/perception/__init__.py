"""Perception: unsupervised keypoints on the manipulated objects (Transporter, Kulkarni et al. 2019)."""
