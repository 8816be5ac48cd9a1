"""Datasets and scores of the learned speed."""
