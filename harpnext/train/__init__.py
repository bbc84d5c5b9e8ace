"""Training HARP-NeXt: the loop in named steps, the training set, augmentations, mixing, losses and
the learning-rate schedule."""
