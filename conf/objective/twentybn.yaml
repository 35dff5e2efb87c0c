# The video-classifier baseline ("20BN"): the cosine similarity between the features (last hidden
# layer, mean over tokens and clips) that a Something-Something-V2 video classifier (VideoMAE or
# TimeSformer, Hugging Face transformers) gives the demo video and the robot's execution video
# (see viptl.objectives.twentybn). Needs the rendered frames and `pip install -e ".[twentybn]"`.
# model_dir must be set: a local folder with the model, fetched once on a machine with network,
# e.g. `hf download MCG-NJU/videomae-base-finetuned-ssv2 --local-dir <dir>` (or
# facebook/timesformer-base-finetuned-ssv2; `huggingface-cli download` with an older huggingface_hub),
# then `objective.model_dir=<dir>`.
defaults:
  - /schema/objective/twentybn@_here_
  - _self_

# Keys and defaults: the arguments of viptl.objectives.twentybn.VideoClassifierObjective (documented in its docstring);
# `python run.py objective=twentybn --cfg job` prints them. Set here only what this option changes.
