# A RepNet network (Dwibedi et al. 2020) counts the periods. Its weights are a local file written
# by viptl.periodicity.repnet.save_repnet, or the public RepNet-pytorch port's checkpoint of the
# authors' weights (pytorch_weights.pth; 64 frames at 112 px). Nothing is downloaded. E.g.
#   python run.py periodicity=repnet periodicity.weights_path=/data/repnet.pt
defaults:
  - /schema/periodicity/repnet@_here_
  - _self_

weights_path: null          # required
num_frames: 64              # frames sampled evenly from the demo (must match the weights)
periodicity_threshold: 0.5  # a frame is periodic when the network's periodicity probability exceeds this
