# MuJoCo simulation: a velocity-bounded kinematic end effector, top-down camera, agent masks.
defaults:
  - /schema/backend/mujoco@_here_
  - _self_

timestep: null     # physics step, s; null = the task's own (wiping 0.005, rope/stirring 0.002)
control_dt: 0.01   # one velocity command per control step, s
max_speed: 0.5     # end-effector speed bound, m/s
fps: 10.0          # video frame rate
image_size: 96     # square frames, pixels
