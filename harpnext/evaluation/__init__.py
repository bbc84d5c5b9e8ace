"""Scoring predictions: the confusion matrix and IoU figures, and evaluation of a Segmenter on scans."""
