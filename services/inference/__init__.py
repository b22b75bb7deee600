"""Inference: pairs both sensors' Frames into one batch, runs the segmentation model, publishes Segmentation."""
