"""Running stages over shards: the driver, the per-shard worker, and the Ray executor."""
