# Exponential moving average of the weights (Lightning >= 2.6): callbacks=ema
defaults:
  - default
  - _self_
ema:
  _target_: lightning.pytorch.callbacks.EMAWeightAveraging
  decay: 0.999
