"""Inference: the Segmenter API, our safetensors weights format, and import of the authors' checkpoints."""
