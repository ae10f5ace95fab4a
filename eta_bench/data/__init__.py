"""Demonstration data: collection, shards, the training dataset, buckets, sample pictures."""
