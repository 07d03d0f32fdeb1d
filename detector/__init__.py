"""The LiDAR ConvNet (Feng et al. 2019, Sec. III-B): model, training, inference, checkpoints, `detect`.

Torch is imported by the submodules only; ``import detector`` itself stays light.
"""
