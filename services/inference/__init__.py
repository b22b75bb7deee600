"""Inference: pairs both sensors' Frames into one batch, runs the model, publishes Segmentation."""
