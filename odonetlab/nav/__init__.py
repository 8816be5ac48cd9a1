"""Offline navigation helpers of the studies: the whole-drive mounting, drive set-up."""
