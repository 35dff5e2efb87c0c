# Play recorded on the real setup with `python -m viptl.cli.record play --agent robot|human`: one file
# per embodiment (the format of the cached simulated play). Set play.robot=<file> play.human=<file>.
defaults:
  - /schema/play/recorded@_here_
  - _self_

# Keys and defaults: the arguments of viptl.data.recorded_play.RecordedPlay (documented in its docstring).
