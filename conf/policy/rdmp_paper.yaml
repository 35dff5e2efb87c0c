# The paper's policy: the rDMP executed as the waypoints give it, with no onset and no approach.
# Every skill starts on the limit cycle (onset_from_demo: false keeps policy.onset, 0) at the rDMP's
# first position, the backend moving the robot there before t = 0 (approach: 0); feasible: false
# leaves the motion unscaled and unprojected, so the backend clips speed and position and what the
# search's GP models includes that clipping. The other keys are the method's (policy=rdmp).
defaults:
  - rdmp
  - _self_

onset_from_demo: false
approach: 0.0
feasible: false
