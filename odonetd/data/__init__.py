"""Recorded drives: the folder format of ../shared/data/drives read into a drive with its load report (dropped and bridged samples)."""
