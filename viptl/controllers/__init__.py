"""Controllers: the closed-loop baselines that act from keypoints (MBIL: a learned keypoint dynamics and MPC)."""
